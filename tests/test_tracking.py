"""The plan-tracking feedback between re-plans (``guidance.tracking``).

Small settings (``conftest.small_case``: K = 30, six RK4 substeps, a re-plan every second, VM evaluation).
"""

import math

import numpy as np
import pytest

from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.studies.closed_loop.estimation import NOMINAL_ESTIMATE, propagate
from flipnlp.studies.closed_loop.flight import Flight, fly
from flipnlp.studies.closed_loop.lqr import linearise
from flipnlp.studies.closed_loop.nominal import nominal_plan
from flipnlp.studies.closed_loop.tracking import PlanTracker, window_maps
from flipnlp.studies.closed_loop.truth import Truth, zero_draw


def test_the_window_maps_equal_finite_differences_of_the_planners_model(small_case):
    """Φ and Γ over a window of 5 plan intervals (CasADi's exact Jacobians, composed) against central
    differences of the numpy RK4 map flown over the same intervals: a second code path."""
    plan, planner = nominal_plan(small_case)
    problem = planner.problem
    A, B = linearise(problem, plan)
    phi, gamma = window_maps(A, B, np.array([10, 15]))
    h = plan.duration_s / problem.scales.time_s / plan.controls.shape[1]

    def flown(x, correction):
        return propagate(problem, NOMINAL_ESTIMATE, x, [(h, plan.controls[:, k] + correction) for k in range(10, 15)])

    x0, eps = plan.states[:, 10], 1e-6
    for i in range(8):
        e = np.zeros(8)
        e[i] = eps
        fd = (flown(x0 + e, 0.0) - flown(x0 - e, 0.0)) / (2 * eps)
        np.testing.assert_allclose(phi[0][:, i], fd, rtol=1e-6, atol=1e-7)  # central differences: O(eps^2)
    for i in range(2):
        e = np.zeros(2)
        e[i] = eps
        fd = (flown(x0, e) - flown(x0, -e)) / (2 * eps)
        np.testing.assert_allclose(gamma[0][:, i], fd, rtol=1e-6, atol=1e-7)


def fly_offset(case, mode: str, offset_m: float) -> np.ndarray:
    """The nominal plan flown in the calm truth from ``offset_m`` downrange of its start, navigation perfect,
    with ``guidance.tracking = mode`` correcting it once per re-plan interval: the end state (SI)."""
    case = with_settings(case, [f"guidance.tracking={mode}"])
    plan, planner = nominal_plan(case)
    truth, tracker = Truth(case, zero_draw(case)), PlanTracker(planner, mode)
    z = truth.z0.copy()
    z[:8] = plan.states[:, 0]
    z[0] += offset_m / planner.problem.scales.length_m
    flight, t, step = Flight("closed_loop"), 0.0, case.guidance.replan_every_s
    while t < plan.end_s - 1e-9 and flight.contact_s is None:
        t_next = min(t + step, plan.end_s)
        z, _ = fly(truth, flight, z, t, t_next, tracker.corrected(plan, z[:8], t, NOMINAL_ESTIMATE))
        t = t_next
    return np.array(flight.states[-1])


def test_tracking_takes_out_a_start_offset_that_the_open_loop_plan_keeps(small_case):
    """3 m downrange at the start: the plan flown open loop ends about 3 m off the target (its velocity
    profile is the nominal's); the feedback (``[lqr]``'s weights, 1 m of position per unit) ends within a
    fifth of that (measured 0.1 m)."""
    target = small_case.target.position_m[0]
    open_loop = fly_offset(small_case, "off", 3.0)
    assert abs(open_loop[0] - target) > 2.0
    tracked = fly_offset(small_case, "stale", 3.0)
    assert abs(tracked[0] - target) < 0.6
    assert abs(math.degrees(tracked[2]) - 90.0) < abs(math.degrees(open_loop[2]) - 90.0) + 2.0


def test_on_the_plans_own_path_the_feedback_only_takes_out_the_models_error(small_case):
    """From the plan's own start the open-loop flight ends 1.3 cm downrange of the target (measured): the
    planner's RK4 map (six substeps per 0.67 s interval) against the truth's DOP853. The feedback, whose
    reference is the plan flown in the planner's model between nodes, takes that out (measured 2e-5 m)
    and changes the fuel by the few kilograms the correction costs (measured 2.2 kg)."""
    target = np.array([*small_case.target.position_m, math.radians(small_case.target.pitch_deg)])
    open_loop, tracked = fly_offset(small_case, "off", 0.0), fly_offset(small_case, "always", 0.0)
    assert 5e-3 < abs(open_loop[0] - target[0]) < 5e-2
    np.testing.assert_allclose(tracked[:3], target, atol=1e-3)  # m, m, rad
    assert abs(tracked[6] - open_loop[6]) < 10.0  # kg


def test_an_unknown_tracking_mode_is_refused(small_case):
    with pytest.raises(InputError, match=r"guidance\.tracking"):
        with_settings(small_case, ["guidance.tracking=sometimes"])
