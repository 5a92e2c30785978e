"""Which thrust and aerodynamic errors can any guidance land? A map over the [disturbance] box.

Usage: python benchmarks/landable_map.py [--case 2] [--thrust-steps 9] [--aero-steps 11] [--wind-spread 5]
                                         [--out docs/img/landable-case2]
       python benchmarks/landable_map.py --case 2 --draws 200 --seed 7 [--wind 0]

For each (thrust bias, aerodynamic error) on a grid spanning the case's
``disturbance.thrust_bias`` and ``disturbance.aero_factor`` half-widths, and
for a steady wind of -w, 0 and +w (``--wind-spread``, default the case's
``disturbance.wind_mps``; still air alone when it is 0), the planner's
NLP is solved from the nominal initial state with those constant factors (the
oracle of ``flipnlp.studies.closed_loop.guidance.landable``, 500 Ipopt iterations): first with the
fixed landing time, then with a free one from each of the oracle's starts. A
point where none converges is, very likely (Ipopt is a local solver), beyond
any guidance, whatever it knows. The share of such points bounds the landing
rate a closed-loop study of the uniform box can reach (before gusts, drift and
initial-state dispersion).

With ``--draws N`` the box is sampled instead: N uniform (thrust bias,
aerodynamic error) pairs of ``--seed`` at one steady ``--wind`` (default: still
air), each judged as above, and the share with no solution is printed with its
95 % Clopper-Pearson interval: the ceiling of a landing rate over that box alone.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.stats import binomtest

from flipnlp import load_case
from flipnlp.solvers.codegen import Evaluation
from flipnlp.studies.closed_loop.nominal import nominal_plan
from flipnlp.studies.closed_loop.oracle import oracle_verdict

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
    parser.add_argument("--draws", type=int, default=0, help="sample the box N times instead of the grid")
    parser.add_argument("--seed", type=int, default=7, help="seed of --draws")
    parser.add_argument("--wind", type=float, default=0.0, help="steady wind of --draws [m/s, towards +x]")
    parser.add_argument("--wind-spread", type=float, default=None,
                        help="grid winds -w, 0, +w [m/s] (default: the case's disturbance.wind_mps)")  # fmt: skip
    args = parser.parse_args()
    case = load_case(args.case)
    d = case.disturbance
    plan, planner = nominal_plan(case, Evaluation(compile=True))
    if args.draws:
        sample(planner, plan, d, args.draws, args.seed, args.wind)
        return
    biases = np.linspace(-d.thrust_bias, d.thrust_bias, args.thrust_steps)
    errors = np.linspace(-d.aero_factor, d.aero_factor, args.aero_steps)
    spread = d.wind_mps if args.wind_spread is None else args.wind_spread
    winds = (-spread, 0.0, spread) if spread else (0.0,)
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
    share = 100 * np.mean(every == 2)
    print(f"\nno solution over the {len(winds)} wind(s): {np.sum(every == 2)}/{every.size} ({share:.1f} %)")
    if args.out is not None:
        figure(maps, biases, errors, case.name).savefig(args.out.with_suffix(".png"), dpi=130)
        print(f"wrote {args.out.with_suffix('.png')}")


def sample(planner, plan, d, draws: int, seed: int, wind_mps: float) -> None:
    """Judge ``draws`` uniform points of the (thrust bias, aerodynamic error) box; print the unsolvable share."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (draws, 2)) * [d.thrust_bias, d.aero_factor]
    start = time.perf_counter()
    unsolved = [(b, e) for b, e in points if verdict(planner, plan, b, e, wind_mps) == 2]
    wall = time.perf_counter() - start
    low, high = binomtest(len(unsolved), draws).proportion_ci(0.95)
    print(f"thrust bias +-{100 * d.thrust_bias:g} %, aerodynamic error +-{100 * d.aero_factor:g} %, "
          f"steady wind {wind_mps:+g} m/s, nominal initial state, seed {seed}: {wall:.0f} s")  # fmt: skip
    for b, e in sorted(unsolved):
        print(f"  no solution: thrust bias {100 * b:+.2f} %, aerodynamic error {100 * e:+.1f} %")
    share = 100 * len(unsolved) / draws
    print(f"no solution: {len(unsolved)}/{draws} ({share:.1f} %, 95 % interval {100 * low:.1f}-{100 * high:.1f} %); "
          f"landing-rate ceiling {100 - share:.1f} %")  # fmt: skip


def figure(maps: dict, biases: np.ndarray, errors: np.ndarray, name: str):
    """One panel per wind: the verdict of every grid point."""
    colours = matplotlib.colors.ListedColormap(["#cfe3f3", "#f6d7a7", "#c0392b"])
    step_b, step_e = np.diff(biases)[0] / 2, np.diff(errors)[0] / 2
    extent = (100 * (biases[0] - step_b), 100 * (biases[-1] + step_b), 100 * (errors[0] - step_e),
              100 * (errors[-1] + step_e))  # fmt: skip
    fig, axes = plt.subplots(1, len(maps), figsize=(5.0 * len(maps), 4.2), sharey=True, squeeze=False)
    for ax, (wind, grid) in zip(axes[0], maps.items(), strict=True):
        ax.imshow(grid, origin="lower", cmap=colours, vmin=0, vmax=2, extent=extent, aspect="auto")
        for code, verdict_name in enumerate(VERDICTS):
            ax.plot([], [], "s", color=colours(code), ms=9, label=f"{verdict_name}: {np.sum(grid == code)}/{grid.size}")
        ax.set(xlabel="thrust bias [%]")
        ax.set_title(f"steady wind {wind:+g} m/s (+: towards +x)", fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
    axes[0, 0].set_ylabel("aerodynamic force error [%]")
    fig.suptitle(f"{name}: can any guidance land? The planner's NLP from the nominal state with the true factors",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    main()
