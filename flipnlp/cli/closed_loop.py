"""``flipnlp closed-loop``: disturbed runs flown by open loop, LQR and re-planning, landing rates."""

from __future__ import annotations

import argparse
from pathlib import Path

from flipnlp.case import Case, load_case
from flipnlp.cli.common import (
    add_case_arguments,
    add_certification_arguments,
    add_compile_arguments,
    batch_of,
    case_from_args,
    evaluation_of,
    headless,
    integer,
    one_phase,
    plan_of,
    warn,
)
from flipnlp.errors import InputError
from flipnlp.studies.closed_loop.ablations import ABLATIONS, realism_text, with_ablations
from flipnlp.studies.closed_loop.study import DEFAULT_SEED, METHODS, check_run_indices, is_tuning_seed


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """The ``closed-loop`` command."""
    closed = sub.add_parser(
        "closed-loop",
        help="closed-loop guidance under disturbances: open loop, LQR and re-planning, landing rates",
        description="Draw RUNS disturbed versions of the vehicle and the air from the case's [disturbance] "
        "table (thrust bias and drift, gimbal misalignment, actuator lag, aerodynamic error or another "
        "case's aerodynamics, wind and gusts, I_sp, mass, initial state, navigation noise) and fly each "
        "four ways in the truth model: the nominal optimum played back (open_loop), tracked by time-varying "
        "LQR ([lqr] weights, lqr), re-planning from the measured state every guidance.replan_every_s without "
        "aids (closed_loop_naive), and re-planning with online estimation of thrust, drag and wind and a "
        "throttle reserve, with LQR feedback around the plan flown between re-plans (closed_loop, "
        "guidance.tracking; once the reserve is released, re-plans first try the favourable alternative the "
        "data cannot yet rule out). LQR and re-planning end with the terminal descent (guidance.gate_height_m, "
        "descent_hold_s); a flight is judged where it reaches the ground. The case files fly one interval of "
        "compute latency, navigation errors and (case 1) the truth's own physics (engine lag, gimbal slew limit, "
        "thinning air, wind shear); --ablation switches each off, and the title says what was flown. One "
        "row per run and method goes to OUT/rows.jsonl as it finishes; summary.json, closed_loop.png "
        "(touchdown errors, landing rate per disturbance) and closed_loop_run.png (one run, its successive "
        "plans over the flown path) follow. Exit 0 when every run flew (whatever it landed), 1 when a run "
        "raised, 2 for bad input.",
        epilog="examples:\n"
        "  flipnlp closed-loop --case 1 --cd 1.0 --runs 200 --seed 2000 --out runs/cl\n"
        "  flipnlp closed-loop --case 1 --runs 20 --seed 7 --tuning --out runs/cl-tune\n"
        "  flipnlp closed-loop --case 1 --truth-aero 2 --runs 200 --out runs/cl-mismatch\n"
        "  flipnlp closed-loop --set disturbance.thrust_bias=0.05 --set guidance.estimate=false --out runs/x\n"
        "  flipnlp closed-loop --case 1 --runs 200 --methods open_loop,lqr --out runs/cl-lqr\n"
        "  flipnlp closed-loop --case 1 --runs 200 --ablation perfect-navigation --out runs/cl-perfect-nav\n"
        "  flipnlp closed-loop --methods closed_loop --target-rate 0.97 --max-runs 600 --out runs/cl-97\n",
    )
    add_case_arguments(closed)
    closed.add_argument("--runs", type=integer, default=50, help="disturbed runs")
    closed.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        help=f"random seed of the draws (default: {DEFAULT_SEED}; 0-1000 and 424242 are tuning seeds, "
        "which need --tuning)",
    )
    closed.add_argument(
        "--tuning",
        action="store_true",
        help="label the study a tuning study (required for a tuning seed: the guidance was tuned on them)",
    )
    add_certification_arguments(closed)
    closed.add_argument(
        "--methods",
        type=lambda text: tuple(m.strip() for m in text.split(",") if m.strip()),
        default=METHODS,
        metavar="M1,M2",
        help=f"the methods to fly, comma-separated (default: all: {','.join(METHODS)}); the draws do not depend on it",
    )
    _add_disturbance_arguments(closed)
    closed.add_argument("--workers", type=integer, help="local worker processes (default: all cores)")
    closed.add_argument("--dask", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    closed.add_argument("--resume", action="store_true", help="continue OUT/rows.jsonl, skipping finished runs")
    add_compile_arguments(closed)
    closed.add_argument("--out", type=Path, required=True, help="output directory")
    closed.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    closed.set_defaults(func=cmd_closed_loop)


def _add_disturbance_arguments(closed: argparse.ArgumentParser) -> None:
    """The flags that change the case's disturbances and guidance, and which runs are flown and drawn."""
    group = closed.add_argument_group(
        "disturbances and guidance (case file [disturbance], [guidance], [touchdown], [lqr])"
    )
    group.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one key, e.g. disturbance.wind_mps=8 or guidance.thrust_reserve=0 (repeatable)",
    )
    group.add_argument(
        "--ablation",
        action="append",
        choices=tuple(ABLATIONS),
        help="switch one part of the case file's realism off, labelled in the title: zero-latency (plans flown "
        "from their measurement's instant), perfect-navigation (the guidance reads the truth), planner-truth "
        "(no engine lag, gimbal slew limit, thinning air or wind shear, nor the guidance's models of them); "
        "repeatable, applied before --set",
    )
    group.add_argument("--truth-aero", metavar="CASE", help="the truth flies this case's [aero] (e.g. 2: mismatch)")
    group.add_argument("--replan-every", type=float, metavar="S", help="re-plan interval [s]")
    group.add_argument("--no-estimation", action="store_true", help="closed_loop without the online estimate")
    group.add_argument("--reserve", type=float, metavar="FRACTION", help="throttle reserve of closed_loop [-]")
    group.add_argument("--save-runs", action="store_true", help="write every run, re-flyable, to OUT/runs/")
    group.add_argument(
        "--only-runs",
        type=lambda text: tuple(integer(part) for part in text.split(",") if part.strip()),
        default=(),
        metavar="I,J",
        help="fly only these of the --runs draws (run indices, e.g. summary.json's missed_runs): a study's misses "
        "re-flown with its own command",
    )
    group.add_argument(
        "--show-run", type=integer, metavar="N", help="the run drawn in closed_loop_run.png (default: the first flown)"
    )


SHORTCUTS = {"truth_aero": "disturbance.truth_aero", "replan_every": "guidance.replan_every_s",
             "reserve": "guidance.thrust_reserve"}  # fmt: skip
"""Flags that are short for a ``--set`` key (``--no-estimation`` is ``guidance.estimate=false``)."""


def _closed_loop_case(args: argparse.Namespace) -> Case:
    from flipnlp.case import with_settings

    settings = list(args.set or [])
    settings += [f"{key}={getattr(args, dest)}" for dest, key in SHORTCUTS.items() if getattr(args, dest) is not None]
    settings += ["guidance.estimate=false"] if args.no_estimation else []
    case = with_ablations(one_phase(case_from_args(args), "closed-loop"), args.ablation or ())
    case = with_settings(case, settings)
    if case.disturbance.truth_aero:
        load_case(case.disturbance.truth_aero)  # a bad --truth-aero fails here, before any work
    return case


def _study(case: Case, args: argparse.Namespace, plan):
    """A fixed-size study of ``--runs``, or the sequential one of ``plan``."""
    from flipnlp.report import plan_line
    from flipnlp.studies.closed_loop.sequential import run_sequential_study
    from flipnlp.studies.closed_loop.study import run_study

    options = {"methods": args.methods, "evaluation": evaluation_of(args), "save_runs": args.save_runs,
               "batch": batch_of(args)}  # fmt: skip
    if plan is None:
        return run_study(case, args.runs, args.seed, args.out, confidence=args.confidence, only=args.only_runs,
                         **options)  # fmt: skip
    print(plan_line(plan))
    return run_sequential_study(case, plan, args.seed, args.out, **options)


def cmd_closed_loop(args: argparse.Namespace) -> int:
    from flipnlp.report import closed_loop_table, print_table, sequential_line
    from flipnlp.studies.closed_loop.study import fly_methods

    case, tuning = _closed_loop_case(args), is_tuning_seed(args.seed)
    if tuning and not args.tuning:
        raise InputError(f"--seed: {args.seed} is a tuning seed (0-1000, 424242); label the study --tuning or draw "
                         f"from a held-out seed (such as {DEFAULT_SEED})")  # fmt: skip
    plan = plan_of(args)
    if plan is not None and args.only_runs:
        raise InputError("--only-runs: re-flies runs of a fixed-size study, not of a sequential one (--target-rate)")
    fewest = args.runs if plan is None else plan.looks[0]  # a sequential study flies at least its first look
    check_run_indices(args.only_runs, args.runs, "--only-runs")
    flown = args.only_runs or range(fewest)
    show = flown[0] if args.show_run is None else args.show_run
    if show not in flown:
        raise InputError(f"--show-run: must be one of the runs flown ({_runs_text(flown)}), got {show}")
    try:  # the planner's nominal optimum must verify before anything is flown
        study = _study(case, args, plan)
    except RuntimeError as exc:
        warn(f"flipnlp: error: {exc}")
        return 1
    rows, summary = study.rows, study.summary
    headless()
    from flipnlp.plots.closed_loop import plot_closed_loop, plot_closed_loop_run

    figures = [*plot_closed_loop(rows, case, args.out / "closed_loop", args.confidence)]
    shown = fly_methods(next(s for s in study.specs if s.index == show), record_plans=True)
    figures += plot_closed_loop_run(shown, case, args.out / "closed_loop_run")
    print_table(closed_loop_table(summary, case, len(study.specs), args.seed, tuning, realism_text(case)))
    if study.sequential:
        print(sequential_line(study.sequential))
    for method, entry in summary.items():
        if 0 < len(entry["missed_runs"]) < entry["runs"]:  # some, not all, missed: those are worth a look
            missed = entry["missed_runs"]
            again = ",".join(map(str, missed)) if len(missed) <= 20 else "<summary.json's missed_runs>"
            print(f"{method} missed runs {_runs_text(missed)}; re-fly them: the same draws with "
                  f"--runs {max(args.runs, len(study.specs))} --only-runs {again}")  # fmt: skip
    print(f"wrote {args.out / 'rows.jsonl'}, {args.out / 'summary.json'}, " + ", ".join(str(f) for f in figures))
    return 1 if any("error" in r for r in rows) else 0


def _runs_text(indices, most: int = 20) -> str:
    """Run indices as ``0-4`` for a range, else comma-separated, the first ``most`` of a long list."""
    indices = list(indices)
    if len(indices) > 2 and indices == list(range(indices[0], indices[-1] + 1)):
        return f"{indices[0]}-{indices[-1]}"
    shown = ",".join(str(i) for i in indices[:most])
    return shown + (f",... ({len(indices)} in summary.json)" if len(indices) > most else "")
