"""The guidance's engine model (``guidance.engine_time_constant_s``): the delivered throttle against the
first-order lag worked out by hand, and against the truth's own lagged engine in flight."""

import math

import numpy as np
import pytest

from flipnlp.case import with_settings
from flipnlp.studies.closed_loop.engine import PIECE_SHARE, delivered
from flipnlp.studies.closed_loop.estimation import NOMINAL_ESTIMATE, propagate
from flipnlp.studies.closed_loop.flight import Flight, Plan, fly
from flipnlp.studies.closed_loop.lqr import with_engine_lag
from flipnlp.studies.closed_loop.study import RunSpec, fly_methods
from flipnlp.studies.closed_loop.truth import Truth, zero_draw


def test_the_delivered_throttle_is_the_first_order_lag_by_hand():
    tau, dt = 0.1, 0.35
    pieces, end = delivered([(dt, np.array([1.0, 0.02]))], 0.25, tau)
    # by hand: T(t) = 1 - 0.75 exp(-t / tau); its mean over dt is 1 - 0.75 tau / dt (1 - exp(-dt / tau))
    assert end == pytest.approx(1.0 - 0.75 * math.exp(-dt / tau), abs=1e-15)
    durations = np.array([h for h, _ in pieces])
    assert len(pieces) == math.ceil(dt / (PIECE_SHARE * tau)) and durations.sum() == pytest.approx(dt, abs=1e-15)
    mean = sum(h * u[0] for h, u in pieces) / dt
    assert mean == pytest.approx(1.0 - 0.75 * tau / dt * (1.0 - math.exp(-dt / tau)), abs=1e-14)
    assert all(u[1] == 0.02 for _, u in pieces)  # the gimbal has its own actuator in the model: unchanged
    throttles = [u[0] for _, u in pieces]
    assert throttles == sorted(throttles) and 0.25 < throttles[0] < throttles[-1] < 1.0  # rising towards 1


def test_without_a_lag_the_pieces_pass_unchanged_and_a_start_at_nan_is_the_first_command():
    pieces = [(0.2, np.array([0.6, 0.0])), (0.1, np.array([0.8, 0.0]))]
    same, end = delivered(pieces, 0.3, 0.0)
    assert same is pieces and end == 0.8
    started, _ = delivered(pieces, math.nan, 0.05)
    assert started[0][1][0] == pytest.approx(0.6, abs=1e-15)  # the engine starts at its first command


def test_the_engine_model_predicts_the_truths_lagged_engine(small_case):
    """The truth's lagged engine (DOP853) against the guidance's model flown by the planner's RK4, over 1 s of
    throttle steps: equal to RK4's accuracy with the model, 1 m/s apart without it."""
    case = with_settings(small_case, ["truth.throttle_time_constant_s=0.2"])
    truth = Truth(case, zero_draw(case))
    p, ts = truth.problem, truth.problem.scales.time_s
    controls = np.array([[0.3, 1.0, 1.0, 0.5], [0.0, 0.0, 0.0, 0.0]])
    plan = Plan(0.0, 1.0, np.zeros((8, 5)), controls)  # four 0.25 s steps
    flight = Flight("open_loop")
    z, flown = fly(truth, flight, flight.start(truth), 0.0, 1.0, plan)
    pieces, throttle = delivered(flown, math.nan, 0.2 / ts)
    assert throttle == pytest.approx(z[8], abs=1e-7)  # the delivered throttle at the end, by both codes
    with_model, without = propagate(p, NOMINAL_ESTIMATE, p.x0, pieces), propagate(p, NOMINAL_ESTIMATE, p.x0, flown)
    v = p.scales.velocity_mps
    # m/s: RK4 on 0.05-0.1 s pieces against DOP853 (3.3e-4 measured); the unmodelled lag costs 1.01 m/s
    assert np.abs(with_model[3:5] - z[3:5]).max() * v < 2e-3
    assert np.abs(without[3:5] - z[3:5]).max() * v > 0.5


def test_the_throttle_is_sent_ahead_of_the_plan_by_the_lead():
    plan = Plan(0.0, 1.0, np.zeros((8, 5)), np.array([[0.3, 1.0, 0.6, 0.5], [0.0, 0.01, 0.02, 0.03]]))
    # at 0.2 s with a 0.1 s lead: the throttle of 0.3 s (interval 1), the gimbal of 0.2 s (interval 0)
    np.testing.assert_array_equal(plan.sent(0.2, 0.1), [1.0, 0.0])
    pieces = plan.pieces(0.0, 0.5, 1.0, lead_s=0.1)
    assert [round(dt, 12) for dt, _ in pieces] == [0.15, 0.1, 0.15, 0.1]
    assert [u[0] for _, u in pieces] == [0.3, 1.0, 1.0, 0.6] and [u[1] for _, u in pieces] == [0.0, 0.0, 0.01, 0.01]


def test_in_flight_the_estimator_reads_the_delivered_throttle_not_a_thrust_error(small_case):
    """A calm truth but for the engine's 0.2 s lag, told to the guidance: the thrust and aerodynamic factors are
    exactly 1, and the estimate stays there (1.8e-5 measured). Flown with the lag unknown to the guidance, the
    same flight's thrust estimate wanders 8 % off (measured): the lag read as a thrust error."""
    lag = ["truth.throttle_time_constant_s=0.2", "guidance.engine_time_constant_s=0.2"]
    case = with_settings(small_case, lag)
    flight = fly_methods(RunSpec(0, case, zero_draw(case), methods=("closed_loop",)))["closed_loop"]
    estimates = np.array(flight.estimates)[:, 1:3]
    assert len(estimates) > 10 and np.abs(estimates - 1.0).max() < 1e-3  # RK4's error on 0.1 s pieces, with room


def test_the_lagged_map_flies_the_engine_models_mean_and_end_throttle():
    """:func:`with_engine_lag` on a map that integrates its throttle (x' = u): one interval from the engine at
    0.3 under a command of 0.8 moves x by the delivered throttle's mean and leaves the engine where
    :func:`delivered` (piecewise, another code path) says it is."""
    h, tau, engine, command = 0.25, 0.2, 0.3, 0.8
    A, B = np.zeros((1, 1, 1)), np.full((1, 1, 2), h)  # x_next = x + h u: A's identity is left out, x starts at 0
    A_lag, B_lag = with_engine_lag(A, B, h, tau)
    x_next = A_lag[0] @ np.array([0.0, engine]) + B_lag[0] @ np.array([command, 0.0])
    pieces, end = delivered([(h, np.array([command, 0.0]))], engine, tau)
    assert x_next[0] == pytest.approx(sum(dt * u[0] for dt, u in pieces), abs=1e-14)  # h x the lag's mean
    assert x_next[1] == pytest.approx(end, abs=1e-14)
    assert x_next[0] == pytest.approx(h * command - (command - engine) * tau * (1 - math.exp(-h / tau)), abs=1e-14)
