"""Which thrust and aerodynamic errors can any guidance land? A map over the [disturbance] box.

Usage: python benchmarks/landable_map.py [--case 2] [--thrust-steps 9] [--aero-steps 11] [--out docs/img/landable-case2]

For each (thrust bias, aerodynamic error) on a grid spanning the case's
``disturbance.thrust_bias`` and ``disturbance.aero_factor`` half-widths, and
for a steady wind of -w, 0 and +w (``disturbance.wind_mps``), the planner's
NLP is solved from the nominal initial state with those constant factors (the
oracle of ``flipnlp.guidance.landable``, 500 Ipopt iterations): first with the
fixed landing time, then with a free one from each of the oracle's starts. A
point where none converges is, very likely (Ipopt is a local solver), beyond
any guidance, whatever it knows. The share of such points bounds the landing
rate a closed-loop study of the uniform box can reach (before gusts, drift and
initial-state dispersion).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from flipnlp import load_case
from flipnlp.closedloop import nominal_plan
from flipnlp.guidance import oracle_verdict

VERDICTS = ("fixed landing time", "free landing time only", "no solution")


def verdict(planner, plan, thrust_bias: float, aero_error: float, wind_mps: float) -> int:
    """0: the fixed-time NLP converges; 1: only the free-time one; 2: neither (:func:`oracle_verdict`)."""
    factors = np.array([1.0 + thrust_bias, 1.0 + aero_error, wind_mps])
    found = oracle_verdict(planner, planner.problem.x0, plan.end_s, factors, plan)
    return 2 if found is None else int(found)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="2")
    parser.add_argument("--thrust-steps", type=int, default=9)
    parser.add_argument("--aero-steps", type=int, default=11)
    parser.add_argument("--out", type=Path, default=None, help="figure path without suffix (default: none)")
    args = parser.parse_args()
    case = load_case(args.case)
    d = case.disturbance
    plan, planner = nominal_plan(case, True, None)
    biases = np.linspace(-d.thrust_bias, d.thrust_bias, args.thrust_steps)
    errors = np.linspace(-d.aero_factor, d.aero_factor, args.aero_steps)
    winds = (-d.wind_mps, 0.0, d.wind_mps)
    maps = {}
    for wind in winds:
        start = time.perf_counter()
        grid = np.array([[verdict(planner, plan, b, e, wind) for b in biases] for e in errors])
        maps[wind] = grid
        wall = time.perf_counter() - start
        print(f"\ncase {case.name}, t_f {plan.duration_s:g} s, steady wind {wind:+g} m/s: {wall:.0f} s")
        print("aero error \\ thrust bias " + " ".join(f"{100 * b:+6.2f}%" for b in biases))
        for e, row in zip(errors, grid, strict=True):
            print(f"{100 * e:+6.1f} %                 " + " ".join(f"{'.FX'[v]:>7}" for v in row))
        counts = ", ".join(f"{name} {np.sum(grid == code)}/{grid.size}" for code, name in enumerate(VERDICTS))
        print(f"(. fixed landing time, F free landing time only, X no solution): {counts}")
    every = np.concatenate([g.ravel() for g in maps.values()])
    print(f"\nno solution over the three winds: {np.sum(every == 2)}/{every.size} ({100 * np.mean(every == 2):.1f} %)")
    if args.out is not None:
        figure(maps, biases, errors, case.name).savefig(args.out.with_suffix(".png"), dpi=130)
        print(f"wrote {args.out.with_suffix('.png')}")


def figure(maps: dict, biases: np.ndarray, errors: np.ndarray, name: str):
    """One panel per wind: the verdict of every grid point."""
    colours = matplotlib.colors.ListedColormap(["#cfe3f3", "#f6d7a7", "#c0392b"])
    step_b, step_e = np.diff(biases)[0] / 2, np.diff(errors)[0] / 2
    extent = (100 * (biases[0] - step_b), 100 * (biases[-1] + step_b), 100 * (errors[0] - step_e),
              100 * (errors[-1] + step_e))  # fmt: skip
    fig, axes = plt.subplots(1, len(maps), figsize=(5.0 * len(maps), 4.2), sharey=True)
    for ax, (wind, grid) in zip(axes, maps.items(), strict=True):
        ax.imshow(grid, origin="lower", cmap=colours, vmin=0, vmax=2, extent=extent, aspect="auto")
        for code, verdict_name in enumerate(VERDICTS):
            ax.plot([], [], "s", color=colours(code), ms=9, label=f"{verdict_name}: {np.sum(grid == code)}/{grid.size}")
        ax.set(xlabel="thrust bias [%]")
        ax.set_title(f"steady wind {wind:+g} m/s (+: towards +x)", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("aerodynamic force error [%]")
    fig.suptitle(f"{name}: can any guidance land? The planner's NLP from the nominal state with the true factors",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    main()
