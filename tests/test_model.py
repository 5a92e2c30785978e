"""Sign conventions and physics of the model, checked on hand-computable states."""

import dataclasses
import math

import numpy as np
import pytest

from flipnlp import build_problem, load_case
from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics, engine_torque, gimbal_error_at_rate, gimbal_rate


def state(problem, theta_deg, vx=0.0, vy=0.0, gimbal_deg=0.0):
    x = problem.x0.copy()
    x[2] = np.radians(theta_deg)
    x[3:5] = np.array([vx, vy]) / problem.scales.velocity_mps
    x[5] = 0.0
    x[7] = np.radians(gimbal_deg)
    return x


def test_positive_gimbal_gives_counter_clockwise_torque(problem1):
    x = state(problem1, 90.0, gimbal_deg=5.0)
    u = np.array([1.0, np.radians(5.0)])
    assert engine_torque(x, u, problem1.params, numpy_ops) > 0
    xdot = dynamics(x, u, problem1.params, numpy_ops)
    assert xdot[5] > 0
    # thrust tilts to θ − δ: at θ = 90° a positive deflection pushes towards +x
    assert xdot[3] > 0


def test_engine_torque_magnitude_in_si(problem1):
    x = state(problem1, 90.0, gimbal_deg=10.0)
    u = np.array([1.0, np.radians(10.0)])
    torque_nm = engine_torque(x, u, problem1.params, numpy_ops) * problem1.scales.force_n * problem1.scales.length_m
    assert torque_nm == pytest.approx(2.3e6 * 20.0 * np.sin(np.radians(10.0)), rel=1e-12)


def test_belly_flop_drag_balances_weight_and_pitches_nose_up(problem1):
    # Table 1: a0 = 0 at the initial state for the nominal C_D = 1.0 (S_ref chosen so).
    x = problem1.x0
    u = np.array([0.25, 0.0])
    p = problem1.params
    fax, fay, moment = p.aero(x, numpy_ops)
    weight = x[6] * p.gravity
    assert np.hypot(fax, fay) == pytest.approx(weight, rel=1e-3)
    assert moment < 0  # clockwise: from 170° towards 90°, i.e. the drag helps the flip
    assert dynamics(x, u, p, numpy_ops)[6] < 0  # burning fuel


def test_tail_first_descent_is_aerodynamically_stable(problem1):
    p = problem1.params
    for tilt in (-5.0, 5.0):
        _, _, moment = p.aero(state(problem1, 90.0 + tilt, vy=-50.0), numpy_ops)
        assert np.sign(moment) == -np.sign(tilt)
    _, _, moment = p.aero(state(problem1, 90.0, vy=-50.0), numpy_ops)
    assert moment == pytest.approx(0.0, abs=1e-15)


def test_free_fall_without_thrust_or_drag_is_gravity(problem1):
    x = state(problem1, 90.0)  # at rest: drag is zero
    xdot = dynamics(x, np.array([0.0, 0.0]), problem1.params, numpy_ops)
    assert xdot[4] * problem1.scales.acceleration_mps2 == pytest.approx(-9.80665, rel=1e-12)
    assert xdot[3] == 0.0 and xdot[6] == 0.0


def test_gimbal_lag_relaxes_with_time_constant(problem1):
    x = state(problem1, 90.0, gimbal_deg=0.0)
    xdot = dynamics(x, np.array([0.5, 0.1]), problem1.params, numpy_ops)
    rate_per_s = xdot[7] / problem1.scales.time_s
    assert rate_per_s == pytest.approx(0.1 / 0.1, rel=1e-12)  # (δ − δ_d)/T_d with T_d = 0.1 s


def test_the_servo_reaches_a_rate_at_the_error_computed_for_it(problem1):
    p = dataclasses.replace(problem1.params, gimbal_rate_max=2.0)
    for rate in (0.1, 1.0, 1.9):
        assert gimbal_rate(gimbal_error_at_rate(rate, p), p, numpy_ops) == pytest.approx(rate, rel=1e-12)
    assert gimbal_error_at_rate(2.0, p) == math.inf  # the servo never slews faster than its limit
    lag = problem1.params.gimbal_time_constant
    assert gimbal_error_at_rate(3.0, problem1.params) == pytest.approx(3.0 * lag, rel=1e-15)  # the lag alone
    small = 1e-4  # a small error: the servo is the lag, to (error / (T_d r))^2 / 3
    assert gimbal_rate(small, p, numpy_ops) == pytest.approx(small / lag, rel=(small / lag / 2.0) ** 2)


@pytest.mark.parametrize("case_number", [1, 2])
def test_the_crossflow_blend_moves_the_force_to_a_crossflow_bodys(case_number):
    """Blended fully (c = 1) the aerodynamics gain, by hand in body axes, a normal force k V² (sin α |sin α| − sin α)
    and an axial one k V² ((1 + r) cos α |cos α| − cos α), k the force scale, V the air speed; 0 along the body."""
    problem = build_problem(load_case(case_number))
    aero, r = problem.params.aero, -0.74
    blended = dataclasses.replace(aero, crossflow=1.0, axial_ratio=r)
    k = getattr(aero, aero.factor_field)  # ½ρ C_D S (case 1) or ½ρ S (case 2), non-dimensional
    V = 50.0 / problem.scales.velocity_mps  # the speed floor (1 mm/s) moves it by (0.001 / 50)², below 1e-9
    for alpha_deg in (0.0, 45.0, 90.0, 120.0, 180.0, 240.0):
        a = math.radians(alpha_deg)
        direction = math.pi / 2 + a  # the body points up (θ = 90°): α from it, counter-clockwise
        x = state(problem, 90.0, *(50.0 * np.array([math.cos(direction), math.sin(direction)])))
        normal = k * V**2 * (math.sin(a) * abs(math.sin(a)) - math.sin(a))  # along e_n = -x
        axial = k * V**2 * ((1 + r) * math.cos(a) * abs(math.cos(a)) - math.cos(a))  # along e_x = +y
        expected = -np.array([-normal, axial])
        with_blend, without = (np.array(model(x, numpy_ops)[:2]) for model in (blended, aero))
        np.testing.assert_allclose(with_blend - without, expected, rtol=1e-9, atol=1e-9 * k * V**2)
