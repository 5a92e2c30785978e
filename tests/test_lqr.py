"""The LQR baseline: its Riccati recursion, its linearisation, its weights and its flights in the truth.

Small settings (``conftest.small_case``: K = 30 with six RK4 substeps, VM evaluation).
"""

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics, rk4_step
from flipnlp.studies.batch import read_rows
from flipnlp.studies.closed_loop.lqr import bryson_weights, linearise, riccati_gains
from flipnlp.studies.closed_loop.nominal import nominal_plan
from flipnlp.studies.closed_loop.study import METHODS, RunSpec, draw_runs, fly_methods, touchdown
from flipnlp.studies.closed_loop.truth import zero_draw

from helpers import run_cli, small_case_file


def test_a_long_horizon_riccati_gain_is_the_infinite_horizon_one():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(4, 4)) * 0.5, rng.normal(size=(4, 2))
    Q, R = np.diag([1.0, 2.0, 0.5, 1.0]), np.diag([0.3, 1.0])
    K = 400
    gains = riccati_gains(np.repeat(a[None], K, 0), np.repeat(b[None], K, 0), Q, R, np.zeros((4, 4)))
    P = scipy.linalg.solve_discrete_are(a, b, Q, R)
    expected = np.linalg.solve(R + b.T @ P @ b, b.T @ P @ a)
    np.testing.assert_allclose(gains[0], expected, rtol=1e-9, atol=1e-12)  # both converge to machine precision
    # the last gain sees only P_K = 0: no state cost after the last control, so no feedback
    np.testing.assert_allclose(gains[-1], 0.0, atol=1e-15)


def test_the_linearisation_is_the_rk4_maps_derivative(small_case):
    plan, planner = nominal_plan(small_case)
    p = planner.problem
    A, B = linearise(p, plan)
    assert A.shape == (30, 8, 8) and B.shape == (30, 8, 2)
    h = plan.duration_s / p.scales.time_s / 30

    def step(x, u):
        return rk4_step(lambda xi, ui: dynamics(xi, ui, p.params, numpy_ops), x, u, h, p.substeps)

    k, eps = 17, 1e-6
    x, u = plan.states[:, k], plan.controls[:, k]
    fd_x = np.column_stack([(step(x + e, u) - step(x - e, u)) / (2 * eps) for e in np.eye(8) * eps])
    fd_u = np.column_stack([(step(x, u + e) - step(x, u - e)) / (2 * eps) for e in np.eye(2) * eps])
    # central differences of a smooth map: truncation ~eps^2, rounding ~1e-16 / eps = 1e-10
    np.testing.assert_allclose(A[k], fd_x, atol=1e-8)
    np.testing.assert_allclose(B[k], fd_u, atol=1e-8)


def test_bryson_weights_cost_one_unit_at_the_stated_deviation(small_case):
    _plan, planner = nominal_plan(small_case)
    p, lqr = planner.problem, small_case.lqr
    Q, R = bryson_weights(p, lqr)
    s = p.scales.state_si
    deviation = np.zeros(8)
    deviation[0] = lqr.position_m / s[0]  # 1 m in x, non-dimensional
    assert deviation @ Q @ deviation == pytest.approx(1.0, rel=1e-12)
    deviation = np.zeros(8)
    deviation[5] = np.radians(lqr.pitch_rate_degps) / s[5]
    assert deviation @ Q @ deviation == pytest.approx(1.0, rel=1e-12)
    assert Q[6, 6] == Q[7, 7] == 0.0  # the mass and the gimbal's state are not tracked
    du = np.array([lqr.throttle, np.radians(lqr.gimbal_deg)])
    assert du @ R @ du == pytest.approx(2.0, rel=1e-12)


def test_without_disturbances_lqr_flies_the_plan_it_tracks(small_case):
    plain = with_settings(small_case, ["lqr.throttle_reserve=0"])  # it tracks the nominal optimum itself
    spec = RunSpec(0, plain, zero_draw(plain), methods=("open_loop", "lqr"))
    flights = fly_methods(spec)
    assert set(flights) == {"truth", "open_loop", "lqr"}
    lqr, played = (np.array(flights[m].segments["throttle"]) for m in ("lqr", "open_loop"))
    # the truth (DOP853) leaves the planner's RK4 nodes by at most the verification tolerances: tiny feedback
    np.testing.assert_allclose(lqr, played, atol=1e-4)  # measured 3e-5
    td = touchdown(flights["truth"], flights["lqr"], plain)
    tol = small_case.tolerance
    assert td["landed"] and td["position_m"] <= tol.position_m and td["velocity_mps"] <= tol.velocity_mps
    # with the reserve it tracks the optimum that keeps the throttle 5 % below the maximum, and lands it
    flights = fly_methods(RunSpec(0, small_case, zero_draw(small_case), methods=("lqr",)))
    ceiling = small_case.vehicle.throttle_max - small_case.lqr.throttle_reserve
    throttle = np.array(flights["lqr"].segments["throttle"])
    assert ceiling - 1e-3 < throttle.max() <= ceiling + 1e-4  # its full-throttle burn is at the ceiling
    assert touchdown(flights["truth"], flights["lqr"], small_case)["landed"]


def test_lqr_with_a_reserve_lands_what_open_loop_and_the_plain_tracking_cannot(small_case):
    """On the fuel optimum (no throttle effort); with the effort the plain tracking reaches the pad slowly (below)."""
    draw = dataclasses.replace(zero_draw(small_case), aero_factor=0.1, wind_mps=-2.0)  # 10 % more drag, a headwind
    optimal = with_settings(small_case, ["guidance.throttle_effort_weight=0"])
    plain = with_settings(optimal, ["lqr.throttle_reserve=0"])
    flights = {case.lqr.throttle_reserve: fly_methods(RunSpec(0, case, draw, methods=("open_loop", "lqr")))
               for case in (plain, optimal)}  # fmt: skip
    played = touchdown(flights[0.0]["truth"], flights[0.0]["open_loop"], small_case)
    assert played["position_m"] > 100.0 and not played["landed"]  # measured 155 m off at 25 m/s at t_f
    # tracking the fuel optimum, whose burns sit on the throttle's bounds, the feedback saturates: the path
    # reaches the pad 3 s early (measured 16.9 s, 12.9 m/s, 4.4 m off)
    tracked = touchdown(flights[0.0]["truth"], flights[0.0]["lqr"], small_case)
    assert tracked["contact"] and not tracked["landed"] and tracked["velocity_mps"] > 5.0
    # tracking the optimum that keeps 5 % of throttle back, it lands (measured 0.10 m, 0.008 m/s)
    reserved = touchdown(flights[0.05]["truth"], flights[0.05]["lqr"], small_case)
    assert reserved["landed"] and reserved["position_m"] < 0.5 and reserved["velocity_mps"] < 0.1
    lo, hi = small_case.vehicle.throttle_min, small_case.vehicle.throttle_max
    throttle = np.array(flights[0.05]["lqr"].segments["throttle"])
    assert np.all((throttle >= lo) & (throttle <= hi)) and throttle.max() > hi - 0.05  # it used the reserve
    # the case's nominal pays the throttle effort: its burn is spread, so even the plain tracking has room and
    # reaches the pad slowly (measured 0.40 m/s against 12.9 m/s; it misses by pitch rate, 4.5 deg/s)
    spread = with_settings(small_case, ["lqr.throttle_reserve=0"])
    assert spread.guidance.throttle_effort_weight > 0
    flown = fly_methods(RunSpec(0, spread, draw, methods=("lqr",)))
    assert touchdown(flown["truth"], flown["lqr"], small_case)["velocity_mps"] < 1.0


def test_methods_choose_the_flights_not_the_draws(small_case, tmp_path):
    every, some = draw_runs(small_case, 3, 5), draw_runs(small_case, 3, 5, methods=("lqr", "open_loop"))
    assert [s.draw for s in every] == [s.draw for s in some]
    assert some[0].methods == ("open_loop", "lqr") and every[0].methods == METHODS  # in the table's order
    with pytest.raises(InputError, match="`methods`"):
        draw_runs(small_case, 1, 5, methods=("lqr", "mpc"))
    out = tmp_path / "cl"
    args = ["closed-loop", "--case", str(small_case_file(tmp_path)), "--runs", "2", "--seed", "5", "--tuning"]
    args += ["--workers", "1"]
    result = run_cli(*args, "--methods", "open_loop,lqr", "--no-compile", "--no-progress", "--out", str(out))
    assert result.returncode == 0, result.stderr
    rows = read_rows(out / "rows.jsonl")
    assert [r["id"] for r in rows] == ["0000/open_loop", "0000/lqr", "0001/open_loop", "0001/lqr"]
    assert "lqr" in result.stdout and "closed_loop_naive" not in result.stdout
    bad = run_cli(*args, "--methods", "lqr,mpc", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "--methods" in bad.stderr
    assert not (tmp_path / "x").exists()
