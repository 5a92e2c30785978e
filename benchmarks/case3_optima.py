"""Case 3's local optima: Ipopt from the library's cold start on several grids and phase-duration guesses.

Case 3 (the public Starship-flip example) trades propellant against the altitude of the phase switch, a
nonconvex cost; different grids and starts can end in different local optima. This solves each
(grid, guess) pair in CasADi's VM, verifies it by re-simulation and prints one row each, best objective
first. ``docs/results.md`` records a run.

    python benchmarks/case3_optima.py                    # 3 grids x 4 guesses, ~6 min
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from rich.table import Table

from flipnlp import FlipNlp, build_problem, load_case
from flipnlp.report import print_table
from flipnlp.solution import Solution

# flip and landing duration guesses [s]: the case's first, then its earlier default and two others
GUESSES = ((8.0, 25.0), (6.5, 10.0), (4.0, 8.0), (8.0, 20.0))


def solve(intervals: int, guess: tuple[float, float]) -> dict:
    case = load_case(3)
    phases = tuple(
        dataclasses.replace(ph, intervals=intervals, duration_s=d) for ph, d in zip(case.phase, guess, strict=True)
    )
    time_table = dataclasses.replace(case.time, nodes=2 * intervals, final_time_s=sum(guess))
    problem = build_problem(dataclasses.replace(case, phase=phases, time=time_table))
    t0 = time.perf_counter()
    result = FlipNlp(problem).solve()
    solution = Solution.from_result(problem, result, "ipopt")
    switch = solution.phases[1]["first_node"]
    return {
        "grid": f"{intervals} + {intervals}",
        "guess": f"{guess[0]:g} + {guess[1]:g} s",
        "status": result.status,
        "verified": solution.success,
        "objective": result.objective,
        "fuel_kg": solution.verification.fuel_kg,
        "switch_m": float(solution.states[1, switch]),
        "durations": " + ".join(f"{p['duration_s']:.2f}" for p in solution.phases),
        "iterations": result.iterations,
        "time_s": time.perf_counter() - t0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--intervals", type=int, nargs="+", default=[20, 30, 40], help="intervals per phase")
    args = parser.parse_args()
    rows = [solve(n, guess) for n in args.intervals for guess in GUESSES]
    table = Table(title="case 3 from the library's cold start (VM)", title_justify="left")
    for col in ("grid", "guess", "status", "verified", "objective", "fuel [kg]", "switch [m]", "durations [s]",
                "iterations", "time [s]"):  # fmt: skip
        table.add_column(col, justify="right")
    for r in sorted(rows, key=lambda r: (not r["verified"], r["objective"])):
        table.add_row(r["grid"], r["guess"], r["status"], "yes" if r["verified"] else "no", f"{r['objective']:.4f}",
                      f"{r['fuel_kg']:.0f}", f"{r['switch_m']:.1f}", r["durations"], str(r["iterations"]),
                      f"{r['time_s']:.1f}")  # fmt: skip
    print_table(table)


if __name__ == "__main__":
    main()
