"""Dispersion sweeps: many initial states, three methods each, every answer verified.

Each sample is solved by Ipopt from the cold guess, by Adam, and by Ipopt
warm-started from Adam. Samples run on a local process pool, or on an existing
Dask cluster (``--dask tcp://host:port``). Rows are appended to
``rows.jsonl`` as they finish, so an interrupted sweep resumes where it
stopped without re-solving or duplicating a sample.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from flipnlp.case import Case, CaseError, load_case, with_overrides
from flipnlp.methods import SWEEP_ORDER, Method
from flipnlp.solution import json_safe, write_text_atomic

DISPERSIONS = ("d_speed_mps", "d_flight_path_deg", "d_pitch_deg", "d_pitch_rate_degps", "d_x_m", "d_y_m")


@dataclass(frozen=True)
class Sample:
    """One dispersed case: the C_D and the offsets of the initial state [SI, deg]."""

    id: str
    case: str
    cd: float | None
    offsets: dict
    adam_iterations: int | None = None
    transcription: str = "multiple-shooting"
    compile: bool = False
    cache_dir: str | None = None


def draw_samples(
    case: Case,
    case_ref: str,
    cds: list[float | None],
    n: int,
    seed: int,
    adam_iterations: int | None = None,
    compile: bool = False,
    cache_dir: Path | None = None,
) -> list[Sample]:
    """``n`` uniform dispersions per C_D within the case's ``[sweep]`` half-widths (seeded).

    ``compile`` and ``cache_dir`` say how the workers evaluate (see :mod:`flipnlp.codegen`).

    Raises
    ------
    CaseError
        A C_D the case cannot take, ``n < 1`` or ``adam_iterations < 1`` (named as the CLI's flags).
    """
    for cd in cds:
        with_overrides(case, drag_coefficient=cd)
    if n < 1:
        raise CaseError(f"--dispersions: must be >= 1, got {n}")
    if adam_iterations is not None and adam_iterations < 1:
        raise CaseError(f"--adam-iterations: must be >= 1, got {adam_iterations}")
    rng = np.random.default_rng(seed)
    w = case.sweep
    half = np.array([w.speed_mps, w.flight_path_deg, w.pitch_deg, w.pitch_rate_degps, w.position_m, w.position_m])
    samples = []
    for cd in cds:
        for i in range(n):
            offsets = dict(zip(DISPERSIONS, (rng.uniform(-1.0, 1.0, 6) * half).tolist(), strict=True))
            label = f"cd{cd:g}-{i:04d}" if cd is not None else f"{i:04d}"
            cache = None if cache_dir is None else str(cache_dir)
            samples.append(Sample(label, case_ref, cd, offsets, adam_iterations, compile=compile, cache_dir=cache))
    return samples


def dispersed_case(sample: Sample) -> Case:
    """The sample's case: the base case with C_D and the initial-state offsets applied."""
    case = with_overrides(load_case(sample.case), drag_coefficient=sample.cd)
    ini, o = case.initial, sample.offsets
    vx, vy = ini.velocity_mps
    speed = math.hypot(vx, vy) + o["d_speed_mps"]
    gamma = math.atan2(vy, vx) + math.radians(o["d_flight_path_deg"])
    initial = dataclasses.replace(
        ini,
        position_m=(ini.position_m[0] + o["d_x_m"], ini.position_m[1] + o["d_y_m"]),
        velocity_mps=(speed * math.cos(gamma), speed * math.sin(gamma)),
        pitch_deg=ini.pitch_deg + o["d_pitch_deg"],
        pitch_rate_degps=ini.pitch_rate_degps + o["d_pitch_rate_degps"],
    )
    return dataclasses.replace(case, initial=initial)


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
    """Solve one sample by the three methods; never raises (errors become a row)."""
    from flipnlp.adam import AdamSettings
    from flipnlp.crosscheck import run_crosscheck
    from flipnlp.problem import build_problem

    row = {"id": sample.id, "cd": sample.cd, **sample.offsets}
    try:
        problem = build_problem(dispersed_case(sample))
        adam = AdamSettings.from_case(problem, iterations=sample.adam_iterations)
        check = run_crosscheck(
            problem, sample.transcription, adam=adam, compile=sample.compile, cache_dir=sample.cache_dir
        )
        for method in SWEEP_ORDER:
            row.update(_metrics(method.slug, check.solutions[method]))
    except Exception as exc:  # a crashed sample is a failed row, not a failed sweep
        for method in SWEEP_ORDER:
            row.setdefault(f"{method.slug}_status", f"error: {type(exc).__name__}: {exc}")
            row.setdefault(f"{method.slug}_success", False)
    return row


def read_rows(path: Path) -> list[dict]:
    """Rows already written; a truncated or foreign line (a killed writer, a stray edit) is dropped and
    the file repaired."""
    if not path.exists():
        return []
    rows, lines, damaged = [], path.read_text().splitlines(), False
    for line in lines:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            row = None
        if isinstance(row, dict) and isinstance(row.get("id"), str):
            rows.append(row)
        else:
            damaged = True
    if damaged:
        write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))
    return rows


SWEEP_MANIFEST = "sweep.json"


def sweep_identity(samples: list[Sample]) -> str:
    """A hash of what the samples are (case file contents, C_D, offsets, settings), not how they run."""
    digests = {}
    for case in {s.case for s in samples}:
        text = Path(case).read_text() if Path(case).is_file() else case
        digests[case] = hashlib.sha256(text.encode()).hexdigest()
    described = [[s.id, digests[s.case], s.cd, s.offsets, s.adam_iterations, s.transcription] for s in samples]
    return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()


def _append(path: Path, row: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(json_safe(row)) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def run_sweep(
    samples: list[Sample],
    out: Path,
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> list[dict]:
    """Solve ``samples`` (skipping those already in ``out/rows.jsonl`` with ``resume``)."""
    from flipnlp.progress import steps_progress

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path, manifest = out / "rows.jsonl", out / SWEEP_MANIFEST
    done = read_rows(rows_path)
    if done and not resume:
        raise CaseError(f"--out: {rows_path} already holds {len(done)} rows; pass --resume to continue it")
    identity = sweep_identity(samples)
    if done:
        try:
            recorded = json.loads(manifest.read_text()).get("sweep_sha256")
        except (OSError, json.JSONDecodeError, AttributeError):
            recorded = None
        if recorded != identity:
            raise CaseError(
                f"--resume: {out} holds another sweep (its case, C_D, seed, dispersions or Adam iterations "
                "differ, or it has no sweep.json); continue it with the same arguments, or choose another --out"
            )
    write_text_atomic(manifest, json.dumps({"sweep_sha256": identity, "samples": len(samples)}) + "\n")
    finished = {r["id"] for r in done}
    todo = [s for s in samples if s.id not in finished]
    with steps_progress("sweep", len(samples), enabled=progress) as bar:
        count = len(samples) - len(todo)
        for row in _execute(todo, workers, dask_address):
            _append(rows_path, row)
            done.append(row)
            count += 1
            bar.update(count, float(sum(bool(r.get(f"{Method.IPOPT_WARM.slug}_success")) for r in done)))
    order = {s.id: i for i, s in enumerate(samples)}
    return sorted((r for r in done if r["id"] in order), key=lambda r: order[r["id"]])


def _execute(todo: list[Sample], workers: int | None, dask_address: str | None):
    if not todo:
        return
    if dask_address:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        with Client(dask_address, timeout=30) as client:
            futures = client.map(solve_sample, todo, pure=False)
            for future in dask_completed(futures):
                yield future.result()
        return
    workers = workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        for future in as_completed([pool.submit(solve_sample, s) for s in todo]):
            yield future.result()


def summarize(rows: list[dict]) -> dict:
    """Success rate, fuel percentiles, iterations and time per C_D and method."""
    out = {}
    for cd in sorted({r["cd"] for r in rows}, key=lambda c: -1 if c is None else c):
        group = [r for r in rows if r["cd"] == cd]
        per = {}
        for m in (method.slug for method in SWEEP_ORDER):
            ok = [r for r in group if r.get(f"{m}_success")]
            fuel = [r[f"{m}_fuel_kg"] for r in ok]
            per[m] = {
                "samples": len(group),
                "verified": len(ok),
                "success_rate_pct": 100.0 * len(ok) / len(group),
                "fuel_kg_p5_p50_p95": np.percentile(fuel, [5, 50, 95]).tolist() if fuel else None,
                "median_iterations": float(np.median([r.get(f"{m}_iterations", np.nan) for r in group])),
                "median_time_s": float(np.median([r.get(f"{m}_time_s", np.nan) for r in group])),
            }
        out["all" if cd is None else f"{cd:g}"] = per
    return out
