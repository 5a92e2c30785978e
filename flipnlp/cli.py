"""Command-line interface: ``flipnlp solve`` and friends.

Exit codes: 0 verified success, 1 a solver ran but its result did not verify,
2 bad input (a one-line message naming the field; nothing is written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flipnlp.case import Case, CaseError, ConstantDragAero, load_case, with_overrides
from flipnlp.ipopt import solve_ipopt
from flipnlp.problem import build_problem
from flipnlp.report import print_table, summary_rows, summary_table
from flipnlp.solution import save_solution, write_json
from flipnlp.transcription import TRANSCRIPTIONS

EXAMPLES = """\
examples:
  flipnlp solve --case 1 --cd 1.0                 the main job (paper case 1, C_D = 1.0)
  flipnlp solve --case 1 --cd 1.5 --transcription collocation --nodes 180
  flipnlp solve --case my_case.toml --free-time --out runs/mine
"""


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line, exit code 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def default_out_dir(case: Case) -> Path:
    """``runs/<case>-cd<C_D>/`` for constant-drag cases, ``runs/<case>/`` otherwise."""
    if isinstance(case.aero, ConstantDragAero):
        return Path("runs") / f"{case.name}-cd{case.aero.drag_coefficient:g}"
    return Path("runs") / case.name


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="flipnlp",
        description="Trajectory optimisation of a Starship-like flip-and-landing: "
        "the paper's model solved by Ipopt with hard constraints, every answer re-simulated.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    solve = sub.add_parser(
        "solve",
        help="solve one case with Ipopt and verify it",
        description="Solve a case with Ipopt (hard throttle, gimbal and terminal constraints), "
        "re-simulate the controls with scipy's adaptive integrator, print a summary and write "
        "solution_ipopt.json (SI units) into the run directory.",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    solve.add_argument("--case", default="1", help="1, 2, or a path to a TOML case file (default: 1)")
    solve.add_argument("--cd", type=float, help="override the constant drag coefficient C_D [-]")
    solve.add_argument(
        "--transcription",
        choices=sorted(TRANSCRIPTIONS),
        default="multiple-shooting",
        help="NLP transcription (default: multiple-shooting on the simulator's RK4 map)",
    )
    solve.add_argument("--nodes", type=_integer, help="number of control intervals K (default: case file)")
    solve.add_argument("--free-time", action="store_true", help="optimise t_f within the case-file bounds")
    solve.add_argument("--out", type=Path, help="run directory (default: runs/<case>-cd<C_D>/)")
    solve.add_argument("--verbose", action="store_true", help="show Ipopt's iteration log")
    solve.set_defaults(func=cmd_solve)
    return parser


def cmd_solve(args: argparse.Namespace) -> int:
    case = with_overrides(load_case(args.case), drag_coefficient=args.cd, nodes=args.nodes)
    problem = build_problem(case)
    out = args.out or default_out_dir(case)
    solution, _ = solve_ipopt(problem, args.transcription, free_time=args.free_time, verbose=args.verbose)
    path = save_solution(solution, problem, out / "solution_ipopt.json")
    solutions = {"ipopt": solution}
    write_json(out / "report.json", {"case": case.to_dict(), "solutions": summary_rows(solutions)})
    print_table(summary_table(solutions, title=f"{case.name}  ({problem.nodes} intervals, {args.transcription})"))
    if not solution.success:
        reasons = "; ".join(solution.verification.failures) or "Ipopt did not converge"
        print(f"flipnlp: not verified: Ipopt status {solution.status}; {reasons}", file=sys.stderr)
    print(f"wrote {path}")
    return 0 if solution.success else 1


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CaseError as exc:
        print(f"flipnlp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flipnlp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
