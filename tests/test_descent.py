"""The terminal descent: the plans' gate above the pad, and the sink to ground contact from there.

Small settings (``conftest.small_case``: K = 30 with six RK4 substeps, VM evaluation); the expected contact
time and speed are worked out by hand from the case's numbers.
"""

import math

import numpy as np
import pytest

from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.studies.closed_loop.flight import Flight
from flipnlp.studies.closed_loop.lqr import descend
from flipnlp.studies.closed_loop.navigation import Navigation
from flipnlp.studies.closed_loop.study import RunSpec, fly_methods, nominal_plan, touchdown
from flipnlp.studies.closed_loop.truth import Truth, zero_draw

GATE = ["guidance.gate_height_m=0.5", "guidance.gate_speed_mps=0.3", "guidance.descent_hold_s=4"]


def hand_contact(case, height_m: float, speed_mps: float, mass_kg: float) -> tuple[float, float, float]:
    """Contact time [s], sink speed [m/s] and the speed's largest drift [m/s] of a sink at constant speed whose
    thrust holds each re-plan interval's starting weight: within an interval the mass burns at ``mdot =
    weight / (g0 I_sp)``, so the net acceleration grows to ``g mdot dt / m`` and the speed drifts by at most
    ``g mdot dt t / (2 m)`` by time t (drag at 0.3 m/s is 1e-5 g)."""
    g, dt = case.environment.gravity_mps2, case.guidance.replan_every_s
    t = height_m / speed_mps
    drift = g * (mass_kg * g / (9.80665 * case.vehicle.isp_s)) / mass_kg * dt * t / 2
    return t, speed_mps, drift


def test_the_plans_end_at_the_gate(small_case):
    case = with_settings(small_case, GATE)
    plan, planner = nominal_plan(case)
    s = planner.problem.scales
    pad = small_case.target.position_m[1]
    assert plan.states[1, -1] * s.length_m == pytest.approx(pad + 0.5, abs=1e-6)  # 0.5 m above the pad
    assert plan.states[4, -1] * s.velocity_mps == pytest.approx(-0.3, abs=1e-6)  # sinking at 0.3 m/s
    assert plan.states[2, -1] == pytest.approx(math.pi / 2, abs=1e-6)  # upright


def test_from_the_gate_the_descent_sinks_to_contact_at_the_gates_speed(small_case):
    case = with_settings(small_case, GATE)
    truth, (_plan, planner) = Truth(case, zero_draw(case)), nominal_plan(case)
    p, s = planner.problem, planner.problem.scales
    z = truth.z0.copy()
    z[:8] = p.x0
    z[[0, 1, 2, 3, 4, 5, 7]] = [*p.target[:2], math.pi / 2, 0.0, p.target[4], 0.0, 0.0]
    flight, navigation = Flight("closed_loop"), Navigation(truth, p, case.guidance)
    descend(truth, flight, navigation, p, (z, z[:8].copy(), math.nan), np.array([1.0, 1.0, 0.0]), 0.0)
    assert flight.contact_s is not None
    t_hand, speed_hand, drift = hand_contact(case, 0.5, 0.3, z[6] * s.mass_kg)
    end = flight.states[-1]
    # the truth (DOP853) and the nominal (RK4, 0.25 s) differ by rounding: the feedback stays at zero
    assert -end[4] == pytest.approx(speed_hand, abs=drift)  # drift 0.006 m/s
    assert flight.contact_s == pytest.approx(t_hand, abs=t_hand * drift / (speed_hand - drift))
    assert abs(end[3]) < 1e-3 and abs(math.degrees(end[2]) - 90.0) < 1e-2


def test_without_disturbances_the_closed_loop_touches_down_after_its_gate(small_case):
    case = with_settings(small_case, GATE)
    flights = fly_methods(RunSpec(0, case, zero_draw(case), methods=("closed_loop",)))
    flight = flights["closed_loop"]
    landing = touchdown(flights["truth"], flight, case)
    t_hand, speed_hand, drift = hand_contact(case, 0.5, 0.3, flight.states[-1][6])
    final_s = case.time.final_time_s
    assert landing["contact"] and landing["landed"]
    # the last plan ends at the gate to 1e-8 m and m/s (measured); from there the sink slows by up to 0.03 m/s
    # (measured 0.021): the throttle holds the weight with the estimator's thrust factor, a few 1e-4 from the
    # calm truth's 1, and the proportional feedback leaves part of that offset
    assert -flight.states[-1][4] == pytest.approx(speed_hand, abs=drift + 0.03)
    assert final_s + t_hand - 0.01 < flight.contact_s < final_s + t_hand * speed_hand / (speed_hand - drift - 0.03)


def test_a_gate_speed_must_be_positive(small_case):
    with pytest.raises(InputError, match=r"guidance\.gate_speed_mps"):
        with_settings(small_case, ["guidance.gate_speed_mps=0"])
    with pytest.raises(InputError, match=r"guidance\.descent_hold_s"):
        with_settings(small_case, ["guidance.descent_hold_s=-1"])
