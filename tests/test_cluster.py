"""A closed-loop study on a real Dask cluster: its rows equal the local pool's, and a worker killed
mid-study loses and duplicates no row (the scheduler re-runs its task; only the client writes rows)."""

import os
import signal
import threading
import time

import pytest

from flipnlp.studies.batch import Batch, read_rows
from flipnlp.studies.closed_loop.study import draw_runs, run_batch

SAME = ("id", "run", "method", "landed", "contact", "replans", "failed_replans")
CLOSE = ("position_m", "velocity_mps", "pitch_deg", "fuel_kg")


def kill_a_busy_worker(client, rows_path, killed: list, timeout_s: float = 300.0) -> None:
    """Once the first row is written, SIGKILL a worker that is flying a run (its nanny starts a new one)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if rows_path.exists() and rows_path.read_text().strip():
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
        time.sleep(0.05)


def test_a_killed_worker_loses_and_duplicates_no_row_and_the_rows_equal_the_pools(small_case, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    specs = draw_runs(small_case, 3, 2000, methods=("closed_loop",))
    pool = run_batch(specs, tmp_path / "pool", Batch(workers=2, progress=False))
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster.scheduler_address) as client,
    ):
        killed: list = []
        out = tmp_path / "dask"
        killer = threading.Thread(target=kill_a_busy_worker, args=(client, out / "rows.jsonl", killed))
        killer.start()
        rows = run_batch(specs, out, Batch(dask_address=cluster.scheduler_address, progress=False))
        killer.join()
    assert killed, "no worker was busy after the first row: the study ended too soon to test a kill"
    written = [r["id"] for r in read_rows(out / "rows.jsonl")]
    assert sorted(written) == sorted(r["id"] for r in pool) and len(written) == len(set(written)) == 3
    # the same draws flown by other processes: the same flights (Ipopt and the integrator are deterministic;
    # only the wall-clock fields differ)
    for mine, theirs in zip(rows, pool, strict=True):
        assert {k: mine[k] for k in SAME} == {k: theirs[k] for k in SAME}
        assert [mine[k] for k in CLOSE] == pytest.approx([theirs[k] for k in CLOSE], rel=1e-9)
