"""The factor estimator's random walk: a drag that thins with the air is followed as fast as its walk allows; the
aerodynamics' shape, fitted when estimated."""

import dataclasses

import numpy as np
import pytest

from flipnlp.case import with_settings
from flipnlp.problem import build_problem
from flipnlp.studies.closed_loop.estimation import FactorEstimator, propagate

from helpers import shape_free


def track_a_ramping_drag(case, intervals: int = 40, dt_s: float = 0.25) -> float:
    """Feed the estimator exact measurements of the planner's model whose aerodynamic factor ramps from 0.87
    to 1 (the air's density from 1.2 km to the pad at an 8.5 km scale height) over ``intervals``; return the
    estimate's error at the end [-]."""
    problem = build_problem(case)
    estimator = FactorEstimator(problem, case.guidance, 0.05)
    pieces = [(dt_s / problem.scales.time_s, np.array([0.3, 0.0]))]
    x = problem.x0.copy()
    for k in range(intervals):
        true = np.array([1.0, 0.87 + 0.13 * (k + 1) / intervals, 0.0, 0.0, 0.0])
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
    np.testing.assert_array_equal(
        drift, [g.estimation_drift, 0.02, g.estimation_drift * g.estimation_wind_mps, 0.0, 0.0]
    )
    assert dataclasses.replace(g, estimation_aero_drift=g.estimation_drift) == small_case.guidance


def fly_a_crossflow_flip(small_case, shape_prior: float, shape=(1.0, -0.74)) -> np.ndarray:
    """Feed the estimator exact readings of the nominal flip (the small case, K = 30) flown by the planner's
    model blended towards a crossflow body by ``shape`` (α sweeps from 90° to 180°); return its estimate."""
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    problem, truth = shape_free(planner.problem), np.array([1.0, 1.0, 0.0, *shape])  # the truth flies the shape
    guidance = with_settings(small_case, [f"guidance.estimation_shape_prior={shape_prior}"]).guidance
    estimator = FactorEstimator(problem, guidance, 0.05)  # a prior of 0 keeps the planner's drag
    h_s = plan.duration_s / plan.controls.shape[1]
    x = plan.states[:, 0]
    for u in plan.controls.T:
        pieces = [(h_s / problem.scales.time_s, u)]
        end = propagate(problem, truth, x, pieces)
        estimator.update(h_s, x, pieces, end)
        x = end
    return estimator.estimate


def test_a_crossflow_body_is_read_as_wind_unless_its_shape_is_estimated(small_case):
    # case 2's stand-in body seen by case 1's drag: its full crossflow normal force, an axial force 0.26 times
    # as large (docs/aero.md: C_D 3.47 across, 0.9 base-first). Exact readings: the estimate finds the shape
    thrust, aero, wind, crossflow, axial = fly_a_crossflow_flip(small_case, shape_prior=0.5)
    assert crossflow == pytest.approx(1.0, abs=0.01) and axial == pytest.approx(-0.74, abs=0.01)  # 0.998, -0.742
    assert thrust == pytest.approx(1.0, abs=0.002) and aero == pytest.approx(1.0, abs=0.005) and abs(wind) < 0.1
    # the three factors alone read it as a tailwind and a drag error (measured: 15 m/s, 0.58, thrust 0.95)
    thrust, aero, wind, *shape = fly_a_crossflow_flip(small_case, shape_prior=0.0)
    assert shape == [0.0, 0.0] and wind > 5.0 and aero < 0.8


def test_the_planner_has_the_shape_as_parameters_only_when_the_estimator_fits_it(small_case):
    from flipnlp.studies.closed_loop.nominal import planner_problem

    settings = {("guidance.estimation_shape_prior=0",): False, ("guidance.estimation_shape_prior=0.5",): True}
    settings[("guidance.estimation_shape_prior=0.5", "guidance.estimate=false")] = False
    for keys, free in settings.items():
        assert planner_problem(with_settings(small_case, list(keys))).params.aero_shape_free is free
