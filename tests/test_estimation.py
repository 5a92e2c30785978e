"""The factor estimator's random walk: a drag that thins with the air is followed as fast as its walk allows."""

import dataclasses

import numpy as np

from flipnlp.case import with_settings
from flipnlp.problem import build_problem
from flipnlp.studies.closed_loop.estimation import FactorEstimator, propagate


def track_a_ramping_drag(case, intervals: int = 40, dt_s: float = 0.25) -> float:
    """Feed the estimator exact measurements of the planner's model whose aerodynamic factor ramps from 0.87
    to 1 (the air's density from 1.2 km to the pad at an 8.5 km scale height) over ``intervals``; return the
    estimate's error at the end [-]."""
    problem = build_problem(case)
    estimator = FactorEstimator(problem, case.guidance, 0.05)
    pieces = [(dt_s / problem.scales.time_s, np.array([0.3, 0.0]))]
    x = problem.x0.copy()
    for k in range(intervals):
        true = np.array([1.0, 0.87 + 0.13 * (k + 1) / intervals, 0.0])
        end = propagate(problem, true, x, pieces)
        estimator.update(dt_s, x, pieces, end)
        x = end
    return abs(estimator.estimate[1] - true[1])


def test_a_faster_aerodynamic_walk_follows_thinning_air_closer(small_case):
    slow = track_a_ramping_drag(small_case)
    fast = track_a_ramping_drag(with_settings(small_case, ["guidance.estimation_aero_drift=0.02"]))
    assert fast < 0.5 * slow, (fast, slow)  # the walk sets the estimate's lag behind a ramp (measured 0.0054, 0.026)
    assert fast < 0.02  # within 2 % of the drag at the end of a 13 % ramp


def test_the_aerodynamic_walk_is_its_own_the_thrust_and_wind_keep_theirs(small_case):
    case = with_settings(small_case, ["guidance.estimation_aero_drift=0.02"])
    g = case.guidance
    drift = FactorEstimator(build_problem(case), g, 0.05).drift
    np.testing.assert_array_equal(drift, [g.estimation_drift, 0.02, g.estimation_drift * g.estimation_wind_mps])
    assert dataclasses.replace(g, estimation_aero_drift=g.estimation_drift) == small_case.guidance
