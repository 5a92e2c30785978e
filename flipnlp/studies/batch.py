"""Many independent jobs, rows appended as they finish: the machinery ``sweep`` and ``closed-loop`` share.

Jobs run on a local process pool or an existing Dask cluster. Each job
returns a list of rows (dicts with a string ``id``); they are appended to
``rows.jsonl`` in one write and fsync, so an interrupted batch resumes where it
stopped. A manifest beside the rows holds a hash of what the batch is, so a
resume never mixes two batches.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from multiprocessing import get_context
from pathlib import Path

from flipnlp.errors import InputError
from flipnlp.files import json_safe, write_text_atomic
from flipnlp.io.manifest import write_manifest


@dataclass(frozen=True)
class Batch:
    """How a batch runs, whatever its jobs: on ``workers`` local processes (default: all cores) or the Dask
    scheduler at ``dask_address``; continuing ``rows.jsonl`` with ``resume``; with a progress bar; and the
    ``command`` recorded in its manifest."""

    workers: int | None = None
    dask_address: str | None = None
    resume: bool = False
    progress: bool = True
    command: list[str] | None = None


LOCAL_POOL = Batch()
"""A fresh batch on all local cores, with a progress bar."""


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
        write_rows(path, rows)
    return rows


def write_rows(path: Path, rows: list[dict]) -> None:
    """Replace ``path`` with ``rows``, atomically."""
    write_text_atomic(path, "".join(json.dumps(json_safe(r)) + "\n" for r in rows))


def append_rows(path: Path, rows: list[dict]) -> None:
    """Append ``rows`` in one write, then fsync."""
    with open(path, "a") as fh:
        fh.write("".join(json.dumps(json_safe(r)) + "\n" for r in rows))
        fh.flush()
        os.fsync(fh.fileno())


def open_batch(out: Path, manifest: str, identity: str, jobs: int, kind: str, what: str, batch: Batch) -> list[dict]:
    """The rows already in ``out/rows.jsonl``, after checking they belong to this batch; writes the manifest
    (:func:`flipnlp.io.manifest.write_manifest`: provenance, the batch's ``command``, ``sha256`` and ``jobs``).

    Raises
    ------
    InputError
        Rows exist and ``batch.resume`` is off, or they belong to another ``kind`` of batch (``what`` may differ).
    """
    out.mkdir(parents=True, exist_ok=True)
    rows_path, manifest_path = out / "rows.jsonl", out / manifest
    done = read_rows(rows_path)
    if done and not batch.resume:
        raise InputError(f"`out`: {rows_path} already holds {len(done)} rows; pass `resume` to continue it")
    if done:
        try:
            recorded = json.loads(manifest_path.read_text()).get("sha256")
        except (OSError, json.JSONDecodeError, AttributeError):
            recorded = None
        if recorded != identity:
            raise InputError(
                f"`resume`: {out} holds another {kind} ({what} differ, or it has no {manifest}); "
                "continue it with the same arguments, or choose another `out`"
            )
    write_manifest(manifest_path, batch.command, sha256=identity, jobs=jobs)
    return done


def execute(function: Callable, jobs: Iterable, workers: int | None, dask_address: str | None) -> Iterator:
    """``function(job)`` for every job, in completion order, on processes or a Dask cluster."""
    jobs = list(jobs)
    if not jobs:
        return
    if dask_address:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        with Client(dask_address, timeout=30) as client:
            for future in dask_completed(client.map(function, jobs, pure=False)):
                yield future.result()
        return
    with ProcessPoolExecutor(
        max_workers=workers or os.cpu_count() or 1,
        mp_context=get_context("spawn"),
        initializer=end_with_parent,
        initargs=(os.getpid(),),
    ) as pool:
        for future in as_completed([pool.submit(function, job) for job in jobs]):
            yield future.result()


PARENT_POLL_S = 0.5  # how often a pool worker checks that its batch is still running [s]


def end_with_parent(parent: int) -> None:
    """Pool-worker initializer: the worker ends itself once ``parent`` is no longer its parent.

    A batch killed by a signal (``kill``, a CI timeout, even SIGKILL) cannot stop its
    workers; without this they would fly on through the jobs already queued to them
    and then wait forever for more.
    """

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="end-with-parent", daemon=True).start()


def collect(
    function: Callable,
    todo: list,
    rows_path: Path,
    done: list[dict],
    total: int,
    batch: Batch,
    *,
    label: str,
    metric: str,
    tally: Callable[[list[dict]], float],
) -> list[dict]:
    """Run ``function`` (job → list of rows) over ``todo``, appending each job's rows as it finishes to
    ``rows_path`` and to ``done``; the bar shows jobs done of ``total`` and ``tally(done)``."""
    from flipnlp.progress import steps_progress

    with steps_progress(label, total, enabled=batch.progress, metric=metric) as bar:
        count = total - len(todo)
        for rows in execute(function, todo, batch.workers, batch.dask_address):
            append_rows(rows_path, rows)
            done.extend(rows)
            count += 1
            bar.update(count, tally(done))
    return done


def run_in_looks(plan, jobs: list, run: Callable, successes: Callable, batch: Batch) -> tuple[list[dict], dict]:
    """Run the first ``plan.looks[i]`` of ``jobs`` in turn (``run(first_jobs, batch)`` → rows, continuing the
    same rows after the first look) until ``plan.verdict`` decides on ``successes(rows)`` successes;
    ``(the rows, the record: target, confidence, looks, level per look, verdict, jobs used, successes)``.

    ``plan`` is a :class:`~flipnlp.studies.confidence.SequentialPlan`, fixed before the first job.
    """
    for look, used in enumerate(plan.looks):
        rows = run(jobs[:used], batch if look == 0 else replace(batch, resume=True))
        count = successes(rows)
        verdict = plan.verdict(count, used)
        if verdict != "undecided":
            break
    record = {"target_rate": plan.target_rate, "confidence": plan.confidence, "looks": list(plan.looks),
              "level_per_look": plan.level, "verdict": verdict, "runs_used": used, "successes": count}  # fmt: skip
    return rows, record
