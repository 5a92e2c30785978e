"""Sequential studies: the plan fixed up front, its verdicts by hand, and a study that stops at its first look."""

import dataclasses
import json

import pytest

from flipnlp.studies.batch import Batch, read_rows
from flipnlp.studies.closed_loop.sequential import certified_method, run_sequential_study
from flipnlp.studies.confidence import lower_bound, runs_to_show, sequential_plan, upper_bound

from helpers import run_cli, small_case_file


def test_the_plan_looks_first_when_the_claim_could_be_shown_then_doubling():
    plan = sequential_plan(0.9973, 0.95, 5000)
    assert plan.looks == (1515, 3030, 5000) and plan.level == pytest.approx(1 - 0.05 / 3)
    assert plan.looks[0] == runs_to_show(0.9973, plan.level)  # failure-free, at the per-look level
    assert sequential_plan(0.9973, 0.95, 1200).looks == (1200,)  # one look: the whole confidence at once
    assert sequential_plan(0.5, 0.8, 6).looks == (4, 6)  # 0.1^(1/4) = 0.56 >= 0.5 > 0.1^(1/3)


def test_each_look_decides_by_its_own_level():
    plan = sequential_plan(0.97, 0.95, 1000)
    assert plan.looks == (144, 288, 576, 1000)
    level = 1 - 0.05 / 4
    assert plan.verdict(144, 144) == "shown" and lower_bound(144, 144, level) >= 0.97
    assert plan.verdict(143, 144) == "undecided"  # one failure is too many at the first look
    assert plan.verdict(265, 288) == "refuted" and upper_bound(265, 288, level) < 0.97
    assert plan.verdict(282, 288) == "undecided"


def test_the_certified_method_is_the_full_guidance_when_flown():
    assert certified_method(("open_loop", "lqr", "closed_loop_naive", "closed_loop")) == "closed_loop"
    assert certified_method(("lqr", "open_loop")) == "lqr"  # else the last in the study's order


def calm(case):
    spreads = ("thrust_bias", "thrust_drift_per_s", "gimbal_misalignment_deg", "gimbal_time_constant", "aero_factor",
               "wind_mps", "gust_mps", "isp", "mass_kg", "initial_state")  # fmt: skip
    numbers = {name: 0.0 for name in spreads}
    return dataclasses.replace(case, disturbance=dataclasses.replace(case.disturbance, **numbers))


def test_a_study_stops_at_the_first_look_that_decides_and_resumes_to_the_same_verdict(small_case, tmp_path):
    plan = sequential_plan(0.5, 0.8, 6)  # looks after 4 and 6 runs
    options = {"methods": ("open_loop",), "batch": Batch(workers=1, progress=False)}
    shown = run_sequential_study(calm(small_case), plan, 2000, tmp_path / "calm", **options)
    assert shown.sequential["verdict"] == "shown" and shown.sequential["runs_used"] == 4  # the nominal lands 4/4
    assert len(read_rows(tmp_path / "calm" / "rows.jsonl")) == 4  # the last two runs were never flown
    written = json.loads((tmp_path / "calm" / "summary.json").read_text())
    assert written["sequential"] == shown.sequential and written["runs"] == 4
    assert written["summary"]["open_loop"]["landed"] == 4
    again = run_sequential_study(calm(small_case), plan, 2000, tmp_path / "calm",
                                 **{**options, "batch": Batch(workers=1, progress=False, resume=True)})  # fmt: skip
    assert again.sequential == shown.sequential
    # the disturbed vehicle flying the nominal optimum open loop misses: refuted at the only look
    refuted = run_sequential_study(small_case, sequential_plan(0.9, 0.8, 6), 2000, tmp_path / "disturbed", **options)
    record = refuted.sequential
    assert record["looks"] == [6] and record["runs_used"] == 6 and record["verdict"] == "refuted"
    assert upper_bound(record["successes"], 6, 0.8) < 0.9


def test_the_command_line_runs_a_sequential_study_and_says_its_verdict(tmp_path):
    case = small_case_file(tmp_path)
    common = (
        "closed-loop",
        "--case",
        str(case),
        "--methods",
        "open_loop",
        "--workers",
        "1",
        "--no-progress",
        "--no-compile",
    )
    out = tmp_path / "seq"
    result = run_cli(*common, "--target-rate", "0.9", "--confidence", "0.8", "--max-runs", "6", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "looks after 6 runs, each at 80 %" in result.stdout
    assert "claim 'open_loop landing rate >= 90 %' at 80 % confidence: REFUTED after 6 runs" in result.stdout
    assert json.loads((out / "summary.json").read_text())["sequential"]["verdict"] == "refuted"
    bad = run_cli(*common, "--target-rate", "1.5", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and bad.stderr.strip() == "flipnlp: error: --target-rate: must lie in (0, 1), got 1.5"


def test_a_sequential_sweep_certifies_ipopt_warms_verified_rate(tmp_path):
    out = tmp_path / "sweep"
    common = ("sweep", "--cd", "1.0", "--adam-iterations", "20", "--workers", "1", "--no-progress", "--no-compile")
    result = run_cli(*common, "--target-rate", "0.5", "--confidence", "0.8", "--max-runs", "6", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "looks after 4, 6 samples, each at 90 %" in result.stdout  # 0.1^(1/4) = 0.56 >= 0.5
    assert "claim 'ipopt_warm verified rate >= 50 %' at 80 % confidence: SHOWN after 4 runs" in result.stdout
    written = json.loads((out / "summary.json").read_text())
    assert written["sequential"]["successes"] == 4 and written["dispersions"] == 4
    assert len(read_rows(out / "rows.jsonl")) == 4  # the last two samples were never solved
    two = run_cli(*common, "--cd", "0.5,1.0", "--target-rate", "0.5", "--out", str(tmp_path / "two"))
    assert two.returncode == 2 and "--target-rate: certifies one rate, so one C_D at a time" in two.stderr
