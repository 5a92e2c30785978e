"""The independent re-simulation accepts the optimum and catches corrupted controls."""

import dataclasses
import math

import numpy as np
import pytest

from flipnlp import solve_ipopt
from flipnlp.verify import flip_time, resimulate, verify

from helpers import small_problem


@pytest.fixture(scope="module")
def optimum():
    problem = small_problem(1.0)
    _, raw = solve_ipopt(problem)
    return problem, raw


def test_optimum_passes_and_resimulation_matches_solver_states(optimum):
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time, raw.states)
    assert v.passed, v.failures
    assert v.max_state_gap["y"] < 0.5 and v.max_state_gap["vy"] < 0.05
    fuel_solver = (raw.states[6, 0] - raw.states[6, -1]) * problem.scales.mass_kg
    assert v.fuel_kg == pytest.approx(fuel_solver, rel=1e-4)


def test_corrupted_thrust_is_caught(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[0, 10] = min(corrupted[0, 10] + 0.05, 1.0) if corrupted[0, 10] < 0.9 else corrupted[0, 10] - 0.05
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    assert v.position_error_m > problem.case.tolerance.position_m


def test_corrupted_gimbal_is_caught(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[1, 5:8] *= -1.0
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    assert v.pitch_error_deg > 0.1 or v.pitch_rate_error_degps > 0.1


def test_out_of_bound_control_is_caught(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[0, 0] = 1.2  # 120 % throttle
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    assert v.bound_violations["throttle"] == pytest.approx(0.2 / 0.75)


def test_nan_controls_fail_cleanly(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[0, 3] = np.nan
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    # max(0.0, nan) is 0.0 in Python: a NaN must still read as a violation, never as "inside the bounds"
    assert v.bound_violations["throttle"] == math.inf
    assert v.bound_violations["mass"] == math.inf and v.bound_violations["gimbal"] == math.inf  # states NaN after k=3
    assert v.max_bound_violation == math.inf
    assert math.isnan(v.position_error_m) and math.isnan(v.fuel_kg)
    assert "bound violation inf > 1e-06" in v.failures
    assert any(f.startswith("position_error_m nan") for f in v.failures)


def test_resimulation_holds_control_constant_per_interval(problem1):
    # Full throttle, no gimbal: mass drops linearly at T/(Isp g0), independent of the integrator.
    K = 10
    controls = np.vstack([np.ones(K), np.zeros(K)])
    states = resimulate(problem1, controls, problem1.final_time)
    v = problem1.case.vehicle
    burn = v.thrust_max_n / (v.isp_s * problem1.case.environment.gravity_mps2)
    t_s = problem1.final_time * problem1.scales.time_s
    assert states[6, -1] * problem1.scales.mass_kg == pytest.approx(v.mass_wet_kg - burn * t_s, rel=1e-10)


def test_flip_time_reads_the_rotation_phase():
    t = np.linspace(0, 10, 11)
    pitch = np.radians([170, 170, 160, 140, 120, 100, 94, 91, 90, 90, 90])
    assert flip_time(t, pitch, 170, 90, 5) == pytest.approx(4.0)  # leaves 170±5 at 2 s, enters 90±5 at 6 s
    assert np.isnan(flip_time(t, np.radians(np.full(11, 170.0)), 170, 90, 5))


def test_a_path_that_dips_below_the_pad_between_nodes_is_caught(problem1):
    # Upright, 1 m above the pad limit, falling at 20 m/s, full thrust (net +7.2 m/s² up): the vehicle stops
    # 27 m below the limit after 2.8 s and climbs back, so both nodes of a 6 s interval lie above the pad.
    s = problem1.scales
    x0 = problem1.x0.copy()
    x0[1] = problem1.height_min + 1.0 / s.length_m
    x0[2], x0[3], x0[4], x0[5] = np.pi / 2, 0.0, -20.0 / s.velocity_mps, 0.0
    start = dataclasses.replace(problem1, x0=x0)
    controls = np.array([[1.0, 1.0], [0.0, 0.0]])
    final_time = 12.0 / s.time_s
    nodes = resimulate(start, controls, final_time)
    assert np.all(nodes[1] > start.height_min)  # every node is above the pad: a node check passes
    v = verify(start, controls, final_time)
    assert v.below_pad_m == pytest.approx(26.7, abs=1.5)  # 20²/(2·7.2) − 1 m, less a little drag
    assert v.below_pad_time_s == pytest.approx(2.8, abs=0.3)
    assert not v.passed and any("below the pad limit" in f for f in v.failures)


def test_the_optimum_stays_above_the_pad_between_nodes(optimum):
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time)
    assert v.below_pad_m <= problem.case.tolerance.position_m and v.passed
