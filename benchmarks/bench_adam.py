"""Adam speed: the fast CasADi-gradient route beside the eager-torch reference and Ipopt.

Usage: python benchmarks/bench_adam.py [--case 1] [--cd 1.0] [--iterations 5000] [--torch-iterations 10]

All timings are taken in this one run on this machine. The full Adam run
(paper settings, 5000 iterations) is timed for the CasADi route (median of
``--repeats``); the eager-torch route costs seconds per iteration, so it is
timed over ``--torch-iterations`` iterations and its per-iteration median is
multiplied by the iteration count (marked "extrapolated"). Ipopt is timed
cold and warm-started from the Adam solution.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp import FlipNlp, Guess, build_problem, load_case, with_overrides
from flipnlp.problem import simple_initial_guess
from flipnlp.solvers.adam import loss_and_grad, run_adam
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.loss import raw_from_controls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", default="1")
    parser.add_argument("--cd", type=float, default=None)
    parser.add_argument("--iterations", type=int, default=5000)
    parser.add_argument("--torch-iterations", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    case = load_case(args.case)
    if args.cd is not None:
        case = with_overrides(case, drag_coefficient=args.cd)
    problem = build_problem(case)
    settings = AdamSettings.from_case(problem, iterations=args.iterations)

    t0 = time.perf_counter()
    loss_and_grad(problem, settings)
    build = time.perf_counter() - t0
    runs = [run_adam(problem, settings) for _ in range(args.repeats)]
    casadi_s = statistics.median(r.solve_time_s for r in runs)

    torch_f = loss_and_grad(problem, AdamSettings.from_case(problem, grad="torch"))
    z = raw_from_controls(simple_initial_guess(problem)[1], problem)
    per_iter = []
    for _ in range(args.torch_iterations):
        t0 = time.perf_counter()
        torch_f(z)
        per_iter.append(time.perf_counter() - t0)
    torch_s = statistics.median(per_iter) * args.iterations

    nlp = FlipNlp(problem)
    nlp.solve(max_iter=0)
    cold = statistics.median(nlp.solve().solve_time_s for _ in range(args.repeats))
    r = runs[-1]
    warm = statistics.median(
        nlp.solve(Guess(r.states, r.controls, r.final_time)).solve_time_s for _ in range(args.repeats)
    )

    table = Table(title=f"{case.name}: Adam {args.iterations} iterations, K = {problem.nodes}")
    for col in ("route", "time [s]", "per iteration [ms]", "vs CasADi Adam"):
        table.add_column(escape(col), justify="right")
    rows = [
        (f"Adam, CasADi gradient (median of {args.repeats})", casadi_s, casadi_s / args.iterations),
        (f"Adam, eager torch (extrapolated from {args.torch_iterations})", torch_s, torch_s / args.iterations),
        ("Ipopt cold (multiple shooting)", cold, np.nan),
        ("Ipopt warm-started from Adam", warm, np.nan),
    ]
    for name, seconds, it in rows:
        table.add_row(name, f"{seconds:.3f}", "—" if np.isnan(it) else f"{1e3 * it:.3f}", f"{seconds / casadi_s:.3g}x")
    Console(width=120).print(table)
    print(f"CasADi loss+gradient function build: {build:.2f} s (once per problem, not in the Adam time)")
    print(f"Adam result: {r.status}, terminal miss {r.history['position_error_m'][-1]:.3g} m")


if __name__ == "__main__":
    main()
