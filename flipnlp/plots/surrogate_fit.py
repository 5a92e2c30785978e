"""The surrogate against its data (the paper's Fig. 2), drawn after training."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from flipnlp.methods import Method
from flipnlp.plots.style import save


def plot_surrogate_fit(path: Path, table, alpha_dense: np.ndarray, dense: np.ndarray, weights) -> Path:
    """Like the paper's Fig. 2: the surrogate against its data over 0–360°, and below it the held-out
    error in % of each coefficient's range against the 1 % claim."""
    from flipnlp.model.surrogate import predict

    grid = np.linspace(0.0, 360.0, 721)
    fit = predict(weights, grid)
    order = np.argsort(alpha_dense)
    error_pct = 100 * np.abs(predict(weights, alpha_dense) - dense) / np.ptp(dense, axis=1)[:, None]
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True, height_ratios=(3, 1.3))
    for i, name in enumerate(("C_L", "C_D", "C_M")):
        ax, err = axes[0, i], axes[1, i]
        ax.plot(alpha_dense[order], dense[i, order], color="0.6", lw=3, alpha=0.6, label="stand-in model (held out)")
        ax.plot(table.alpha_deg, table.coefficients[i], "o", color="k", ms=4, label="training table")
        ax.plot(grid, fit[i], color=Method.IPOPT_COLD.color, lw=1.5, label="MLP surrogate")
        ax.set_ylabel(f"${name}$ [-]")
        err.plot(alpha_dense[order], error_pct[i, order], color=Method.IPOPT_COLD.color, lw=1, gid=f"error-{name}")
        err.axhline(1.0, color="#c0392b", lw=1, ls="--", label="claim: < 1 % of range")
        err.set_ylim(0, max(1.2, 1.1 * float(np.nanmax(error_pct[i]))))
        err.set_ylabel("|error| [% range]")
        err.set_xlabel("angle of attack α [deg]")
        err.set_title(f"held-out max {np.nanmax(error_pct[i]):.2f} %", fontsize=9)
        for a in (ax, err):
            a.set_xticks(range(0, 361, 90))
            a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle("Aerodynamic surrogate vs data (engineering-model stand-in, not CFD)")
    fig.tight_layout()
    return save(fig, path, ("png",))[0]
