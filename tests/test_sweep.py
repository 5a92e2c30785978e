"""Dispersion sweeps: local pool, a real Dask cluster, resume after a kill, atomic files."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from flipnlp import build_problem, load_case, solve_ipopt
from flipnlp.files import write_json
from flipnlp.studies.batch import Batch, read_rows
from flipnlp.studies.dispersions import DISPERSIONS
from flipnlp.studies.sweep import Sample, dispersed_case, draw_samples, run_sweep, summarize, sweep_identity

from helpers import run_cli

FAST = ["--case", "1", "--cd", "1.0", "--adam-iterations", "30", "--no-progress"]


def rows_of(path):
    return [json.loads(line) for line in (path / "rows.jsonl").read_text().splitlines()]


def test_local_sweep_writes_rows_summary_and_figure(tmp_path):
    out = tmp_path / "sweep"
    result = run_cli("sweep", *FAST, "--dispersions", "2", "--workers", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = sorted(rows_of(out), key=lambda r: r["id"])
    assert [r["id"] for r in rows] == ["cd1-0000", "cd1-0001"]
    samples = draw_samples(load_case(1), "1", [1.0], 2, seed=0, adam_iterations=30)
    for r, sample in zip(rows, samples, strict=True):
        assert r["ipopt_cold_status"] == "Solve_Succeeded" and r["ipopt_cold_success"] is True
        assert r["ipopt_warm_success"] is True and r["adam_iterations"] == 30
        assert {k: r[k] for k in sample.offsets} == sample.offsets
        # the worker's row is the sample's own optimum: an independent solve here gives the same fuel (compiled C
        # there, the VM here: the same arithmetic up to rounding; 1e-6 allows for Ipopt stopping an iterate apart)
        own, _ = solve_ipopt(build_problem(dispersed_case(sample)))
        assert r["ipopt_cold_fuel_kg"] == pytest.approx(own.verification.fuel_kg, rel=1e-6)
        assert r["ipopt_warm_fuel_kg"] == pytest.approx(own.verification.fuel_kg, abs=0.5)
    summary = json.loads((out / "summary.json").read_text())["summary"]["1"]
    assert summary["ipopt_cold"]["success_rate_pct"] == 100.0 and summary["ipopt_cold"]["samples"] == 2
    # 2 of 2 verified: the two-sided 95 % interval's lower end is 0.025^(1/2) (every sample succeeded)
    assert summary["ipopt_cold"]["success_rate_ci"] == pytest.approx([0.025**0.5, 1.0], rel=1e-12)
    assert (out / "sweep.png").stat().st_size > 10_000
    again = run_cli("sweep", *FAST, "--dispersions", "2", "--out", str(out))
    assert again.returncode == 2 and "--resume" in again.stderr and len(again.stderr.strip().splitlines()) == 1


def test_a_sweep_with_ptr_adds_its_column_and_a_new_identity(tmp_path):
    out = tmp_path / "sweep"
    result = run_cli("sweep", *FAST, "--dispersions", "2", "--ptr", "--workers", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr
    for r in rows_of(out):
        assert r["ptr_status"] == "Converged" and r["ptr_success"] is True and r["ptr_iterations"] > 0
        # one optimum: each method stops at its own tolerance, 5e-6 apart at most on the 201-sample sweep
        assert r["ptr_fuel_kg"] == pytest.approx(r["ipopt_cold_fuel_kg"], rel=5e-5)
    summary = json.loads((out / "summary.json").read_text())["summary"]["1"]
    assert list(summary) == ["ipopt_cold", "adam", "ipopt_warm", "ptr"] and summary["ptr"]["verified"] == 2
    assert "ptr" in result.stdout
    plain = draw_samples(load_case(1), "1", [1.0], 2, seed=0, adam_iterations=30)
    with_ptr = draw_samples(load_case(1), "1", [1.0], 2, seed=0, adam_iterations=30, ptr=True)
    assert sweep_identity(plain) != sweep_identity(with_ptr)  # a sweep directory holds one set of methods
    assert [s.offsets for s in plain] == [s.offsets for s in with_ptr]  # on the same draws


def test_dispersions_are_seeded_and_fill_the_envelope():
    case = load_case(1)
    a = draw_samples(case, "1", [0.5, 1.0], 5, seed=3)
    b = draw_samples(case, "1", [0.5, 1.0], 5, seed=3)
    other = draw_samples(case, "1", [0.5, 1.0], 5, seed=4)
    assert a == b and len(a) == 10 and len({s.id for s in a}) == 10
    assert all(s.offsets != t.offsets for s, t in zip(a, other, strict=True))  # the seed is used
    w = case.sweep
    widths = (w.speed_mps, w.flight_path_deg, w.pitch_deg, w.pitch_rate_degps, w.position_m, w.position_m)
    half = dict(zip(DISPERSIONS, widths, strict=True))
    for key, width in half.items():
        values = np.array([s.offsets[key] for s in a])
        assert np.all(np.abs(values) <= width)
        assert np.ptp(values) > width  # ten uniform draws spread over more than half of [-w, w]


def test_dispersed_case_applies_the_offsets_in_si():
    sample = Sample("x", "1", 1.5, dict.fromkeys(DISPERSIONS, 0.0) | {"d_speed_mps": 5.0, "d_flight_path_deg": 2.0})
    sample = dataclasses.replace(sample, offsets=sample.offsets | {"d_x_m": -3.0, "d_pitch_deg": 1.5})
    case = dispersed_case(sample)
    v0 = np.array(load_case(1).initial.velocity_mps)
    v = np.array(case.initial.velocity_mps)
    assert np.hypot(*v) == pytest.approx(113.377, abs=1e-3)  # |(-18.82, -106.73)| = 108.377 m/s, + 5 m/s
    turned = np.degrees(np.arctan2(v[1], v[0]) - np.arctan2(v0[1], v0[0]))
    assert turned == pytest.approx(2.0, abs=1e-12)  # counter-clockwise, like the pitch
    assert case.initial.position_m == (-3.0, 0.0) and case.initial.pitch_deg == 171.5
    assert case.aero.drag_coefficient == 1.5


def test_killed_sweep_resumes_without_losing_or_duplicating_rows(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "flipnlp", "sweep", *FAST, "--dispersions", "4", "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    rows_path = out / "rows.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and not (rows_path.exists() and rows_path.read_text().count("\n") >= 1):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = rows_path.read_text().count("\n")
    assert 1 <= first < 4
    with open(rows_path, "a") as fh:
        fh.write('{"id": "cd1-0003", "cd": 1.0, "ipopt_co')  # a row cut mid-write
    result = run_cli("sweep", *FAST, "--dispersions", "4", "--workers", "1", "--resume", "--out", str(out))
    assert result.returncode == 0, result.stderr
    ids = [r["id"] for r in rows_of(out)]
    assert sorted(ids) == [f"cd1-000{i}" for i in range(4)]  # none lost, none twice


def _running(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie, dead but not yet reaped, is not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_workers_end_when_their_batch_is_killed(tmp_path):
    # a batch killed by a signal (here SIGKILL: no handler runs) cannot stop its pool; its workers stop themselves
    (tmp_path / "slowjob.py").write_text(
        "import os, time\n\ndef job(path):\n    open(path, 'w').write(str(os.getpid()))\n    time.sleep(300)\n"
    )
    marker = tmp_path / "worker.pid"
    script = tmp_path / "batch.py"
    script.write_text(
        f"import sys\nsys.path.insert(0, {str(tmp_path)!r})\n"
        "from flipnlp.studies.batch import execute\nfrom slowjob import job\n"
        f"if __name__ == '__main__':\n    list(execute(job, [{str(marker)!r}], 1, None))\n"
    )
    parent = subprocess.Popen([sys.executable, str(script)])
    deadline = time.time() + 120
    while time.time() < deadline and not (marker.exists() and marker.read_text()):
        time.sleep(0.1)
    worker = int(marker.read_text())
    assert _running(worker)
    parent.kill()
    parent.wait()
    deadline = time.time() + 10  # the worker looks for its parent every 0.5 s
    while time.time() < deadline and _running(worker):
        time.sleep(0.1)
    assert not _running(worker), "the orphaned worker is still running its job"


def test_read_rows_repairs_a_truncated_line(tmp_path):
    path = tmp_path / "rows.jsonl"
    path.write_text('{"id": "a"}\n{"id": "b"}\n{"id": "c", "x"')
    assert [r["id"] for r in read_rows(path)] == ["a", "b"]
    assert path.read_text() == '{"id": "a"}\n{"id": "b"}\n'


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    path = tmp_path / "solution.json"
    write_json(path, {"success": False, "n": 1})

    def crash(_fd):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(KeyboardInterrupt):
        write_json(path, {"success": True, "n": 2})
    assert json.loads(path.read_text()) == {"success": False, "n": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["solution.json"]  # no temporary left behind


def test_sweep_on_a_real_dask_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        samples = draw_samples(load_case(1), "1", [1.0], 2, seed=1, adam_iterations=20)
        rows = run_sweep(samples, tmp_path / "dask", Batch(dask_address=cluster.scheduler_address, progress=False))
    assert [r["id"] for r in rows] == ["cd1-0000", "cd1-0001"]
    assert all(r["ipopt_cold_success"] for r in rows)
    assert summarize(rows)["1"]["ipopt_warm"]["samples"] == 2
