"""The tools around a run: ``train-surrogate``, ``plot``, ``export``, ``animate``, ``compare``, ``case show``."""

from __future__ import annotations

import argparse
from pathlib import Path

from flipnlp.cli.common import (
    add_case_arguments,
    headless,
    integer,
    problem_from_args,
)
from flipnlp.errors import InputError
from flipnlp.model.mlp import ACTIVATIONS
from flipnlp.model.surrogate import SURROGATE_DIR


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """The tool commands."""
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
    train.add_argument("--epochs", type=integer, default=3000, help="Adam epochs before the L-BFGS polish")
    train.add_argument("--widths", type=integer, nargs="+", default=[12, 12], help="hidden layer widths")
    train.add_argument("--activation", choices=ACTIVATIONS, default="tanh")
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    train.set_defaults(func=cmd_train_surrogate)

    plot = sub.add_parser(
        "plot",
        help="draw the figures of a run directory",
        description="Read solution_ipopt.json, solution_adam.json and solution_ptr.json (those the run has) from "
        "RUN_DIR and write controls, trajectory, states and convergence figures (PNG and SVG, SI units, the "
        "methods overlaid).",
    )
    plot.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    plot.set_defaults(func=cmd_plot)

    export = sub.add_parser(
        "export",
        help="write a run's trajectories as CSV (or .mat) for other tools",
        description="Write solution_<method>.csv (or .mat) beside each of the run's solution files: "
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
    animate.add_argument("--fps", type=integer, default=15, help="frames per second")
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
    add_case_arguments(case)
    case.set_defaults(func=cmd_case)


def cmd_train_surrogate(args: argparse.Namespace) -> int:
    from flipnlp.report import print_table, training_table

    if args.epochs < 1 or any(w < 1 for w in args.widths):
        raise InputError("--epochs and --widths: must be >= 1")
    validation = args.validation
    if validation is None and args.data.resolve() == (SURROGATE_DIR / "aero_table.csv").resolve():
        validation = SURROGATE_DIR / "aero_validation.csv"
    headless()
    from flipnlp.training.fit import train_and_save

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
    print_table(training_table(report, args.widths, args.activation, args.seed, validation is not None))
    for path in paths:
        print(f"wrote {path}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    headless()
    from flipnlp.plots.run_figures import plot_run

    for path in plot_run(args.run_dir):
        print(f"wrote {path}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from flipnlp.io.export import export_run

    for path in export_run(args.run_dir, args.format):
        print(f"wrote {path}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from flipnlp.io.run_dir import read_solution
    from flipnlp.report import compare_table, print_table

    runs = {}
    for run_dir in args.run_dirs:
        name = run_dir.resolve().name
        if name in runs:
            raise InputError(f"compare: {run_dir} is given twice")
        runs[name] = read_solution(run_dir / "solution_ipopt.json")
    print_table(compare_table(runs))
    headless()
    from flipnlp.plots.run_figures import plot_compare

    for path in plot_compare(runs, args.out):
        print(f"wrote {path}")
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    if args.fps < 1:
        raise InputError("--fps: must be >= 1")
    out = args.out or args.run_dir / "flip.gif"
    if out.suffix not in (".gif", ".mp4"):
        raise InputError(f"--out: expected a .gif or .mp4 file, got {out.name}")
    headless()
    from flipnlp.io.run_dir import add_files
    from flipnlp.plots.run_figures import animate_run

    path = animate_run(args.run_dir, out, args.fps)
    if path.parent.resolve() == args.run_dir.resolve():
        add_files(args.run_dir, [path])
    print(f"wrote {path}")
    return 0


def cmd_case(args: argparse.Namespace) -> int:
    from flipnlp.io.export import case_toml

    case, _ = problem_from_args(args)
    print(f"# effective case: {case.source} with the command line's overrides\n" + case_toml(case), end="")
    return 0
