"""Files for other tools: a run's trajectories as CSV or MATLAB ``.mat``, a case as TOML.

CSV: one row per node time ``t`` [s] with the eight states (SI) and the
controls that act from that time to the next one (zero-order hold), so the
last row has empty controls. ``.mat``: the same columns as vectors (controls
of length K), plus ``units``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import tomli_w

from flipnlp.case import Case
from flipnlp.errors import InputError
from flipnlp.files import write_text_atomic
from flipnlp.io.run_dir import add_files, read_run_trajectory, run_files
from flipnlp.model.dynamics import STATE_NAMES
from flipnlp.solution import UNITS

FORMATS = ("csv", "mat")
COLUMNS = ("t", *STATE_NAMES, "thrust", "gimbal_cmd")


def case_toml(case: Case) -> str:
    """The effective case (after overrides) as a TOML case file that :func:`flipnlp.case.load_case` reads back.

    A relative ``aero.weights`` is made absolute, so the file works wherever it is saved.
    """
    data = case.to_dict()
    name = data.pop("name")
    if "weights" in data["aero"]:
        from flipnlp.model.surrogate import resolve_weights_dir

        data["aero"]["weights"] = str(resolve_weights_dir(data["aero"]["weights"], case.source))
    return tomli_w.dumps({"name": name, **data})


def trajectory_csv(trajectory: dict) -> str:
    """A trajectory (:func:`flipnlp.solution.read_trajectory`) as CSV text: one row per node, controls
    held from that node to the next."""
    t, states, controls = trajectory["t"], trajectory["states"], trajectory["controls"]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([f"{c} [{UNITS[c]}]" for c in COLUMNS])
    for k in range(t.size):
        held = [repr(float(v)) for v in controls[:, k]] if k < controls.shape[1] else ["", ""]
        writer.writerow([repr(float(t[k])), *(repr(float(v)) for v in states[:, k]), *held])
    return out.getvalue()


def export_run(run_dir: Path, fmt: str) -> list[Path]:
    """Write ``solution_*.csv`` or ``solution_*.mat`` beside each solution file of a run; return the paths.

    Raises
    ------
    InputError
        An unknown format, or a run without (valid) solution files.
    """
    if fmt not in FORMATS:
        raise InputError(f"`fmt`: expected one of {FORMATS}, got {fmt!r}")
    run_dir = Path(run_dir)
    sources = [p for p in run_files(run_dir) if p.name.startswith("solution_") and p.suffix == ".json"]
    if not sources:
        raise InputError(f"export: no solution files in {run_dir}")
    written = []
    for source in sources:
        trajectory = read_run_trajectory(source)  # refuses a broken or foreign file in one line
        target = source.with_suffix(f".{fmt}")
        if fmt == "csv":
            written.append(write_text_atomic(target, trajectory_csv(trajectory)))
        else:
            from scipy.io import savemat

            columns = {"t": trajectory["t"], **dict(zip(STATE_NAMES, trajectory["states"], strict=True))}
            columns.update(thrust=trajectory["controls"][0], gimbal_cmd=trajectory["controls"][1])
            savemat(target, {**columns, "units": np.array([f"{c}: {UNITS[c]}" for c in COLUMNS], dtype=object)})
            written.append(target)
    add_files(run_dir, written)
    return written
