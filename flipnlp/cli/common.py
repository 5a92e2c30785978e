"""What every command shares: the parser's one-line errors, the case and evaluation options, small helpers."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from flipnlp.case import Case, load_case, with_overrides
from flipnlp.errors import InputError
from flipnlp.problem import build_problem
from flipnlp.solvers.codegen import Evaluation
from flipnlp.studies.batch import Batch

EXAMPLES = """\
examples:
  flipnlp solve --case 1 --cd 1.0                 the main job: Adam vs Ipopt, paper case 1, C_D = 1.0
  flipnlp solve --case 1 --cd 1.5 --transcription collocation --nodes 180
  flipnlp solve --case 1 --no-adam --free-time    Ipopt alone, optimal final time
  flipnlp solve --case 1 --methods adam,ipopt,ptr three methods side by side (PTR: successive convexification)
  flipnlp solve --case 2                          the learned aerodynamic surrogate
  flipnlp warmstart --case 1 --out ws.json && flipnlp solve --case 1 --warm-start ws.json --nodes 180
"""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the examples' layout and shows every option's default (when it has one)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text or default in (None, False, argparse.SUPPRESS) or action.option_strings == []:
            return text
        shown = " ".join(map(str, default)) if isinstance(default, list) else default
        return f"{text} (default: {shown})"


class Parser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line, exit code 2, with flipnlp's one prefix."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f" ({command})" if command else ""
        self.exit(2, f"flipnlp: error{where}: {message} (see --help)\n")


def integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def number_list(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def add_case_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("case")
    group.add_argument("--case", default="1", help="1, 2, or a path to a TOML case file (default: 1)")
    group.add_argument("--cd", type=float, help="override the constant drag coefficient C_D [-] (case 1)")
    group.add_argument("--nodes", type=integer, help="number of control intervals K (default: case file, 90)")


def add_compile_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("evaluation (docs/benchmarks.md)")
    group.add_argument(
        "--no-compile",
        action="store_true",
        help="evaluate in CasADi's virtual machine instead of generated C (the default compiles each new "
        "structure once with the system C compiler, then loads it from the cache)",
    )
    group.add_argument(
        "--cache-dir",
        type=Path,
        metavar="DIR",
        help="compiled-code cache (default: $FLIPNLP_CACHE_DIR, else ~/.cache/flipnlp)",
    )


def add_certification_arguments(parser: argparse.ArgumentParser) -> None:
    """``--confidence`` of every interval, and a sequential study's ``--target-rate`` and ``--max-runs``."""
    group = parser.add_argument_group("certified rates (docs/results.md, 'Certified rates')")
    group.add_argument(
        "--confidence",
        type=float,
        default=0.95,
        help="confidence of the exact (Clopper-Pearson) interval on every rate",
    )
    group.add_argument(
        "--target-rate",
        type=float,
        metavar="RATE",
        help="a sequential study: draw until 'rate >= RATE' (e.g. 0.9973; closed-loop: the full guidance's "
        "landing rate, sweep: Ipopt warm's verified rate) is shown or refuted at --confidence, or --max-runs "
        "are drawn (its looks planned before the first run)",
    )
    group.add_argument(
        "--max-runs",
        type=integer,
        metavar="N",
        help="the sequential study's most runs or samples (default: 4x the failure-free count that would show "
        "the claim)",
    )


def plan_of(args: argparse.Namespace):
    """With ``--target-rate``, the sequential study's plan (at most ``--max-runs``); else None. Checks
    ``--confidence`` either way, before any work."""
    from flipnlp.studies.confidence import check_confidence, runs_to_show, sequential_plan

    check_confidence(args.confidence)
    if args.target_rate is None:
        return None
    most = args.max_runs or 4 * runs_to_show(args.target_rate, args.confidence)
    return sequential_plan(args.target_rate, args.confidence, most)


def evaluation_of(args: argparse.Namespace) -> Evaluation:
    """Generated C unless ``--no-compile``, cached in ``--cache-dir`` (the library's default is the VM)."""
    return Evaluation(compile=not args.no_compile, cache_dir=args.cache_dir)


def batch_of(args: argparse.Namespace) -> Batch:
    """``--workers``, ``--dask``, ``--resume`` and ``--no-progress``, with this command line recorded."""
    return Batch(workers=args.workers, dask_address=args.dask, resume=args.resume, progress=not args.no_progress,
                 command=sys.argv)  # fmt: skip


def notify_fallback(solutions) -> None:
    """One line on stderr when code generation was asked for but could not run."""
    notices = {s.build.get("notice") for s in solutions} - {None}
    for notice in sorted(notices):
        warn(f"flipnlp: notice: {notice}")


def case_from_args(args: argparse.Namespace) -> Case:
    """``--case`` with ``--cd``, ``--nodes`` and (where the command has them) ``--max-flip-time`` and
    ``--final-time``."""
    flip, final = getattr(args, "max_flip_time", None), getattr(args, "final_time", None)
    return with_overrides(load_case(args.case), drag_coefficient=args.cd, nodes=args.nodes, max_flip_time=flip,
                          final_time=final)  # fmt: skip


def one_phase(case: Case, command: str) -> Case:
    """``case``, refused with a one-line error when it has ``[[phase]]`` tables: ``command`` flies one phase."""
    if case.phase:
        raise InputError(f"--case: {case.name} has {len(case.phase)} phases; {command} takes one-phase cases only")
    return case


def problem_from_args(args: argparse.Namespace):
    case = case_from_args(args)
    if case.phase and getattr(args, "sensitivities", False):
        raise InputError("--sensitivities: not for a phased case (its limits are per phase, not the parameters moved)")
    if case.phase and case.flip.enforce:
        raise InputError("--max-flip-time: the flip window needs one phase; a phased case bounds its phases' durations")
    if case.flip.enforce and getattr(args, "free_time", False):
        raise InputError("--max-flip-time: needs a fixed t_f (the flip window is counted in nodes); drop --free-time")
    if case.flip.enforce and getattr(args, "sensitivities", False):
        raise InputError("--sensitivities: not with an enforced flip limit (its window is outside the linearisation)")
    return case, build_problem(case)


def warn(message: str) -> None:
    print(message, file=sys.stderr)


def headless() -> None:
    """Draw without a display (the CLI writes files; a notebook keeps its own backend)."""
    import matplotlib

    matplotlib.use("Agg")


PARAMETER_FLAGS = {
    "drag_coefficient": "--cd",
    "fmt": "--format",
    "settings": "--set",
    "iterations": "--adam-iterations",
}
"""Library parameters whose flag is not spelled like them (the others are: ``adam_iterations`` is
``--adam-iterations``)."""


def as_flags(message: str, parser: argparse.ArgumentParser) -> str:
    """A library message with each backticked parameter (```runs`: must be >= 1``, :mod:`flipnlp.errors`) shown
    as the flag that sets it in ``parser``'s command (``--runs: must be >= 1``)."""
    flags = dict(PARAMETER_FLAGS)
    for action in parser._actions:  # argparse keeps no public list of a parser's options
        if action.option_strings:
            flags.setdefault(action.dest, max(action.option_strings, key=len))
    return re.sub(r"`(\w+)`", lambda m: flags.get(m[1], m[1]), message)
