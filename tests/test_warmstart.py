"""Warm-start files: written from Adam, read back on any grid, bad ones refused."""

import json

import numpy as np
import pytest

from flipnlp import FlipNlp, InputError
from flipnlp.io.warmstart import load_warm_start, save_warm_start

from helpers import run_cli, small_problem


@pytest.fixture(scope="module")
def optimum():
    problem = small_problem(nodes=30)
    return problem, FlipNlp(problem).solve()


def test_round_trip_on_the_same_grid(tmp_path, optimum):
    problem, raw = optimum
    path = save_warm_start(tmp_path / "ws.json", problem, raw.states, raw.controls, raw.final_time, "ipopt")
    guess = load_warm_start(path, problem)
    np.testing.assert_allclose(guess.states, raw.states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(guess.controls, raw.controls, rtol=1e-12, atol=1e-14)
    assert guess.final_time == pytest.approx(raw.final_time)


def test_other_grid_is_resampled_and_ipopt_converges_from_it(tmp_path, optimum):
    problem, raw = optimum
    path = save_warm_start(tmp_path / "ws.json", problem, raw.states, raw.controls, raw.final_time, "ipopt")
    fine = small_problem(nodes=60, substeps=3)
    guess = load_warm_start(path, fine)
    assert guess.states.shape == (8, 61) and guess.controls.shape == (2, 60)
    np.testing.assert_allclose(guess.controls[:, ::2], raw.controls)  # each coarse interval split in two
    np.testing.assert_allclose(guess.states[:, ::2], raw.states)
    warm = FlipNlp(fine).solve(guess)
    cold = FlipNlp(fine).solve()
    assert warm.converged and cold.converged
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)  # one optimum, within Ipopt's tolerance
    # Iteration counts (22 vs 25 here) are too close to order robustly across machines; the head start is
    # clear in the constraint violation after Ipopt's first step: warm 0.0024, cold 0.23 (100x; 10x asserted).
    assert warm.history["inf_pr"][1] < 0.1 * cold.history["inf_pr"][1]


def _write(tmp_path, problem, raw, edit):
    path = save_warm_start(tmp_path / "ws.json", problem, raw.states, raw.controls, raw.final_time, "ipopt")
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("vy"), "missing key 'vy'"),
        (lambda d: d["thrust"].pop(), "'thrust' has shape"),
        (lambda d: d["x"].__setitem__(3, "abc"), "'x' must be a list of numbers"),
        (lambda d: d["t"].reverse(), "'t' must start at 0"),
        (lambda d: d.clear(), "missing key 't'"),
    ],
)
def test_bad_warm_starts_are_refused(tmp_path, optimum, edit, message):
    problem, raw = optimum
    path = _write(tmp_path, problem, raw, edit)
    with pytest.raises(InputError, match=message):
        load_warm_start(path, problem)


def test_nan_values_are_refused(tmp_path, optimum):
    problem, raw = optimum
    states = raw.states.copy()
    states[2, 5] = np.nan
    path = save_warm_start(tmp_path / "ws.json", problem, states, raw.controls, raw.final_time, "x")
    with pytest.raises(InputError, match="'theta' contains NaN"):  # NaN is written as null
        load_warm_start(path, problem)


def test_out_of_bound_controls_are_clipped_with_a_notice(tmp_path, optimum):
    problem, raw = optimum
    controls = raw.controls.copy()
    controls[0, :3] = 1.3
    path = save_warm_start(tmp_path / "ws.json", problem, raw.states, controls, raw.final_time, "x")
    notices = []
    guess = load_warm_start(path, problem, warn=notices.append)
    assert len(notices) == 1 and "clipped 3 control values" in notices[0]
    assert guess.controls.max() <= problem.control_upper.max()


def test_cli_warmstart_then_solve_from_it(tmp_path):
    ws = tmp_path / "ws.json"
    made = run_cli("warmstart", "--case", "1", "--nodes", "45", "--adam-iterations", "300", "--out", str(ws))
    assert made.returncode == 0, made.stderr
    assert "re-simulated terminal miss" in made.stdout
    data = json.loads(ws.read_text())
    assert len(data["t"]) == 46 and len(data["thrust"]) == 45 and data["units"]["thrust"] == "N"
    out = tmp_path / "run"
    solved = run_cli("solve", "--case", "1", "--nodes", "90", "--warm-start", str(ws), "--out", str(out))
    assert solved.returncode == 0, solved.stderr
    report = json.loads((out / "report.json").read_text())
    assert set(report["solutions"]) == {"ipopt (warm)", "ipopt (cold)"}
    assert report["solutions"]["ipopt (warm)"]["success"] is True


def test_cli_refuses_a_broken_warm_start_in_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    result = run_cli("solve", "--warm-start", str(bad), "--out", str(tmp_path / "run"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "invalid JSON" in result.stderr
    assert not (tmp_path / "run").exists()


def test_cli_gradient_routes_give_the_same_adam_iterates(tmp_path):
    thrust = {}
    for route in ("casadi", "torch", "adjoint"):
        ws = tmp_path / f"{route}.json"
        made = run_cli("warmstart", "--adam-iterations", "3", "--grad", route, "--no-progress", "--out", str(ws))
        assert made.returncode == 0, made.stderr
        data = json.loads(ws.read_text())
        assert data["source"] == f"adam ({route} gradient)"
        thrust[route] = np.asarray(data["thrust"])
    # torch autograd and CasADi differentiate the same RK4 rollout (gradients equal to 1e-8, test_adam.py)
    np.testing.assert_allclose(thrust["torch"], thrust["casadi"], rtol=1e-9)
    # the adjoint integrates with torchdiffeq's 3/8-rule RK4: another integrator, so only close (paper: < 0.5 %)
    span = 0.75 * 2.3e6
    assert np.mean(np.abs(thrust["adjoint"] - thrust["casadi"])) < 5e-3 * span


def test_format_versions_one_and_two_are_read_and_a_newer_one_refused(tmp_path, optimum):
    problem, raw = optimum
    path = save_warm_start(tmp_path / "ws.json", problem, raw.states, raw.controls, raw.final_time, "ipopt")
    data = json.loads(path.read_text())
    assert data["format_version"] == 2
    del data["format_version"]  # as files written before refined grids: version 1, read as before
    (tmp_path / "v1.json").write_text(json.dumps(data))
    # the controls come back through N and the full thrust (SI): equal to rounding
    np.testing.assert_allclose(load_warm_start(tmp_path / "v1.json", problem).controls, raw.controls, rtol=1e-14)
    (tmp_path / "v3.json").write_text(json.dumps({**data, "format_version": 3}))
    with pytest.raises(InputError, match=r"v3.json: format_version 3: this flipnlp reads 1 to 2"):
        load_warm_start(tmp_path / "v3.json", problem)
