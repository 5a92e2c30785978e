"""Closed-loop throughput: runs per core-hour per method, the scaling from one to two workers (pool and
Dask), and the projected wall time of a 10^4-run study on 64 cores.

Usage: python benchmarks/throughput.py [--runs 8] [--case 1] [--seed 5000]

Part 1 flies ``--runs`` draws per method in this process, one after the other, after one warm-up run
(the nominal plan, its compiled code and the LQR gains are built once per process), and times each
flight and the landable oracle; medians. Part 2 flies ``2 x --runs`` draws of the full guidance
through :func:`run_batch` on one and on two workers, first with the local pool, then on a Dask
LocalCluster, in one run, side by side. The projection assumes the per-run cost of part 1 and the
two-worker efficiency of part 2 hold on 64 cores (one worker each); it leaves out the scheduler's
own limits. docs/benchmarks.md records a run of it.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

from flipnlp.case import load_case
from flipnlp.solvers.codegen import Evaluation
from flipnlp.studies.batch import Batch
from flipnlp.studies.closed_loop.nominal import nominal_plan
from flipnlp.studies.closed_loop.oracle import landable
from flipnlp.studies.closed_loop.study import METHODS, draw_runs, fly_methods, run_batch


def per_method_seconds(case, runs: int, seed: int) -> dict[str, float]:
    """Median wall time of one flight per method, and of the oracle, in this process [s]."""
    evaluation = Evaluation(compile=True)
    specs = draw_runs(case, runs + 1, seed, methods=METHODS, evaluation=evaluation)
    fly_methods(specs[0])  # warm-up: nominal plan, compiled code, LQR gains
    times: dict[str, list[float]] = {m: [] for m in (*METHODS, "oracle")}
    for spec in specs[1:]:
        for method in METHODS:
            t0 = time.perf_counter()
            flights = fly_methods(dataclasses.replace(spec, methods=(method,)))
            times[method].append(time.perf_counter() - t0)
        plan, planner = nominal_plan(case, evaluation)
        t0 = time.perf_counter()
        landable(flights["truth"], planner, plan)
        times["oracle"].append(time.perf_counter() - t0)
    return {name: statistics.median(values) for name, values in times.items()}


def scaling(case, runs: int, seed: int) -> dict[str, float]:
    """Wall time of ``runs`` full-guidance runs on 1 and 2 workers, pool and Dask [s]."""
    from dask.distributed import LocalCluster

    specs = draw_runs(case, runs, seed, methods=("closed_loop",), evaluation=Evaluation(compile=True))
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            t0 = time.perf_counter()
            run_batch(specs, Path(tmp) / f"pool{workers}", Batch(workers=workers, progress=False))
            out[f"pool, {workers} worker(s)"] = time.perf_counter() - t0
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as c:
                t0 = time.perf_counter()
                run_batch(specs, Path(tmp) / f"dask{workers}", Batch(dask_address=c.scheduler_address, progress=False))
                out[f"Dask, {workers} worker(s)"] = time.perf_counter() - t0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--case", default="1")
    parser.add_argument("--seed", type=int, default=5000)
    args = parser.parse_args()
    case = load_case(args.case)
    seconds = per_method_seconds(case, args.runs, args.seed)
    print(f"## one process, {args.runs} runs each (medians)\n")
    print("| flight | s per run | runs per core-hour |\n|---|---:|---:|")
    for name, s in seconds.items():
        print(f"| {name} | {s:.2f} | {3600 / s:.0f} |")
    walls = scaling(case, 2 * args.runs, args.seed)
    print(f"\n## {2 * args.runs} full-guidance runs through run_batch\n")
    print("| engine | wall [s] | speed-up |\n|---|---:|---:|")
    for name, wall in walls.items():
        base = walls[f"{name.split(',')[0]}, 1 worker(s)"]
        print(f"| {name} | {wall:.1f} | {base / wall:.2f} |")
    efficiency = min(walls["pool, 1 worker(s)"] / walls["pool, 2 worker(s)"], 2.0) / 2.0
    study_s = sum(seconds.values())  # one run of the four-method study: every flight and its oracle
    projected_h = 1e4 * study_s / (64 * efficiency) / 3600
    print(f"\n10^4 runs of the four-method study ({study_s:.1f} s per run on one core), 64 cores at the measured "
          f"two-worker efficiency {100 * efficiency:.0f} %: {projected_h:.1f} h")  # fmt: skip


if __name__ == "__main__":
    main()
