"""Dispersion sweeps: many initial states, three methods each, every answer verified.

Each sample is solved by Ipopt from the cold guess, by Adam, and by Ipopt
warm-started from Adam (and, with ``ptr``, by PTR from the cold guess). Samples run on a
local process pool, or on an existing Dask cluster (``--dask tcp://host:port``). Rows are appended to
``rows.jsonl`` as they finish, so an interrupted sweep resumes where it
stopped without re-solving or duplicating a sample.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flipnlp.case import Case, load_case, with_overrides
from flipnlp.errors import InputError
from flipnlp.methods import SWEEP_ORDER, Method
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.studies.batch import LOCAL_POOL, Batch, collect, open_batch, run_in_looks
from flipnlp.studies.confidence import clopper_pearson
from flipnlp.studies.dispersions import DISPERSIONS, initial_half_widths, offset_initial


@dataclass(frozen=True)
class Sample:
    """One dispersed case: the C_D and the offsets of the initial state [SI, deg]."""

    id: str
    case: str
    cd: float | None
    offsets: dict
    adam_iterations: int | None = None
    transcription: str = "multiple-shooting"
    evaluation: Evaluation = IN_VM
    ptr: bool = False  # also solved by PTR (successive convexification) from the cold guess

    @property
    def methods(self) -> tuple[Method, ...]:
        return (*SWEEP_ORDER, Method.PTR) if self.ptr else SWEEP_ORDER


def draw_samples(
    case: Case,
    case_ref: str,
    cds: list[float | None],
    dispersions: int,
    seed: int,
    adam_iterations: int | None = None,
    evaluation: Evaluation = IN_VM,
    ptr: bool = False,
) -> list[Sample]:
    """``dispersions`` uniform dispersions per C_D within the case's ``[sweep]`` half-widths (seeded).

    ``evaluation`` says how the workers evaluate (:class:`~flipnlp.solvers.codegen.Evaluation`); ``ptr``
    adds PTR to each sample's methods.

    Raises
    ------
    InputError
        A C_D the case cannot take, ``dispersions < 1`` or ``adam_iterations < 1`` (each named as its parameter).
    """
    for cd in cds:
        with_overrides(case, drag_coefficient=cd)
    if dispersions < 1:
        raise InputError(f"`dispersions`: must be >= 1, got {dispersions}")
    if adam_iterations is not None and adam_iterations < 1:
        raise InputError(f"`adam_iterations`: must be >= 1, got {adam_iterations}")
    rng = np.random.default_rng(seed)
    half = initial_half_widths(case)
    samples = []
    for cd in cds:
        for i in range(dispersions):
            offsets = dict(zip(DISPERSIONS, (rng.uniform(-1.0, 1.0, 6) * half).tolist(), strict=True))
            label = f"cd{cd:g}-{i:04d}" if cd is not None else f"{i:04d}"
            samples.append(Sample(label, case_ref, cd, offsets, adam_iterations, evaluation=evaluation, ptr=ptr))
    return samples


def dispersed_case(sample: Sample) -> Case:
    """The sample's case: the base case with C_D and the initial-state offsets applied."""
    case = with_overrides(load_case(sample.case), drag_coefficient=sample.cd)
    return dataclasses.replace(case, initial=offset_initial(case.initial, sample.offsets))


def _metrics(prefix: str, solution) -> dict:
    v = solution.verification
    return {
        f"{prefix}_status": solution.status,
        f"{prefix}_success": solution.success,
        f"{prefix}_fuel_kg": v.fuel_kg,
        f"{prefix}_position_error_m": v.position_error_m,
        f"{prefix}_velocity_error_mps": v.velocity_error_mps,
        f"{prefix}_iterations": solution.iterations,
        f"{prefix}_time_s": solution.solve_time_s,
    }


def solve_sample(sample: Sample) -> dict:
    """Solve one sample by its methods (:attr:`Sample.methods`); never raises (errors become a row)."""
    from flipnlp.problem import build_problem
    from flipnlp.solvers.adam_settings import AdamSettings
    from flipnlp.studies.crosscheck import run_crosscheck

    row = {"id": sample.id, "cd": sample.cd, **sample.offsets}
    try:
        problem = build_problem(dispersed_case(sample))
        adam = AdamSettings.from_case(problem, iterations=sample.adam_iterations)
        ptr = "cold" if sample.ptr else None
        check = run_crosscheck(problem, sample.transcription, adam=adam, evaluation=sample.evaluation, ptr=ptr)
        for method in sample.methods:
            row.update(_metrics(method.slug, check.solutions[method]))
    except Exception as exc:  # a crashed sample is a failed row, not a failed sweep
        for method in sample.methods:
            row.setdefault(f"{method.slug}_status", f"error: {type(exc).__name__}: {exc}")
            row.setdefault(f"{method.slug}_success", False)
    return row


def _solve_sample_rows(sample: Sample) -> list[dict]:
    """:func:`solve_sample` as a batch job (a list of rows)."""
    return [solve_sample(sample)]


SWEEP_MANIFEST = "sweep.json"


def sweep_identity(samples: list[Sample]) -> str:
    """A hash of what the samples are (case file contents, C_D, offsets, settings), not how they run."""
    digests = {}
    for case in {s.case for s in samples}:
        text = Path(case).read_text() if Path(case).is_file() else case
        digests[case] = hashlib.sha256(text.encode()).hexdigest()
    described = [[s.id, digests[s.case], s.cd, s.offsets, s.adam_iterations, s.transcription] for s in samples]
    if any(s.ptr for s in samples):  # (sweeps without PTR keep the identity they had)
        described.append("ptr")
    return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()


def run_sweep(
    samples: list[Sample],
    out: Path,
    batch: Batch = LOCAL_POOL,
    study: list[Sample] | None = None,
) -> list[dict]:
    """Solve ``samples`` as ``batch`` says (skipping those already in ``out/rows.jsonl`` with ``batch.resume``);
    its ``command`` is recorded in ``sweep.json``. ``samples`` may be the first of a larger ``study`` (a
    sequential one), whose samples identify the directory."""
    out = Path(out)
    rows_path = out / "rows.jsonl"
    what = "its case, C_D, seed, dispersions, Adam iterations or methods"
    study = study or samples
    done = open_batch(out, SWEEP_MANIFEST, sweep_identity(study), len(study), "sweep", what, batch)
    finished = {r["id"] for r in done}
    todo = [s for s in samples if s.id not in finished]
    collect(
        _solve_sample_rows,
        todo,
        rows_path,
        done,
        len(samples),
        batch,
        label="sweep",
        metric="verified (ipopt warm)",
        tally=lambda rows: float(sum(bool(r.get(f"{Method.IPOPT_WARM.slug}_success")) for r in rows)),
    )
    order = {s.id: i for i, s in enumerate(samples)}
    return sorted((r for r in done if r["id"] in order), key=lambda r: order[r["id"]])


CERTIFIED = Method.IPOPT_WARM
"""The method whose verified rate a sequential sweep certifies: Ipopt warm-started from Adam, the cross-check's
reference."""


def run_sequential_sweep(samples: list[Sample], plan, out: Path, batch: Batch = LOCAL_POOL) -> tuple[list, dict]:
    """Solve the samples of ``plan``'s looks (a :class:`~flipnlp.studies.confidence.SequentialPlan`; ``samples``
    has at least its last look's) in turn until one decides "the :data:`CERTIFIED` method's verified rate >=
    the target": ``(the rows solved, the record: method, target, confidence, looks, verdict, runs used,
    successes)``."""
    slug, study = CERTIFIED.slug, samples[: plan.looks[-1]]
    rows, record = run_in_looks(
        plan,
        study,
        lambda first, stage: run_sweep(first, out, stage, study=study),
        lambda rows: sum(bool(r.get(f"{slug}_success")) for r in rows),
        batch,
    )
    return rows, {"method": slug, **record}


def row_methods(rows: list[dict]) -> tuple[Method, ...]:
    """The methods the rows were solved by, in their order (:data:`SWEEP_ORDER`, then PTR)."""
    return tuple(m for m in (*SWEEP_ORDER, Method.PTR) if any(f"{m.slug}_status" in r for r in rows))


def summarize(rows: list[dict], confidence: float = 0.95) -> dict:
    """Per C_D and method: the verified rate with its exact ``confidence`` interval (``success_rate_ci``,
    fractions), fuel percentiles, iterations and time."""
    out, methods = {}, row_methods(rows)
    for cd in sorted({r["cd"] for r in rows}, key=lambda c: -1 if c is None else c):
        group = [r for r in rows if r["cd"] == cd]
        per = {}
        for m in (method.slug for method in methods):
            ok = [r for r in group if r.get(f"{m}_success")]
            fuel = [r[f"{m}_fuel_kg"] for r in ok]
            per[m] = {
                "samples": len(group),
                "verified": len(ok),
                "success_rate_pct": 100.0 * len(ok) / len(group),
                "success_rate_ci": clopper_pearson(len(ok), len(group), confidence),
                "confidence": confidence,
                "fuel_kg_p5_p50_p95": np.percentile(fuel, [5, 50, 95]).tolist() if fuel else None,
                "median_iterations": float(np.median([r.get(f"{m}_iterations", np.nan) for r in group])),
                "median_time_s": float(np.median([r.get(f"{m}_time_s", np.nan) for r in group])),
            }
        out["all" if cd is None else f"{cd:g}"] = per
    return out
