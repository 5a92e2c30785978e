"""Regenerate the shipped stand-in tables from the engineering model (docs/aero.md).

Usage: python surrogate/make_tables.py
Writes surrogate/aero_table.csv (36 angles, 0–350° every 10°, like the paper's
RANS set) and surrogate/aero_validation.csv (every 1°, training angles excluded).
"""

from pathlib import Path

import numpy as np

from flipnlp.training.aero_data import stand_in_table, write_table

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    train = np.arange(0.0, 360.0, 10.0)
    dense = np.setdiff1d(np.arange(0.0, 360.0, 1.0), train)
    for name, alpha in (("aero_table.csv", train), ("aero_validation.csv", dense)):
        print(f"wrote {write_table(HERE / name, stand_in_table(alpha))}")
