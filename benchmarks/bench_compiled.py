"""Compiled C against CasADi's VM, side by side in one run: Ipopt, Adam, compile, cache, the main job.

Usage: python benchmarks/bench_compiled.py [--repeats 5] [--skip-1440] [--skip-case3] [--skip-main]

Every row times the same work twice in this process, once evaluated in CasADi's
virtual machine and once from generated C, and prints the ratio. Compile times
are measured in a fresh cache directory (a new structure), then the load time
of the cached library by a second build of the same structure. The main job
(``flipnlp solve --case 1 --cd 1.0``, imports and figures included) runs as a
subprocess with a warm cache, and with ``--no-compile``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.solvers.adam import run_adam
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.codegen import Evaluation
from flipnlp.solvers.ipopt import solution_from_nlp


def _median(values) -> float:
    return statistics.median(values)


def ipopt_row(label: str, problem, cache: Path, repeats: int, derivatives: str = "blocks") -> list[str]:
    t0 = time.perf_counter()
    compiled = FlipNlp(problem, evaluation=Evaluation(True, cache), derivatives=derivatives)
    first_build = time.perf_counter() - t0
    again = FlipNlp(
        problem, evaluation=Evaluation(True, cache), derivatives=derivatives
    )  # as a second process: a cache hit
    vm = FlipNlp(problem, derivatives=derivatives)
    times = {}
    for name, nlp in (("vm", vm), ("c", compiled)):
        runs = [nlp.solve() for _ in range(repeats)]
        times[name] = _median(r.solve_time_s for r in runs)
        verified = solution_from_nlp(problem, runs[-1]).success
        times[f"{name}_ok"], times[f"{name}_it"] = verified, runs[-1].iterations
    return [
        label,
        f"{times['vm']:.3f}",
        f"{times['c']:.3f}",
        f"{times['vm'] / times['c']:.1f}x",
        f"{times['vm_it']} / {times['c_it']}",
        f"{compiled.build.compile_time_s:.1f} ({first_build:.1f})",
        f"{again.build.build_time_s:.2f} ({again.build.cache})",
        "yes" if times["vm_ok"] and times["c_ok"] else "NO",
    ]


def adam_row(label: str, problem, cache: Path, repeats: int) -> list[str]:
    settings = AdamSettings.from_case(problem)
    first = run_adam(problem, settings, evaluation=Evaluation(True, cache))  # compiles (a miss), then runs
    vm = [run_adam(problem, settings) for _ in range(repeats)]
    c = [run_adam(problem, settings, evaluation=Evaluation(True, cache)) for _ in range(repeats)]
    vm_s, c_s = _median(r.solve_time_s for r in vm), _median(r.solve_time_s for r in c)
    same = abs(vm[-1].loss - c[-1].loss) <= 1e-9 * abs(vm[-1].loss)
    return [
        label,
        f"{vm_s:.3f}",
        f"{c_s:.3f}",
        f"{vm_s / c_s:.1f}x",
        "5000 / 5000",
        f"{first.build.compile_time_s:.1f} ({first.build.build_time_s:.1f})",
        "—",
        "same loss" if same else "LOSS DIFFERS",
    ]


def main_job(repeats: int, cache: Path) -> list[list[str]]:
    out = Path(tempfile.mkdtemp())
    base = [sys.executable, "-m", "flipnlp", "solve", "--case", "1", "--cd", "1.0", "--no-progress"]
    rows = {}
    modes = {"compiled, warm cache": ["--cache-dir", str(cache)], "VM (--no-compile)": ["--no-compile"]}
    for label, extra in modes.items():
        walls = []
        for i in range(repeats + 1):  # the first run warms the cache and the file system: not timed
            t0 = time.perf_counter()
            run_dir = out / f"{extra[0].strip('-')}-{i}"
            subprocess.run([*base, *extra, "--out", str(run_dir)], check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
        rows[label] = _median(walls[1:])
    ratio = rows["VM (--no-compile)"] / rows["compiled, warm cache"]
    return [[label, f"{wall:.2f}", f"{ratio:.1f}x" if "compiled" in label else ""] for label, wall in rows.items()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-1440", action="store_true", help="leave out the K = 1440 row")
    parser.add_argument("--skip-case3", action="store_true", help="leave out case 3's rows (two phases, ~5 min)")
    parser.add_argument("--skip-main", action="store_true", help="leave out the main-job subprocess timings")
    args = parser.parse_args()
    cache = Path(tempfile.mkdtemp(prefix="flipnlp-bench-cache-"))
    case1, case2 = build_problem(with_overrides(load_case(1), drag_coefficient=1.0)), build_problem(load_case(2))

    table = Table(title=f"compiled C vs CasADi VM (median of {args.repeats}; compile in a fresh cache)")
    columns = ("measure", "VM [s]", "C [s]", "VM / C", "iterations", "compile [s] (build)", "cached load [s]", "check")
    for col in columns:
        table.add_column(escape(col), justify="right")
    table.add_row(*ipopt_row("Ipopt cold, case 1, K = 90", case1, cache, args.repeats))
    generic = "Ipopt cold, case 1, K = 90, CasADi's generic derivatives"  # the VM path as the issue measured it
    table.add_row(*ipopt_row(generic, case1, cache, args.repeats, derivatives="generic"))
    if not args.skip_1440:
        fine = build_problem(with_overrides(load_case(1), drag_coefficient=1.0, nodes=1440))
        table.add_row(*ipopt_row("Ipopt cold, case 1, K = 1440", fine, cache, args.repeats))
    table.add_row(*ipopt_row("Ipopt cold, case 2, K = 90", case2, cache, args.repeats))
    generic = "Ipopt cold, case 2, K = 90, CasADi's generic derivatives"
    table.add_row(*ipopt_row(generic, case2, cache, args.repeats, derivatives="generic"))
    if not args.skip_case3:
        case3 = build_problem(load_case(3))
        table.add_row(*ipopt_row("Ipopt cold, case 3, 30 + 30 intervals", case3, cache, args.repeats))
        generic = "Ipopt cold, case 3, 30 + 30 intervals, CasADi's generic derivatives"
        table.add_row(*ipopt_row(generic, case3, cache, args.repeats, derivatives="generic"))
    table.add_row(*adam_row("Adam 5000 iterations, case 1", case1, cache, max(1, args.repeats // 2)))
    table.add_row(*adam_row("Adam 5000 iterations, case 2", case2, cache, max(1, args.repeats // 2)))
    console = Console(width=160)
    console.print(table)
    if not args.skip_main:
        job = Table(title=f"flipnlp solve --case 1 --cd 1.0, whole process (median of {args.repeats})")
        for col in ("evaluation", "wall [s]", "speed-up"):
            job.add_column(escape(col), justify="right")
        for row in main_job(args.repeats, cache):
            job.add_row(*row)
        console.print(job)


if __name__ == "__main__":
    main()
