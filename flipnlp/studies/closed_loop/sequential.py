"""A closed-loop study that draws until its claim "landing rate >= target" is shown, refuted or out of runs.

The plan (:func:`~flipnlp.studies.confidence.sequential_plan`) is fixed before the first run: the looks and
each look's confidence level. The draws are those of a fixed-size study of ``max_runs`` from the same seed
(its first runs), so a sequential study's rows are a prefix of the full study's, and it resumes like one.
"""

from __future__ import annotations

from pathlib import Path

from flipnlp.case import Case
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.studies.batch import LOCAL_POOL, Batch, run_in_looks
from flipnlp.studies.closed_loop.study import METHODS, Study, draw_checked_runs, run_batch, summarize, write_study
from flipnlp.studies.confidence import SequentialPlan


def certified_method(methods: tuple[str, ...]) -> str:
    """The method whose landing rate a sequential study certifies: the full guidance when flown, else the last."""
    return "closed_loop" if "closed_loop" in methods else [m for m in METHODS if m in methods][-1]


def run_sequential_study(
    case: Case,
    plan: SequentialPlan,
    seed: int,
    out: Path,
    *,
    methods: tuple[str, ...] = METHODS,
    evaluation: Evaluation = IN_VM,
    save_runs: bool = False,
    batch: Batch = LOCAL_POOL,
) -> Study:
    """Fly the runs of ``plan``'s looks in turn until one decides the claim for :func:`certified_method`;
    write ``out/summary.json`` with the summary of the runs flown and its ``sequential`` record (target,
    confidence, looks, the per-look level, the verdict and the runs used).

    Raises
    ------
    InputError, RuntimeError
        As :func:`~flipnlp.studies.closed_loop.study.run_study`.
    """
    study = draw_checked_runs(case, plan.looks[-1], seed, out, methods=methods, evaluation=evaluation,
                              save_runs=save_runs)  # fmt: skip
    method = certified_method(study[0].methods)
    rows, record = run_in_looks(
        plan,
        study,
        lambda specs, stage: run_batch(specs, out, stage, study=study),
        lambda rows: sum(bool(r.get("landed")) for r in rows if r["method"] == method),
        batch,
    )
    flown = study[: record["runs_used"]]
    return write_study(out, seed, flown, rows, summarize(rows, case, plan.confidence), {"method": method, **record})
