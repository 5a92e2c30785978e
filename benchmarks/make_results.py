"""Produce the numbers of docs/results.md: Adam vs Ipopt for case 1 (three C_D) and case 2.

Usage: python benchmarks/make_results.py [--out runs/results]

Runs exactly what ``flipnlp solve --case 1 --cd X`` and ``flipnlp solve --case 2``
run (paper Adam settings, Ipopt warm from Adam and cold, multiple shooting,
K = 90), writes each run directory under ``--out`` and prints Markdown tables.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flipnlp import build_problem, load_case, with_overrides
from flipnlp.io.run_dir import prepare_run_dir, save_run
from flipnlp.methods import Method
from flipnlp.report import ROWS, summary_rows
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.codegen import Evaluation
from flipnlp.studies.crosscheck import run_crosscheck

COLUMNS = (Method.ADAM, Method.IPOPT_WARM, Method.IPOPT_COLD)


def _cell(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 100 else f"{value:.1f}"
    return str(value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/results"))
    args = parser.parse_args()
    runs = [
        ("case 1, C_D = 0.5", 1, 0.5),
        ("case 1, C_D = 1.0", 1, 1.0),
        ("case 1, C_D = 1.5", 1, 1.5),
        ("case 2 (surrogate)", 2, None),
    ]
    for title, number, cd in runs:
        case = load_case(number)
        if cd is not None:
            case = with_overrides(case, drag_coefficient=cd)
        problem = build_problem(case)
        check = run_crosscheck(problem, adam=AdamSettings.from_case(problem), evaluation=Evaluation(compile=True))
        rows = summary_rows(check.solutions, check.comparison)
        out = prepare_run_dir(args.out / (f"{case.name}-cd{cd:g}" if cd is not None else case.name), case, True)
        # the same run directory as `flipnlp solve` writes
        save_run(out, problem, check, transcription="multiple-shooting", free_time=False, command=sys.argv)
        print(f"\n### {title}\n")
        print("| | " + " | ".join(COLUMNS) + " |")
        print("|---|" + "---:|" * len(COLUMNS))
        for name, key, _ in ROWS:
            print(f"| {name} | " + " | ".join(_cell(rows[c][key]) for c in COLUMNS) + " |")
        for key, name in (
            ("throttle_mae_pct", "throttle MAE vs Ipopt [% range]"),
            ("gimbal_mae_pct", "gimbal MAE vs Ipopt [% range]"),
        ):
            print(f"| {name} | " + " | ".join(_cell(rows[c][key]) for c in COLUMNS) + " |")


if __name__ == "__main__":
    main()
