"""``flipnlp solve`` (Adam, then Ipopt warm and cold, optionally PTR, all verified) and ``flipnlp warmstart``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flipnlp.case import Case
from flipnlp.cli.common import (
    EXAMPLES,
    add_case_arguments,
    add_compile_arguments,
    evaluation_of,
    headless,
    integer,
    notify_fallback,
    one_phase,
    problem_from_args,
    warn,
)
from flipnlp.errors import InputError
from flipnlp.methods import PTR_STARTS
from flipnlp.sections import ConstantDragAero
from flipnlp.solvers.adam_settings import GRAD_ROUTES, AdamSettings
from flipnlp.transcription.schemes import TRANSCRIPTIONS

METHOD_NAMES = ("adam", "ipopt", "ptr")
DEFAULT_METHODS = ("adam", "ipopt")


def method_list(text: str) -> tuple[str, ...]:
    """``--methods``: comma-separated names from :data:`METHOD_NAMES`, each once, Ipopt among them."""
    names = tuple(part.strip() for part in text.split(","))
    for name in names:
        if name not in METHOD_NAMES:
            raise argparse.ArgumentTypeError(f"unknown method {name!r} (choose from {', '.join(METHOD_NAMES)})")
    if len(set(names)) < len(names):
        raise argparse.ArgumentTypeError(f"a method named twice in {text!r}")
    if "ipopt" not in names:
        raise argparse.ArgumentTypeError("must include ipopt (the optimum the others are compared with)")
    return names


def skips_adam(args: argparse.Namespace) -> bool:
    """Whether the command line leaves Adam out (``--no-adam``, or ``--methods`` without it)."""
    return args.no_adam or "adam" not in args.methods


def default_out_dir(case: Case, args: argparse.Namespace) -> Path:
    """``runs/<case>[-cd<C_D>]-<transcription>-K<nodes>[-free][-ptr[-<start>]][-from-<file>|-noadam|-<grad>][-adam<N>]/``.

    One directory per kind of run, so runs of different settings never share one.
    """
    parts = [case.name]
    if isinstance(case.aero, ConstantDragAero):
        parts.append(f"cd{case.aero.drag_coefficient:g}")
    parts += [args.transcription.replace("multiple-", ""), f"K{case.time.nodes}"]
    if args.free_time:
        parts.append("free")
    elif args.final_time is not None:
        parts.append(f"tf{args.final_time:g}")
    if args.refine:
        parts.append("refine")
    if case.flip.enforce:
        parts.append(f"flip{case.flip.max_time_s:g}")
    if "ptr" in args.methods:
        parts.append("ptr" if args.ptr_start == "cold" else f"ptr-{args.ptr_start}")
    if args.warm_start:
        parts.append(f"from-{args.warm_start.stem}")
    elif skips_adam(args):
        parts.append("noadam")
    else:
        parts += [args.grad] if args.grad != "casadi" else []
        parts += [f"adam{args.adam_iterations}"] if args.adam_iterations is not None else []
    return Path("runs") / "-".join(parts)


def add_adam_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("Adam (the paper's method; defaults from the case file's [adam] table)")
    group.add_argument("--adam-iterations", type=integer, metavar="N", help="iterations (paper: 5000)")
    group.add_argument("--lr-max", type=float, metavar="LR", help="initial learning rate (paper: 1e-3)")
    group.add_argument("--lr-min", type=float, metavar="LR", help="final learning rate of the cosine schedule (1e-5)")
    group.add_argument("--terminal-weight", type=float, metavar="W", help="weight of the terminal-error penalty")
    group.add_argument("--path-weight", type=float, metavar="W", help="weight of the below-pad and dry-mass penalty")
    group.add_argument(
        "--grad",
        choices=GRAD_ROUTES,
        default="casadi",
        help="gradient route: casadi (fast, default), torch (plain autograd reference), "
        "adjoint (torchdiffeq Neural ODE)",
    )
    group.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def adam_settings(args: argparse.Namespace, problem) -> AdamSettings:
    """The case's [adam] table with the command line's overrides (the library validates them)."""
    names = ("lr_max", "lr_min", "terminal_weight", "path_weight", "grad")
    return AdamSettings.from_case(problem, iterations=args.adam_iterations, **{n: getattr(args, n) for n in names})


def add_nlp_arguments(solve: argparse.ArgumentParser) -> None:
    """The NLP group of ``solve``: transcription, t_f, refinement, the flip limit, methods and starts."""
    nlp = solve.add_argument_group("NLP")
    nlp.add_argument(
        "--transcription",
        choices=sorted(TRANSCRIPTIONS),
        default="multiple-shooting",
        help="multiple-shooting (on the simulator's RK4 map, default) or collocation (Legendre)",
    )
    nlp.add_argument("--free-time", action="store_true", help="optimise t_f within the case-file bounds")
    nlp.add_argument("--final-time", type=float, metavar="S", help="the fixed t_f [s] (default: the case file's)")
    nlp.add_argument(
        "--refine",
        action="store_true",
        help="mesh refinement: split the intervals whose one-step error exceeds the case's [refine] tolerance "
        "and re-solve until the re-simulation verifies (writes the refined optimum as solution_ipopt.json)",
    )
    nlp.add_argument(
        "--max-flip-time",
        type=float,
        metavar="S",
        help="enforce a flip of at most S seconds on Ipopt (the report's measure; Adam only reports it)",
    )
    nlp.add_argument(
        "--methods",
        type=method_list,
        default=DEFAULT_METHODS,
        metavar="LIST",
        help="the methods to run and compare, from adam, ipopt, ptr (successive convexification, its QP solver "
        "the case's ptr.subproblem_solver; writes solution_ptr.json), e.g. adam,ipopt,ptr; ipopt is always among "
        "them (default: adam,ipopt)",
    )
    nlp.add_argument(
        "--ptr-start",
        choices=PTR_STARTS,
        default="cold",
        help="where PTR starts: the library's cold guess, Ipopt's warm start (Adam's solution or --warm-start), "
        "or Ipopt's optimum",
    )
    nlp.add_argument("--no-adam", action="store_true", help="skip Adam: Ipopt from the simple cold guess only")
    nlp.add_argument("--warm-start", type=Path, metavar="FILE", help="warm-start Ipopt from a file instead of Adam")
    nlp.add_argument("--verbose", action="store_true", help="show Ipopt's iteration log")
    nlp.add_argument(
        "--sensitivities",
        action="store_true",
        help="d fuel and d objective of the optimum per unit of C_D, target x/y, t_f, thrust, I_sp, J_z "
        "(KKT sensitivity; written to solution_ipopt.json)",
    )


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """The ``solve`` and ``warmstart`` commands."""
    solve = sub.add_parser(
        "solve",
        help="Adam, then Ipopt warm-started from it (and cold), optionally PTR, all verified",
        description="Run the paper's Adam optimiser, warm-start Ipopt (hard throttle, gimbal and "
        "terminal constraints) from its solution, solve cold as well, optionally solve the same NLP by "
        "successive convexification (--methods adam,ipopt,ptr), re-simulate every answer with "
        "scipy's adaptive integrator, print a side-by-side table and write solution_adam.json, "
        "solution_ipopt.json, solution_ptr.json and report.json (SI units) into the run directory. "
        "Exit code 0 when the Ipopt optimum verified, 1 when it did not, 2 for bad input.",
        epilog=EXAMPLES,
    )
    add_case_arguments(solve)
    add_nlp_arguments(solve)
    add_adam_arguments(solve)
    add_compile_arguments(solve)
    solve.add_argument(
        "--out",
        type=Path,
        help="run directory (default: runs/<case>-cd<C_D>-<transcription>-K<nodes>[-free]..., named by the "
        "settings); one run per directory, described by its run.json; re-running the same command replaces it",
    )
    solve.add_argument(
        "--overwrite", action="store_true", help="replace another run in --out (its files only, nothing else)"
    )
    solve.add_argument(
        "--no-plots", action="store_true", help="skip the figures (PNG; 'flipnlp plot RUN_DIR' redraws them, with SVG)"
    )
    solve.set_defaults(func=cmd_solve)

    warm = sub.add_parser(
        "warmstart",
        help="run Adam and write its solution as a warm-start file",
        description="Run the paper's Adam optimiser and write time grid, states and controls (SI, JSON; "
        "docs/solution-format.md) for Ipopt or any other solver. Load it with "
        "'flipnlp solve --warm-start FILE' (any K: it is resampled).",
    )
    add_case_arguments(warm)
    add_adam_arguments(warm)
    add_compile_arguments(warm)
    warm.add_argument("--out", type=Path, required=True, metavar="FILE", help="warm-start file to write (.json)")
    warm.set_defaults(func=cmd_warmstart)


def cmd_solve(args: argparse.Namespace) -> int:
    from flipnlp.io.run_dir import prepare_run_dir, save_run
    from flipnlp.io.warmstart import load_warm_start
    from flipnlp.report import (
        comparison_rows,
        phase_table,
        print_table,
        refinement_table,
        run_title,
        sensitivity_table,
        summary_table,
    )
    from flipnlp.studies.crosscheck import run_crosscheck

    case, problem = problem_from_args(args)
    out = args.out or default_out_dir(case, args)
    warm = load_warm_start(args.warm_start, problem, args.free_time, warn=warn) if args.warm_start else None
    no_adam = skips_adam(args)
    if case.phase and not (no_adam or warm is not None):
        warn(f"flipnlp: notice: {case.name} has {len(case.phase)} phases: Adam (the paper's one-phase method) skipped")
    ptr = args.ptr_start if "ptr" in args.methods else None
    if ptr is not None and case.flip.enforce:
        raise InputError("--methods: ptr does not search the flip window of --max-flip-time (Ipopt does); drop one")
    if ptr == "warm" and warm is None and (no_adam or case.phase):
        raise InputError("--ptr-start: warm needs Adam's solution (adam in --methods) or --warm-start FILE")
    adam = None if (no_adam or warm is not None or case.phase) else adam_settings(args, problem)
    prepare_run_dir(out, case, args.overwrite, sys.argv)  # refuse a file or another run's directory before any work
    check = run_crosscheck(
        problem,
        args.transcription,
        free_time=args.free_time,
        adam=adam,
        warm_start=warm,
        verbose=args.verbose,
        progress=not args.no_progress,
        evaluation=evaluation_of(args),
        sensitivities=args.sensitivities,
        refine=args.refine,
        ptr=ptr,
    )
    notify_fallback(check.solutions.values())
    reference = check.reference
    written = save_run(
        out, problem, check, transcription=args.transcription, free_time=args.free_time, command=sys.argv
    )
    if not args.no_plots:
        headless()
        from flipnlp.plots.run_figures import plot_run

        written += plot_run(out, formats=("png",))  # 'flipnlp plot' adds SVG
    title = run_title(case, problem.nodes, args.transcription, args.free_time)
    print_table(summary_table(check.solutions, title=title, extra_rows=comparison_rows(check)))
    if check.refined is not None:
        print_table(refinement_table(check.refined.passes))
    if reference.phases:
        print_table(phase_table(reference, check.reference_label))
    if reference.sensitivities:
        print_table(sensitivity_table(reference.sensitivities, check.reference_label))
    if not reference.success:
        reasons = "; ".join(reference.verification.failures) or "Ipopt did not converge"
        print(f"flipnlp: not verified: Ipopt status {reference.status}; {reasons}", file=sys.stderr)
    for path in written:
        print(f"wrote {path}")
    return 0 if reference.success else 1


def cmd_warmstart(args: argparse.Namespace) -> int:
    from flipnlp.io.warmstart import save_warm_start
    from flipnlp.solvers.adam import run_adam
    from flipnlp.studies.crosscheck import adam_solution

    case, problem = problem_from_args(args)
    one_phase(case, "warmstart (Adam, the paper's one-phase method)")
    settings = adam_settings(args, problem)
    if args.out.is_dir():
        raise InputError(f"--out: {args.out} is a directory; give a file name such as ws.json")
    if args.out.parent.exists() and not args.out.parent.is_dir():
        raise InputError(f"--out: {args.out.parent} is a file, not a directory")
    result = run_adam(problem, settings, progress=not args.no_progress, evaluation=evaluation_of(args))
    solution = adam_solution(problem, result, settings)
    notify_fallback([solution])
    path = save_warm_start(args.out, problem, result.states, result.controls, result.final_time, solution.method)
    v = solution.verification
    print(
        f"Adam {result.status} after {result.iterations} iterations ({result.solve_time_s:.2f} s): "
        f"re-simulated terminal miss {v.position_error_m:.3g} m, {v.velocity_error_mps:.3g} m/s, "
        f"fuel {v.fuel_kg:.1f} kg"
    )
    print(f"wrote {path}")
    return 0
