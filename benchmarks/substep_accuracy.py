"""How many RK4 substeps per control interval does the shooting NLP need?

Usage: python benchmarks/substep_accuracy.py [--nodes 90] [--substeps 1 2 4]

Solves case 1 (multiple shooting) for each C_D and substep count M and prints
the re-simulated terminal errors (scipy DOP853, rtol 1e-10) against the case
tolerances: the discretisation error of the RK4 map made visible.
"""

from __future__ import annotations

import argparse
import dataclasses

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp import build_problem, load_case, solve_ipopt, with_overrides


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nodes", type=int, default=90)
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 2, 4])
    args = parser.parse_args()
    base = load_case(1)
    tol = base.tolerance
    table = Table(title=f"Re-simulated terminal error, case 1, K = {args.nodes}")
    for col in (
        "C_D",
        "M",
        "h [s]",
        "position [m]",
        "velocity [m/s]",
        "pitch [deg]",
        "rate [deg/s]",
        "fuel [kg]",
        "verified",
    ):
        table.add_column(escape(col), justify="right")
    for cd in (0.5, 1.0, 1.5):
        for m in args.substeps:
            case = with_overrides(base, drag_coefficient=cd, nodes=args.nodes)
            case = dataclasses.replace(case, time=dataclasses.replace(case.time, rk4_substeps=m))
            solution, _ = solve_ipopt(build_problem(case))
            v = solution.verification
            h = case.time.final_time_s / args.nodes / m
            table.add_row(
                f"{cd:g}",
                str(m),
                f"{h:.3f}",
                f"{v.position_error_m:.3g}",
                f"{v.velocity_error_mps:.3g}",
                f"{v.pitch_error_deg:.3g}",
                f"{v.pitch_rate_error_degps:.3g}",
                f"{v.fuel_kg:.1f}",
                "yes" if solution.success else "no",
            )
    Console(width=140).print(table)
    print(f"tolerances: {tol.position_m} m, {tol.velocity_mps} m/s, {tol.pitch_deg} deg, {tol.pitch_rate_degps} deg/s")


if __name__ == "__main__":
    main()
