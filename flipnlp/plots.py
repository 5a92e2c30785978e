"""Figures (matplotlib, Agg): SI units on every axis, Adam and Ipopt overlaid."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

STYLE = {
    "ipopt": {"color": "#1f5fa8", "lw": 2.0, "label": "Ipopt (optimum)"},
    "adam": {"color": "#d9641c", "lw": 1.6, "ls": "--", "label": "Adam (paper's method)"},
}
BOUND = {"color": "0.45", "lw": 0.9, "ls": ":"}


def _save(fig, path: Path, formats=("png", "svg")) -> list[Path]:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in formats:
        target = path.with_suffix(f".{ext}")
        fig.savefig(target, dpi=140, bbox_inches="tight")
        written.append(target)
    plt.close(fig)
    return written


def plot_surrogate_fit(path: Path, table, alpha_dense: np.ndarray, dense: np.ndarray, weights) -> Path:
    """Like the paper's Fig. 2: the surrogate against its data over 0–360°."""
    from flipnlp.surrogate import predict

    grid = np.linspace(0.0, 360.0, 721)
    fit = predict(weights, grid)
    order = np.argsort(alpha_dense)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("C_L", "C_D", "C_M"), strict=True)):
        ax.plot(alpha_dense[order], dense[i, order], color="0.6", lw=3, alpha=0.6, label="stand-in model (held out)")
        ax.plot(table.alpha_deg, table.coefficients[i], "o", color="k", ms=4, label="training table")
        ax.plot(grid, fit[i], color=STYLE["ipopt"]["color"], lw=1.5, label="MLP surrogate")
        ax.set_xlabel("angle of attack α [deg]")
        ax.set_ylabel(f"${name}$ [-]")
        ax.set_xticks(range(0, 361, 90))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Aerodynamic surrogate vs data (engineering-model stand-in, not CFD)")
    return _save(fig, path, ("png",))[0]
