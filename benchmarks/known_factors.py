"""Estimation or planning? Re-fly closed-loop runs with the truth's factors known from t = 0.

Usage: python benchmarks/known_factors.py --case 2 --seed 7 --misses runs/cl-case2
       python benchmarks/known_factors.py --case 2 --seed 7 --runs 24,28,31

Each run (the draws of ``flipnlp closed-loop --seed``; ``--misses DIR`` takes
the runs of DIR/rows.jsonl that the full guidance missed although the oracle
judged them landable) is flown twice by the full guidance (``closed_loop``):
with its Kalman filter, as ``flipnlp closed-loop`` flies it, and with an
estimator that knows the truth's constant thrust and aerodynamic factors and
steady wind from the first instant (what the oracle of
``flipnlp.studies.closed_loop.guidance.landable`` assumes; the drift, gusts and the rest stay
unknown). A run that lands only with the factors known was lost to the
estimate, one that misses both to the planning or to what the oracle ignores.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from flipnlp import load_case
from flipnlp.solvers.codegen import Evaluation
from flipnlp.studies.batch import read_rows
from flipnlp.studies.closed_loop.guidance import fly_closed_loop
from flipnlp.studies.closed_loop.nominal import nominal_plan
from flipnlp.studies.closed_loop.oracle import known_estimate
from flipnlp.studies.closed_loop.study import draw_runs, touchdown
from flipnlp.studies.closed_loop.truth import Truth


class KnownFactors:
    """An "estimator" that holds the truth's constant thrust factor, aerodynamic factor and steady wind."""

    def __init__(self, draw):
        self.estimate = known_estimate(draw)

    def update(self, *_) -> np.ndarray:
        return self.estimate

    def alternative(self, *_) -> None:
        return None  # the factors are known: no other hypothesis


def missed_landable(directory: Path) -> list[int]:
    """The runs of ``directory/rows.jsonl`` that ``closed_loop`` missed though judged landable."""
    rows = read_rows(directory / "rows.jsonl")
    return sorted(r["run"] for r in rows if r["method"] == "closed_loop" and r["landable"] and not r["landed"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", default="2")
    parser.add_argument("--seed", type=int, default=7)
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--runs", help="comma-separated run indices")
    which.add_argument("--misses", type=Path, help="a closed-loop output directory")
    args = parser.parse_args()
    case = load_case(args.case)
    runs = missed_landable(args.misses) if args.misses else [int(i) for i in args.runs.split(",")]
    specs = draw_runs(case, max(runs) + 1, args.seed, evaluation=Evaluation(compile=True))
    plan, planner = nominal_plan(case, Evaluation(compile=True))
    g = case.guidance
    print(f"case {case.name}, seed {args.seed}: full guidance with its filter | with the factors known")
    print(" run | landed  miss [m]  speed [m/s] | landed  miss [m]  speed [m/s] | wall [s]")
    landed = [0, 0]
    for i in runs:
        start, cells = time.perf_counter(), []
        for k, estimator in enumerate((None, KnownFactors(specs[i].draw))):
            truth = Truth(case, specs[i].draw)
            flight = fly_closed_loop(truth, planner, plan, estimate=True, reserve=g.thrust_reserve, estimator=estimator)
            td = touchdown(truth, flight, case)
            landed[k] += td["landed"]
            cells.append(f"{'yes' if td['landed'] else 'no':>6}  {td['position_m']:8.2f}  {td['velocity_mps']:11.2f}")
        print(f"{i:4d} | {cells[0]} | {cells[1]} | {time.perf_counter() - start:6.0f}")
    print(f"landed: {landed[0]}/{len(runs)} with the filter, {landed[1]}/{len(runs)} with the factors known")


if __name__ == "__main__":
    main()
