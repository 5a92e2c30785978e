"""Time the Ipopt solve of case 1 (C_D = 1.0) against the number of intervals K.

Usage: python benchmarks/bench_ipopt.py [--nodes 90 180 360 720 1440] [--repeats 3]

Prints, per transcription and K: NLP build time (graph, derivatives, Ipopt instance), median solve time over the
repeats (cold start, solver object reused), Ipopt iterations, time per
iteration, the growth of both relative to the smallest K, and whether the
optimum verified by re-simulation.
"""

from __future__ import annotations

import argparse
import statistics
import time
from itertools import product

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.solvers.ipopt import solution_from_nlp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nodes", type=int, nargs="+", default=[90, 180, 360, 720, 1440])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cd", type=float, default=1.0)
    parser.add_argument("--ipopt", nargs="*", default=[], metavar="KEY=VALUE", help="extra Ipopt options")
    parser.add_argument("--expand", choices=("both", "yes", "no"), default="both")
    args = parser.parse_args()
    options = dict(item.split("=", 1) for item in args.ipopt)
    extra = f", Ipopt {options}" if options else ""
    table = Table(title=f"Ipopt solve time, case 1, C_D = {args.cd} (median of {args.repeats}{extra})")
    for col in (
        "transcription",
        "expand",
        "K",
        "build [s]",
        "solve [s]",
        "iters",
        "ms/iter",
        "solve / K=min",
        "ms/iter / K=min",
        "verified",
    ):
        table.add_column(escape(col), justify="right")
    modes = {"both": (False, True), "yes": (True,), "no": (False,)}[args.expand]
    for transcription, expand in product(("multiple-shooting", "collocation"), modes):
        base = None
        for K in args.nodes:
            problem = build_problem(with_overrides(load_case(1), drag_coefficient=args.cd, nodes=K))
            t0 = time.perf_counter()
            nlp = FlipNlp(problem, transcription, expand=expand, ipopt_options=options)
            nlp.solve(max_iter=0)  # creates the Ipopt instance (SX expansion) outside the timing
            build = time.perf_counter() - t0
            runs = [nlp.solve() for _ in range(args.repeats)]
            solve = statistics.median(r.solve_time_s for r in runs)
            iters = runs[-1].iterations
            per_iter = 1e3 * solve / max(iters, 1)
            base = base or (solve, per_iter)
            verified = solution_from_nlp(problem, runs[-1]).success
            table.add_row(
                transcription,
                str(expand),
                str(K),
                f"{build:.2f}",
                f"{solve:.3f}",
                str(iters),
                f"{per_iter:.2f}",
                f"{solve / base[0]:.1f}x",
                f"{per_iter / base[1]:.1f}x",
                "yes" if verified else "NO",
            )
    Console(width=140).print(table)


if __name__ == "__main__":
    main()
