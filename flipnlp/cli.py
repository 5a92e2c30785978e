"""Command-line interface: ``flipnlp solve`` and friends.

Exit codes: 0 verified success, 1 a solver ran but its result did not verify,
2 bad input (a one-line message naming the field; nothing is written).
Heavy libraries (scipy, matplotlib, torch) are imported inside the commands,
so ``--help`` answers at once.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flipnlp import __version__
from flipnlp.adam import GRAD_ROUTES, AdamSettings
from flipnlp.case import Case, CaseError, ConstantDragAero, load_case, resolve_case_path, with_overrides
from flipnlp.closedloop import METHODS
from flipnlp.mlp import ACTIVATIONS
from flipnlp.problem import build_problem
from flipnlp.surrogate import SURROGATE_DIR
from flipnlp.transcription import TRANSCRIPTIONS

EXAMPLES = """\
examples:
  flipnlp solve --case 1 --cd 1.0                 the main job: Adam vs Ipopt, paper case 1, C_D = 1.0
  flipnlp solve --case 1 --cd 1.5 --transcription collocation --nodes 180
  flipnlp solve --case 1 --no-adam --free-time    Ipopt alone, optimal final time
  flipnlp solve --case 2                          the learned aerodynamic surrogate
  flipnlp warmstart --case 1 --out ws.json && flipnlp solve --case 1 --warm-start ws.json --nodes 180
"""


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the examples' layout and shows every option's default (when it has one)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if "default" in text or default in (None, False, argparse.SUPPRESS) or action.option_strings == []:
            return text
        shown = " ".join(map(str, default)) if isinstance(default, list) else default
        return f"{text} (default: {shown})"


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage mistake in one line, exit code 2, with flipnlp's one prefix."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f" ({command})" if command else ""
        self.exit(2, f"flipnlp: error{where}: {message} (see --help)\n")


def default_out_dir(case: Case, args: argparse.Namespace) -> Path:
    """``runs/<case>[-cd<C_D>]-<transcription>-K<nodes>[-free][-warm-<file>|-noadam|-<grad>][-adam<N>]/``.

    One directory per kind of run, so runs of different settings never share one.
    """
    parts = [case.name]
    if isinstance(case.aero, ConstantDragAero):
        parts.append(f"cd{case.aero.drag_coefficient:g}")
    parts += [args.transcription.replace("multiple-", ""), f"K{case.time.nodes}"]
    if args.free_time:
        parts.append("free")
    if case.flip.enforce:
        parts.append(f"flip{case.flip.max_time_s:g}")
    if args.warm_start:
        parts.append(f"warm-{args.warm_start.stem}")
    elif args.no_adam:
        parts.append("noadam")
    else:
        parts += [args.grad] if args.grad != "casadi" else []
        parts += [f"adam{args.adam_iterations}"] if args.adam_iterations is not None else []
    return Path("runs") / "-".join(parts)


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _add_case_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("case")
    group.add_argument("--case", default="1", help="1, 2, or a path to a TOML case file (default: 1)")
    group.add_argument("--cd", type=float, help="override the constant drag coefficient C_D [-] (case 1)")
    group.add_argument("--nodes", type=_integer, help="number of control intervals K (default: case file, 90)")


def _add_compile_arguments(parser: argparse.ArgumentParser) -> None:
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


def _compile_options(args: argparse.Namespace) -> dict:
    return {"compile": not args.no_compile, "cache_dir": args.cache_dir}


def _notify_fallback(solutions) -> None:
    """One line on stderr when code generation was asked for but could not run."""
    notices = {s.build.get("notice") for s in solutions} - {None}
    for notice in sorted(notices):
        _warn(f"flipnlp: notice: {notice}")


def _add_adam_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("Adam (the paper's method; defaults from the case file's [adam] table)")
    group.add_argument("--adam-iterations", type=_integer, metavar="N", help="iterations (paper: 5000)")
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


ADAM_FLAGS = {
    "iterations": "--adam-iterations",
    "lr_max": "--lr-max",
    "lr_min": "--lr-min",
    "terminal_weight": "--terminal-weight",
    "path_weight": "--path-weight",
    "grad": "--grad",
}


def _adam_settings(args: argparse.Namespace, problem) -> AdamSettings:
    """The case's [adam] table with the command line's overrides; the library validates, errors name the flag."""
    overrides = {name: getattr(args, flag[2:].replace("-", "_")) for name, flag in ADAM_FLAGS.items()}
    try:
        return AdamSettings.from_case(problem, **overrides)
    except CaseError as exc:
        message = str(exc)
        for name, flag in ADAM_FLAGS.items():
            message = message.replace(f"adam.{name}:", f"{flag}:")
        raise CaseError(message) from None


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="flipnlp",
        description="Trajectory optimisation of a Starship-like flip-and-landing: the paper's Adam "
        "method and an Ipopt optimum with hard constraints, side by side, every answer re-simulated.",
        epilog=EXAMPLES,
    )
    parser.add_argument("--version", action="version", version=f"flipnlp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    solve = sub.add_parser(
        "solve",
        help="Adam, then Ipopt warm-started from it (and cold), all verified",
        description="Run the paper's Adam optimiser, warm-start Ipopt (hard throttle, gimbal and "
        "terminal constraints) from its solution, solve cold as well, re-simulate every answer with "
        "scipy's adaptive integrator, print a side-by-side table and write solution_adam.json, "
        "solution_ipopt.json and report.json (SI units) into the run directory. "
        "Exit code 0 when the Ipopt optimum verified, 1 when it did not, 2 for bad input.",
        epilog=EXAMPLES,
    )
    _add_case_arguments(solve)
    nlp = solve.add_argument_group("NLP")
    nlp.add_argument(
        "--transcription",
        choices=sorted(TRANSCRIPTIONS),
        default="multiple-shooting",
        help="multiple-shooting (on the simulator's RK4 map, default) or collocation (Legendre)",
    )
    nlp.add_argument("--free-time", action="store_true", help="optimise t_f within the case-file bounds")
    nlp.add_argument(
        "--max-flip-time",
        type=float,
        metavar="S",
        help="enforce a flip of at most S seconds on Ipopt (the report's measure; Adam only reports it)",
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
    _add_adam_arguments(solve)
    _add_compile_arguments(solve)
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
    _add_case_arguments(warm)
    _add_adam_arguments(warm)
    _add_compile_arguments(warm)
    warm.add_argument("--out", type=Path, required=True, metavar="FILE", help="warm-start file to write (.json)")
    warm.set_defaults(func=cmd_warmstart)

    train = sub.add_parser(
        "train-surrogate",
        help="train the aerodynamic MLP on a CSV table (case 2)",
        description="Fit the MLP f(sin a, cos a) -> (CL, CD, CM) to a table (CSV with alpha_deg,CL,CD,CM and "
        "'# key = value' lines for reference_area_m2, reference_length_m, moment_ref_from_nose_m; see "
        "docs/aero.md), report train and held-out errors, and write mlp.safetensors, mlp.json and fit.png. "
        "Point a case's aero.weights at the output folder to use it.",
    )
    train.add_argument("--data", type=Path, default=SURROGATE_DIR / "aero_table.csv", help="training table (CSV)")
    train.add_argument(
        "--validation",
        type=Path,
        help="held-out table (CSV); default: surrogate/aero_validation.csv when --data is the shipped table",
    )
    train.add_argument("--out", type=Path, default=Path("runs/surrogate"), help="output folder")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--epochs", type=_integer, default=3000, help="Adam epochs before the L-BFGS polish")
    train.add_argument("--widths", type=_integer, nargs="+", default=[12, 12], help="hidden layer widths")
    train.add_argument("--activation", choices=ACTIVATIONS, default="tanh")
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    train.set_defaults(func=cmd_train_surrogate)

    plot = sub.add_parser(
        "plot",
        help="draw the figures of a run directory",
        description="Read solution_ipopt.json and solution_adam.json from RUN_DIR and write controls, "
        "trajectory, states and convergence figures (PNG and SVG, SI units, Adam and Ipopt overlaid).",
    )
    plot.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    plot.set_defaults(func=cmd_plot)

    export = sub.add_parser(
        "export",
        help="write a run's trajectories as CSV (or .mat) for other tools",
        description="Write solution_ipopt.csv and solution_adam.csv (or .mat) beside the run's solution files: "
        "one row per node time with the eight states (SI) and the controls held from that time to the next.",
    )
    export.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    export.add_argument("--format", choices=("csv", "mat"), default="csv", help="file format")
    export.set_defaults(func=cmd_export)

    animate = sub.add_parser(
        "animate",
        help="animate a run's optimum: the vehicle, its thrust and the pad (GIF, or MP4 with ffmpeg)",
        description="Draw the run's Ipopt optimum frame by frame (one frame per node): the vehicle, the exhaust "
        "(from the base, length proportional to the thrust, along the gimballed thrust line) and the path flown.",
    )
    animate.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    animate.add_argument("--out", type=Path, help="file to write, .gif or .mp4 (default: RUN_DIR/flip.gif)")
    animate.add_argument("--fps", type=_integer, default=15, help="frames per second")
    animate.set_defaults(func=cmd_animate)

    compare = sub.add_parser(
        "compare",
        help="one table and one figure for several runs (C_D 0.5/1.0/1.5, shooting vs collocation...)",
        description="Read each RUN_DIR's Ipopt optimum and report, print their numbers side by side with the "
        "fuel difference to the first run, and draw their paths, thrust and pitch overlaid.",
    )
    compare.add_argument("run_dirs", type=Path, nargs="+", metavar="RUN_DIR")
    compare.add_argument("--out", type=Path, default=Path("runs/compare.png"), help="figure to write (PNG)")
    compare.set_defaults(func=cmd_compare)

    case = sub.add_parser(
        "case",
        help="show the effective case file (after --cd / --nodes), a starting point for your own",
        description="Print the case as TOML after the overrides, every key with its value in SI units "
        "(docs/model.md explains each). Save it, edit it, and pass it to --case.",
    )
    case.add_argument("action", choices=("show",), help="what to do with the case")
    _add_case_arguments(case)
    case.set_defaults(func=cmd_case)

    sweep = sub.add_parser(
        "sweep",
        help="dispersion sweep: many initial states, Ipopt cold, Adam and Ipopt warm each, verified",
        description="Solve N dispersed initial states (uniform within the case's [sweep] half-widths) for each "
        "C_D by Ipopt cold, Adam and Ipopt warm-started from Adam; verify each; append one row per sample to "
        "OUT/rows.jsonl as it finishes; write summary.json and sweep.png. Runs on a local process pool, or on "
        "a Dask cluster with --dask. An interrupted sweep continues with --resume.",
    )
    sweep.add_argument("--case", default="1", help="1, 2, or a path to a TOML case file (default: 1)")
    sweep.add_argument("--cd", type=_cd_list, help="comma-separated drag coefficients, e.g. 0.5,1.0,1.5 (case 1)")
    sweep.add_argument("--dispersions", type=_integer, default=20, metavar="N", help="samples per C_D (default 20)")
    sweep.add_argument("--seed", type=int, default=0, help="random seed of the dispersions")
    sweep.add_argument("--adam-iterations", type=_integer, metavar="N", help="Adam iterations (default: case file)")
    sweep.add_argument("--workers", type=_integer, help="local worker processes (default: all cores)")
    sweep.add_argument("--dask", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    sweep.add_argument("--resume", action="store_true", help="continue OUT/rows.jsonl, skipping finished samples")
    _add_compile_arguments(sweep)
    sweep.add_argument("--out", type=Path, required=True, help="sweep directory")
    sweep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    sweep.set_defaults(func=cmd_sweep)

    pareto = sub.add_parser(
        "pareto",
        help="fuel against the flip-time limit and against t_f, every point verified",
        description="Solve the case with Ipopt (cold start, fixed t_f) for each flip-time limit, from the "
        "unconstrained optimum down to infeasibility, and for each fixed final time, plus the free-time "
        "optimum; verify every point; write pareto.json and pareto.png (Table 1's 2.4 s and the engine-only "
        "rest-to-rest bound of docs/model.md marked) and print both fronts.",
    )
    _add_case_arguments(pareto)
    pareto.add_argument("--flip-times", type=_cd_list, default=[12, 9, 6, 4, 3, 2.4, 2, 1.5, 1], metavar="S,S,...",
                        help="flip-time limits [s]")  # fmt: skip
    pareto.add_argument("--final-times", type=_cd_list, default=[14, 15, 16, 18, 20, 22, 25, 30], metavar="S,S,...",
                        help="fixed final times [s]")  # fmt: skip
    _add_compile_arguments(pareto)
    pareto.add_argument("--out", type=Path, required=True, help="output directory")
    pareto.set_defaults(func=cmd_pareto)

    closed = sub.add_parser(
        "closed-loop",
        help="closed-loop guidance under disturbances: open loop, LQR and re-planning, landing rates",
        description="Draw RUNS disturbed versions of the vehicle and the air from the case's [disturbance] "
        "table (thrust bias and drift, gimbal misalignment, actuator lag, aerodynamic error or another "
        "case's aerodynamics, wind and gusts, I_sp, mass, initial state, navigation noise) and fly each "
        "four ways in the truth model: the nominal optimum played back (open_loop), tracked by time-varying "
        "LQR ([lqr] weights, lqr), re-planning from the measured state every guidance.replan_every_s without "
        "aids (closed_loop_naive), and re-planning with online estimation of thrust, drag and wind and a "
        "throttle reserve (closed_loop; once the reserve is released, re-plans first try the favourable "
        "alternative the data cannot yet rule out). One row per "
        "run and method goes to OUT/rows.jsonl as it finishes; summary.json, closed_loop.png (touchdown "
        "errors, landing rate per disturbance) and closed_loop_run.png (one run, its successive plans over "
        "the flown path) follow. Exit 0 when every run flew (whatever it landed), 1 when a run raised, 2 "
        "for bad input.",
        epilog="examples:\n"
        "  flipnlp closed-loop --case 1 --cd 1.0 --runs 200 --seed 7 --out runs/cl\n"
        "  flipnlp closed-loop --case 1 --truth-aero 2 --runs 200 --out runs/cl-mismatch\n"
        "  flipnlp closed-loop --set disturbance.thrust_bias=0.05 --set guidance.estimate=false --out runs/x\n"
        "  flipnlp closed-loop --case 1 --runs 200 --seed 7 --methods open_loop,lqr --out runs/cl-lqr\n",
    )
    _add_case_arguments(closed)
    closed.add_argument("--runs", type=_integer, default=50, help="disturbed runs")
    closed.add_argument("--seed", type=int, default=0, help="random seed of the draws")
    closed.add_argument(
        "--methods",
        type=lambda text: tuple(m.strip() for m in text.split(",") if m.strip()),
        default=METHODS,
        metavar="M1,M2",
        help=f"the methods to fly, comma-separated (default: all: {','.join(METHODS)}); the draws do not depend on it",
    )
    group = closed.add_argument_group(
        "disturbances and guidance (case file [disturbance], [guidance], [touchdown], [lqr])"
    )
    group.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one key, e.g. disturbance.wind_mps=8 or guidance.thrust_reserve=0 (repeatable)",
    )
    group.add_argument("--truth-aero", metavar="CASE", help="the truth flies this case's [aero] (e.g. 2: mismatch)")
    group.add_argument("--replan-every", type=float, metavar="S", help="re-plan interval [s]")
    group.add_argument("--no-estimation", action="store_true", help="closed_loop without the online estimate")
    group.add_argument("--reserve", type=float, metavar="FRACTION", help="throttle reserve of closed_loop [-]")
    group.add_argument("--save-runs", action="store_true", help="write every run, re-flyable, to OUT/runs/")
    group.add_argument("--show-run", type=_integer, default=0, metavar="N", help="the run drawn in closed_loop_run.png")
    closed.add_argument("--workers", type=_integer, help="local worker processes (default: all cores)")
    closed.add_argument("--dask", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    closed.add_argument("--resume", action="store_true", help="continue OUT/rows.jsonl, skipping finished runs")
    _add_compile_arguments(closed)
    closed.add_argument("--out", type=Path, required=True, help="output directory")
    closed.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    closed.set_defaults(func=cmd_closed_loop)
    return parser


def _problem(args: argparse.Namespace):
    flip = getattr(args, "max_flip_time", None)
    case = with_overrides(load_case(args.case), drag_coefficient=args.cd, nodes=args.nodes, max_flip_time=flip)
    if case.flip.enforce and getattr(args, "free_time", False):
        raise CaseError("--max-flip-time: needs a fixed t_f (the flip window is counted in nodes); drop --free-time")
    if case.flip.enforce and getattr(args, "sensitivities", False):
        raise CaseError("--sensitivities: not with an enforced flip limit (its window is outside the linearisation)")
    return case, build_problem(case)


def _warn(message: str) -> None:
    print(message, file=sys.stderr)


def _headless() -> None:
    """Draw without a display (the CLI writes files; a notebook keeps its own backend)."""
    import matplotlib

    matplotlib.use("Agg")


def cmd_solve(args: argparse.Namespace) -> int:
    from flipnlp.crosscheck import run_crosscheck
    from flipnlp.report import print_table, sensitivity_table, summary_table
    from flipnlp.run import prepare_run_dir, save_run, write_manifest
    from flipnlp.warmstart import load_warm_start

    case, problem = _problem(args)
    out = args.out or default_out_dir(case, args)
    warm = load_warm_start(args.warm_start, problem, args.free_time, warn=_warn) if args.warm_start else None
    adam = None if (args.no_adam or warm is not None) else _adam_settings(args, problem)
    prepare_run_dir(out, case, args.overwrite)  # refuse a file or another run's directory before any work
    check = run_crosscheck(
        problem,
        args.transcription,
        free_time=args.free_time,
        adam=adam,
        warm_start=warm,
        verbose=args.verbose,
        progress=not args.no_progress,
        **_compile_options(args),
    )
    _notify_fallback(check.solutions.values())
    reference = check.reference
    if args.sensitivities and check.results[check.reference_label].converged:
        from flipnlp.sensitivity import sensitivities

        found = sensitivities(check.nlp, check.results[check.reference_label], problem)
        reference.sensitivities = {name: s.to_dict() for name, s in found.items()}
    written = save_run(out, problem, check, transcription=args.transcription, free_time=args.free_time)
    if not args.no_plots:
        _headless()
        from flipnlp.plots import plot_run

        written += plot_run(out, formats=("png",))  # 'flipnlp plot' adds SVG
    written.append(write_manifest(out, case, written))
    drag = f"C_D {case.aero.drag_coefficient:g}, " if isinstance(case.aero, ConstantDragAero) else "surrogate aero, "
    horizon = "t_f free" if args.free_time else f"t_f {case.time.final_time_s:g} s"
    title = f"{case.name}: {drag}{problem.nodes} intervals, {args.transcription}, {horizon}"
    print_table(summary_table(check.solutions, title=title, extra_rows=_comparison_rows(check)))
    if reference.sensitivities:
        print_table(sensitivity_table(reference.sensitivities, check.reference_label))
    if not reference.success:
        reasons = "; ".join(reference.verification.failures) or "Ipopt did not converge"
        print(f"flipnlp: not verified: Ipopt status {reference.status}; {reasons}", file=sys.stderr)
    for path in written:
        print(f"wrote {path}")
    return 0 if reference.success else 1


def _comparison_rows(check) -> dict:
    """Control differences to the reference optimum, for every other column (the reference shows —)."""
    others = {k: v for k, v in check.comparison.items() if k != check.reference_label}
    return {
        f"throttle MAE vs {check.reference_label} [% range]": {k: v["throttle_mae_pct"] for k, v in others.items()},
        f"gimbal MAE vs {check.reference_label} [% range]": {k: v["gimbal_mae_pct"] for k, v in others.items()},
    }


def cmd_warmstart(args: argparse.Namespace) -> int:
    from flipnlp.adam import run_adam
    from flipnlp.crosscheck import adam_solution
    from flipnlp.warmstart import save_warm_start

    _, problem = _problem(args)
    settings = _adam_settings(args, problem)
    if args.out.is_dir():
        raise CaseError(f"--out: {args.out} is a directory; give a file name such as ws.json")
    if args.out.parent.exists() and not args.out.parent.is_dir():
        raise CaseError(f"--out: {args.out.parent} is a file, not a directory")
    result = run_adam(problem, settings, progress=not args.no_progress, **_compile_options(args))
    solution = adam_solution(problem, result, settings)
    _notify_fallback([solution])
    path = save_warm_start(args.out, problem, result.states, result.controls, result.final_time, solution.method)
    v = solution.verification
    print(
        f"Adam {result.status} after {result.iterations} iterations ({result.solve_time_s:.2f} s): "
        f"re-simulated terminal miss {v.position_error_m:.3g} m, {v.velocity_error_mps:.3g} m/s, "
        f"fuel {v.fuel_kg:.1f} kg"
    )
    print(f"wrote {path}")
    return 0


def cmd_train_surrogate(args: argparse.Namespace) -> int:
    from rich.table import Table

    from flipnlp.report import print_table

    if args.epochs < 1 or any(w < 1 for w in args.widths):
        raise CaseError("--epochs and --widths: must be >= 1")
    validation = args.validation
    if validation is None and args.data.resolve() == (SURROGATE_DIR / "aero_table.csv").resolve():
        validation = SURROGATE_DIR / "aero_validation.csv"
    _headless()
    from flipnlp.training import train_and_save

    _, report, paths = train_and_save(
        args.data,
        args.out,
        args.seed,
        args.epochs,
        tuple(args.widths),
        args.activation,
        progress=not args.no_progress,
        validation=validation,
    )
    table = Table(title=f"surrogate {args.widths} {args.activation}, seed {args.seed}", title_justify="left")
    for col in ("", "CL", "CD", "CM"):
        table.add_column(col, justify="right")
    table.add_row("train max |error|", *(f"{v:.3g}" for v in report.train_max_abs))
    if validation is not None:
        table.add_row("held-out max |error|", *(f"{v:.3g}" for v in report.heldout_max_abs))
        table.add_row("held-out max |error| [% range]", *(f"{v:.2f}" for v in report.heldout_max_abs_pct_range))
    print_table(table)
    for path in paths:
        print(f"wrote {path}")
    return 0


def _cd_list(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.table import Table

    from flipnlp.report import print_table
    from flipnlp.solution import write_json
    from flipnlp.sweep import draw_samples, run_sweep, summarize

    case = load_case(args.case)
    case_ref = str(resolve_case_path(args.case).resolve())
    samples = draw_samples(  # validates C_D, the sample count and the iterations before any work
        case, case_ref, args.cd or [None], args.dispersions, args.seed, args.adam_iterations, **_compile_options(args)
    )
    rows = run_sweep(
        samples,
        args.out,
        workers=args.workers,
        dask_address=args.dask,
        resume=args.resume,
        progress=not args.no_progress,
    )
    summary = summarize(rows)
    write_json(args.out / "summary.json", {"seed": args.seed, "dispersions": args.dispersions, "summary": summary})
    _headless()
    from flipnlp.plots import plot_sweep

    plot_sweep(rows, args.out / "sweep")
    table = Table(title=f"sweep: {len(rows)} samples, seed {args.seed}", title_justify="left")
    for col in (
        "C_D",
        "method",
        "verified",
        "rate [%]",
        "fuel p50 (p5–p95) [kg]",
        "median iterations",
        "median time [s]",
    ):
        table.add_column(escape(col), justify="right")
    for cd, per in summary.items():
        for method, s in per.items():
            p = s["fuel_kg_p5_p50_p95"]
            fuel = f"{p[1]:.0f} ({p[0]:.0f}–{p[2]:.0f})" if p else "—"
            table.add_row(
                cd,
                method,
                f"{s['verified']}/{s['samples']}",
                f"{s['success_rate_pct']:.1f}",
                fuel,
                f"{s['median_iterations']:.0f}",
                f"{s['median_time_s']:.2f}",
            )
    print_table(table)
    print(f"wrote {args.out / 'rows.jsonl'}, {args.out / 'summary.json'}, {args.out / 'sweep.png'}")
    return 0


def cmd_pareto(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.table import Table

    from flipnlp.pareto import flip_front, time_front
    from flipnlp.report import print_table
    from flipnlp.solution import write_json

    case, problem = _problem(args)
    for flag, values in (("--flip-times", args.flip_times), ("--final-times", args.final_times)):
        if not values or min(values) <= 0:
            raise CaseError(f"{flag}: expected positive numbers, got {values}")
    lo, hi = case.time.final_time_min_s, case.time.final_time_max_s
    if not all(lo <= tf <= hi for tf in args.final_times):
        raise CaseError(f"--final-times: must lie within the case's [{lo:g}, {hi:g}] s")
    args.out.mkdir(parents=True, exist_ok=True)
    options = _compile_options(args)
    flips = flip_front(problem, sorted(args.flip_times, reverse=True), **options)
    times, optimum = time_front(problem, sorted(args.final_times), **options)
    write_json(args.out / "pareto.json", {"case": case.to_dict(), "flip": flips, "final_time": times,
                                          "free_time_optimum": optimum})  # fmt: skip
    _headless()
    from flipnlp.plots import plot_pareto

    figures = plot_pareto(flips, times, optimum, case, args.out / "pareto")
    table = Table(title=f"fuel against the flip limit ({case.name}, t_f {case.time.final_time_s:g} s)",
                  title_justify="left")  # fmt: skip
    for col in ("flip limit [s]", "status", "verified", "flip time [s]", "fuel [kg]", "solve [s]"):
        table.add_column(escape(col), justify="right")
    for p in flips:
        limit = "none" if p["limit_s"] is None else f"{p['limit_s']:g}"
        flip = f"{p['flip_time_s']:.2f}" if p["verified"] else "—"
        table.add_row(limit, p["status"], "yes" if p["verified"] else "no", flip,
                      f"{p['fuel_kg']:.1f}" if p["verified"] else "—", f"{p['solve_time_s']:.1f}")  # fmt: skip
    print_table(table)
    table = Table(title="fuel against the final time (flip free)", title_justify="left")
    for col in ("t_f [s]", "status", "verified", "fuel [kg]"):
        table.add_column(escape(col), justify="right")
    for p in [*times, optimum]:
        label = f"{p['final_time_s']:.2f}" + (" (free-time optimum)" if p is optimum else "")
        table.add_row(label, p["status"], "yes" if p["verified"] else "no",
                      f"{p['fuel_kg']:.1f}" if p["verified"] else "—")  # fmt: skip
    print_table(table)
    print(f"wrote {args.out / 'pareto.json'}, " + ", ".join(str(f) for f in figures))
    return 0 if flips[0]["verified"] and optimum["verified"] else 1


def _closed_loop_case(args: argparse.Namespace) -> Case:
    from flipnlp.case import with_settings

    settings = list(args.set or [])
    for flag, key in (("truth_aero", "disturbance.truth_aero"), ("replan_every", "guidance.replan_every_s")):
        if getattr(args, flag) is not None:
            settings.append(f"{key}={getattr(args, flag)}")
    if args.reserve is not None:
        settings.append(f"guidance.thrust_reserve={args.reserve}")
    if args.no_estimation:
        settings.append("guidance.estimate=false")
    case = with_settings(with_overrides(load_case(args.case), drag_coefficient=args.cd, nodes=args.nodes), settings)
    if case.disturbance.truth_aero:
        load_case(case.disturbance.truth_aero)  # a bad --truth-aero fails here, before any work
    return case


def _short(value: float) -> str:
    """Two significant digits, whole numbers from 100 up (a table cell)."""
    return f"{value:.0f}" if abs(value) >= 100 else f"{value:.2g}"


def cmd_closed_loop(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.table import Table

    from flipnlp.closedloop import draw_runs, fly_methods, nominal_plan, run_batch, summarize
    from flipnlp.report import print_table
    from flipnlp.solution import write_json

    case = _closed_loop_case(args)
    if not 0 <= args.show_run < args.runs:
        raise CaseError(f"--show-run: must be in 0..{args.runs - 1}, got {args.show_run}")
    save = args.out / "runs" if args.save_runs else None
    specs = draw_runs(case, args.runs, args.seed, save_dir=save, methods=args.methods, **_compile_options(args))
    try:  # the planner's nominal optimum must verify before anything is flown
        nominal_plan(case, specs[0].compile, specs[0].cache_dir)
    except RuntimeError as exc:
        _warn(f"flipnlp: error: {exc}")
        return 1
    rows = run_batch(
        specs, args.out, workers=args.workers, dask_address=args.dask, resume=args.resume, progress=not args.no_progress
    )
    summary = summarize(rows, case)
    write_json(args.out / "summary.json", {"seed": args.seed, "runs": args.runs, "summary": summary})
    _headless()
    from flipnlp.plots_guidance import plot_closed_loop, plot_closed_loop_run

    figures = [*plot_closed_loop(rows, case, args.out / "closed_loop")]
    shown = fly_methods(specs[args.show_run], record_plans=True)
    figures += plot_closed_loop_run(shown, case, args.out / "closed_loop_run")
    g = case.guidance
    title = (
        f"closed loop: {args.runs} runs, seed {args.seed}, re-plan every {g.replan_every_s:g} s, "
        f"envelope {case.touchdown.position_m:g} m / {case.touchdown.velocity_mps:g} m/s"
    )
    table = Table(title=title, title_justify="left")
    columns = ("method", "landed", "rate [%]", "of landable", "miss p50/p95 [m]", "speed p50/p95 [m/s]",
               "fuel p50 [kg]", "re-solve p50/p95 [s]", "failed/late re-solves")  # fmt: skip
    for col in columns:
        table.add_column(escape(col), justify="right", no_wrap=col == "method")
    for method in METHODS:
        s = summary.get(method)
        if s is None:
            continue
        pos, vel, fuel = s["position_m"], s["velocity_mps"], s["fuel_kg"]["p50"]
        times = s.get("resolve_time_s")
        table.add_row(
            method,
            f"{s['landed']}/{s['runs']}",
            f"{100 * s['landing_rate']:.1f}",
            "—" if s["landable"] is None else f"{s['landed_landable']}/{s['landable']}",
            "—" if pos["p50"] is None else f"{_short(pos['p50'])}/{_short(pos['p95'])}",
            "—" if vel["p50"] is None else f"{_short(vel['p50'])}/{_short(vel['p95'])}",
            "—" if fuel is None else f"{fuel:.0f}",
            "—" if not times or times["p50"] is None else "{p50:.3f}/{p95:.3f}".format(**times),
            "—" if times is None else f"{s['failed_resolves']}/{s['late_resolves']}",
        )
    print_table(table)
    print(f"wrote {args.out / 'rows.jsonl'}, {args.out / 'summary.json'}, " + ", ".join(str(f) for f in figures))
    return 1 if any("error" in r for r in rows) else 0


def cmd_plot(args: argparse.Namespace) -> int:
    _headless()
    from flipnlp.plots import plot_run

    for path in plot_run(args.run_dir):
        print(f"wrote {path}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from flipnlp.export import export_run

    for path in export_run(args.run_dir, args.format):
        print(f"wrote {path}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from rich.markup import escape
    from rich.table import Table

    from flipnlp.report import print_table
    from flipnlp.run import read_solution

    runs = {}
    for run_dir in args.run_dirs:
        name = run_dir.resolve().name
        if name in runs:
            raise CaseError(f"compare: {run_dir} is given twice")
        runs[name] = read_solution(run_dir / "solution_ipopt.json")
    first = next(iter(runs.values()))["verification"]["fuel_kg"]
    rows = {
        "case": lambda d: d["case"]["name"],
        "C_D": lambda d: d["case"]["aero"].get("drag_coefficient", "surrogate"),
        "method": lambda d: d["method"],
        "intervals K": lambda d: len(d["thrust"]),
        "verified": lambda d: "yes" if d["success"] else "NO",
        "fuel [kg]": lambda d: f"{d['verification']['fuel_kg']:.1f}",
        "fuel vs first [%]": lambda d: f"{100 * (d['verification']['fuel_kg'] / first - 1):+.3f}",
        "final time [s]": lambda d: f"{d['final_time_s']:.3f}",
        "flip time [s]": lambda d: f"{d['verification']['flip_time_s'] or float('nan'):.3f}",
        "iterations": lambda d: d["iterations"],
        "solve time [s]": lambda d: f"{d['solve_time_s']:.3f}",
    }
    table = Table(title=f"{len(runs)} runs, Ipopt optima", title_justify="left")
    table.add_column("")
    for name in runs:
        table.add_column(escape(name), justify="right")
    for label, get in rows.items():
        table.add_row(escape(label), *(escape(str(get(d))) for d in runs.values()))
    print_table(table)
    _headless()
    from flipnlp.plots import plot_compare

    for path in plot_compare(runs, args.out):
        print(f"wrote {path}")
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    if args.fps < 1:
        raise CaseError("--fps: must be >= 1")
    out = args.out or args.run_dir / "flip.gif"
    if out.suffix not in (".gif", ".mp4"):
        raise CaseError(f"--out: expected a .gif or .mp4 file, got {out.name}")
    _headless()
    from flipnlp.plots import animate_run
    from flipnlp.run import add_files

    path = animate_run(args.run_dir, out, args.fps)
    if path.parent.resolve() == args.run_dir.resolve():
        add_files(args.run_dir, [path])
    print(f"wrote {path}")
    return 0


def cmd_case(args: argparse.Namespace) -> int:
    from flipnlp.export import case_toml

    case, _ = _problem(args)
    print(f"# effective case: {case.source} with the command line's overrides\n" + case_toml(case), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CaseError as exc:
        print(f"flipnlp: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"flipnlp: error: {exc.strerror or exc}: {exc.filename or ''}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flipnlp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
