"""Many solves: ``flipnlp sweep`` (dispersions) and ``flipnlp pareto`` (fuel against flip time and t_f)."""

from __future__ import annotations

import argparse
from pathlib import Path

from flipnlp.case import load_case, resolve_case_path
from flipnlp.cli.common import (
    add_case_arguments,
    add_certification_arguments,
    add_compile_arguments,
    batch_of,
    evaluation_of,
    headless,
    integer,
    number_list,
    one_phase,
    plan_of,
    problem_from_args,
)
from flipnlp.errors import InputError


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """The ``sweep`` and ``pareto`` commands."""
    sweep = sub.add_parser(
        "sweep",
        help="dispersion sweep: many initial states, Ipopt cold, Adam and Ipopt warm each, verified",
        description="Solve N dispersed initial states (uniform within the case's [sweep] half-widths) for each "
        "C_D by Ipopt cold, Adam and Ipopt warm-started from Adam; verify each; append one row per sample to "
        "OUT/rows.jsonl as it finishes; write summary.json and sweep.png. Runs on a local process pool, or on "
        "a Dask cluster with --dask. An interrupted sweep continues with --resume.",
    )
    sweep.add_argument("--case", default="1", help="1, 2, or a path to a TOML case file (default: 1)")
    sweep.add_argument("--cd", type=number_list, help="comma-separated drag coefficients, e.g. 0.5,1.0,1.5 (case 1)")
    sweep.add_argument("--dispersions", type=integer, default=20, metavar="N", help="samples per C_D (default 20)")
    sweep.add_argument("--seed", type=int, default=0, help="random seed of the dispersions")
    sweep.add_argument("--adam-iterations", type=integer, metavar="N", help="Adam iterations (default: case file)")
    sweep.add_argument("--ptr", action="store_true", help="also solve each sample by PTR (successive convexification)")
    sweep.add_argument("--workers", type=integer, help="local worker processes (default: all cores)")
    sweep.add_argument("--dask", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    sweep.add_argument("--resume", action="store_true", help="continue OUT/rows.jsonl, skipping finished samples")
    add_certification_arguments(sweep)
    add_compile_arguments(sweep)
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
    add_case_arguments(pareto)
    pareto.add_argument("--flip-times", type=number_list, default=[12, 9, 6, 4, 3, 2.4, 2, 1.5, 1], metavar="S,S,...",
                        help="flip-time limits [s]")  # fmt: skip
    pareto.add_argument("--final-times", type=number_list, default=[14, 15, 16, 18, 20, 22, 25, 30], metavar="S,S,...",
                        help="fixed final times [s]")  # fmt: skip
    pareto.add_argument("--no-flip-phase", action="store_true",
                        help="skip the flip limit as a phase (hold, flip, arrival, land; docs/model.md)")  # fmt: skip
    pareto.add_argument("--refine", action="store_true",
                        help="refine a point that converges but does not verify (docs/model.md)")  # fmt: skip
    add_compile_arguments(pareto)
    pareto.add_argument("--out", type=Path, required=True, help="output directory")
    pareto.set_defaults(func=cmd_pareto)


def cmd_sweep(args: argparse.Namespace) -> int:
    from flipnlp.files import write_json
    from flipnlp.report import plan_line, print_table, sequential_line, sweep_table
    from flipnlp.studies.sweep import draw_samples, run_sequential_sweep, run_sweep, summarize

    plan = plan_of(args)
    cds = args.cd or [None]
    if plan is not None and len(cds) > 1:
        raise InputError(f"--target-rate: certifies one rate, so one C_D at a time, got --cd {args.cd}")
    case = one_phase(load_case(args.case), "sweep")
    case_ref = str(resolve_case_path(args.case).resolve())
    count = args.dispersions if plan is None else plan.looks[-1]
    samples = draw_samples(  # validates C_D, the sample count and the iterations before any work
        case, case_ref, cds, count, args.seed, args.adam_iterations, evaluation=evaluation_of(args), ptr=args.ptr
    )
    record = None
    if plan is None:
        rows = run_sweep(samples, args.out, batch_of(args))
    else:
        print(plan_line(plan, "samples"))
        rows, record = run_sequential_sweep(samples, plan, args.out, batch_of(args))
    summary = summarize(rows, args.confidence)
    written = {"seed": args.seed, "dispersions": len(rows), "summary": summary}
    write_json(args.out / "summary.json", written | ({"sequential": record} if record else {}))
    headless()
    from flipnlp.plots.studies import plot_sweep

    plot_sweep(rows, args.out / "sweep")
    print_table(sweep_table(summary, len(rows), args.seed))
    if record:
        print(sequential_line(record, "verified rate", "verified"))
    print(f"wrote {args.out / 'rows.jsonl'}, {args.out / 'summary.json'}, {args.out / 'sweep.png'}")
    return 0


def cmd_pareto(args: argparse.Namespace) -> int:
    from flipnlp.files import write_json
    from flipnlp.report import pareto_tables, print_table
    from flipnlp.studies.pareto import flip_front, time_front

    case, problem = problem_from_args(args)
    one_phase(case, "pareto")
    for flag, values in (("--flip-times", args.flip_times), ("--final-times", args.final_times)):
        if not values or min(values) <= 0:
            raise InputError(f"{flag}: expected positive numbers, got {values}")
    lo, hi = case.time.final_time_min_s, case.time.final_time_max_s
    if not all(lo <= tf <= hi for tf in args.final_times):
        raise InputError(f"--final-times: must lie within the case's [{lo:g}, {hi:g}] s")
    args.out.mkdir(parents=True, exist_ok=True)
    options = {"evaluation": evaluation_of(args), "refine": args.refine}
    flips = flip_front(problem, sorted(args.flip_times, reverse=True), flip_phase=not args.no_flip_phase, **options)
    times, optimum = time_front(problem, sorted(args.final_times), **options)
    write_json(args.out / "pareto.json", {"case": case.to_dict(), "flip": flips, "final_time": times,
                                          "free_time_optimum": optimum})  # fmt: skip
    headless()
    from flipnlp.plots.studies import plot_pareto

    figures = plot_pareto(flips, times, optimum, case, args.out / "pareto")
    for table in pareto_tables(flips, times, optimum, case):
        print_table(table)
    print(f"wrote {args.out / 'pareto.json'}, " + ", ".join(str(f) for f in figures))
    return 0 if flips[0]["verified"] and optimum["verified"] else 1
