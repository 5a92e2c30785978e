"""Closed-loop guidance: the truth's disturbances, re-planning, estimation, rows, resume and replay.

Small settings throughout (K = 30 with six RK4 substeps, a re-plan every second, VM evaluation);
the 200-run study is a benchmark (docs/results.md).
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics
from flipnlp.solvers.nlp import FlipNlp
from flipnlp.studies.batch import Batch, read_rows
from flipnlp.studies.closed_loop.estimation import NOMINAL_ESTIMATE, FactorEstimator
from flipnlp.studies.closed_loop.guidance import fly_closed_loop
from flipnlp.studies.closed_loop.study import (
    METHODS,
    REPLANNING,
    RunSpec,
    draw_runs,
    fly_methods,
    fly_run,
    run_batch,
    run_study,
    summarize,
)
from flipnlp.studies.closed_loop.truth import Truth, draw_disturbances, refly, zero_draw

from helpers import run_cli, shape_free, small_case_file

TIMING = ("resolve_p50_s", "resolve_max_s", "resolve_times_s")
# Naive re-planning fails most re-plans of a disturbed run (27 of its 31 s on a mild draw); the tests that
# are about rows and files fly the other three, which share its code.
QUICK = ("open_loop", "lqr", "closed_loop")


@pytest.fixture(scope="module")
def calm(small_case):
    """Every disturbance at zero: the truth is the planner's model."""
    spec = RunSpec(0, small_case, zero_draw(small_case))
    return spec, fly_methods(spec, record_plans=True)


def mild_draw(case, seed=3):
    return draw_disturbances(case, np.random.default_rng(seed), scale=0.3)


def test_without_disturbances_the_closed_loop_lands_the_nominal_optimum(calm, small_case):
    _spec, flights = calm
    tol = small_case.tolerance
    rows = {m: flights[m] for m in METHODS}
    from flipnlp.studies.closed_loop.study import touchdown

    for method in METHODS:
        td = touchdown(flights["truth"], rows[method], small_case)
        # within the optimiser's own verification tolerances: the truth is the model, integrated exactly
        assert td["position_m"] <= tol.position_m and td["velocity_mps"] <= tol.velocity_mps, (method, td)
        assert td["pitch_deg"] <= tol.pitch_deg and td["landed"], (method, td)
    # the first plan starts one interval (1 s) after its measurement, from the state predicted there: the
    # planner's RK4 (K = 30, six substeps) against the truth's DOP853 over 1 s of the nominal commands
    first = flights["closed_loop_naive"].plans[0]
    assert first.start_s == small_case.guidance.latency_intervals * small_case.guidance.replan_every_s == 1.0
    truth_states = np.array(flights["closed_loop_naive"].states)
    at = list(flights["closed_loop_naive"].segments["t_end_s"]).index(pytest.approx(1.0))
    predicted = first.states[:, 0] * flights["truth"].problem.scales.state_si
    np.testing.assert_allclose(predicted[:2], truth_states[at + 1, :2], atol=1e-3)  # m
    # m/s: RK4 steps of 0.11 s against the gimbal's 0.1 s time constant (2e-4 m/s measured)
    np.testing.assert_allclose(predicted[3:5], truth_states[at + 1, 3:5], atol=1e-3)
    assert not any(r["released"] or not r["accepted"] for r in flights["closed_loop"].resolves)
    fuel = {m: touchdown(flights["truth"], rows[m], small_case)["fuel_kg"] for m in METHODS}
    # kg: re-planning alone costs little: it corrects the planner's coarse RK4 (K = 30) against the truth, and
    # as the horizon shrinks its upright stretch (0.5 s) binds more of the grid's nodes (19 kg measured)
    assert abs(fuel["closed_loop_naive"] - fuel["open_loop"]) < 30.0
    assert 0.0 < fuel["closed_loop"] - fuel["open_loop"] < 60.0  # kg: what the 5 % throttle reserve costs


def test_same_seed_same_draws_and_rows_other_seed_other_draws(small_case):
    a, b = draw_runs(small_case, 3, 11), draw_runs(small_case, 3, 11)
    assert [s.draw for s in a] == [s.draw for s in b]
    c = draw_runs(small_case, 3, 12)
    assert all(x.draw != y.draw for x, y in zip(a, c, strict=True))
    spec = RunSpec(0, small_case, mild_draw(small_case), methods=QUICK)
    first, second = fly_run(spec), fly_run(spec)

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]

    assert strip(first) == strip(second)
    assert [r["id"] for r in first] == [f"0000/{m}" for m in QUICK]


def test_wind_changes_the_drag_the_way_it_should(small_case):
    truth = Truth(small_case, zero_draw(small_case))
    p, s = truth.problem, truth.problem.scales
    x = p.x0.copy()  # falling at (-18.8, -106.7) m/s
    calm = dynamics(x, np.array([0.25, 0.0]), p.params, numpy_ops)
    for wind_x in (-5.0, 5.0):
        windy = dataclasses.replace(p.params, wind_x=wind_x / s.velocity_mps)
        ax = dynamics(x, np.array([0.25, 0.0]), windy, numpy_ops)[3]
        # drag is -k |v - w| (v - w): air blowing towards +x pushes the vehicle towards +x
        k = p.params.aero.drag_factor
        rel = x[3:5] - [wind_x / s.velocity_mps, 0.0]
        expected = -k * math.hypot(*rel) * rel[0] - (-k * math.hypot(*x[3:5]) * x[3])
        assert math.copysign(1.0, ax - calm[3]) == math.copysign(1.0, wind_x)
        assert ax - calm[3] == pytest.approx(expected / x[6], rel=1e-9)


def test_thrust_bias_scales_the_thrust_acceleration_by_its_fraction(small_case):
    draw = dataclasses.replace(zero_draw(small_case), thrust_bias=0.03)
    truth, nominal = Truth(small_case, draw), Truth(small_case, zero_draw(small_case))
    segment = truth.segment(0.0, 1e-3, np.array([1.0, 0.0]))
    assert segment["thrust_factor"] == pytest.approx(1.03, abs=1e-15)
    x, z = truth.problem.x0, truth.z0
    dv = truth.fly(z, segment)[0][3:5] - nominal.fly(z, dict(segment, thrust_factor=1.0))[0][3:5]
    p, s = truth.problem.params, truth.problem.scales
    thrust_acc = 0.03 * p.thrust_max / x[6] * np.array([math.cos(x[2]), math.sin(x[2])])
    dt = 1e-3 / s.time_s
    np.testing.assert_allclose(dv / dt, thrust_acc, rtol=2e-3)  # the mass and velocity move within the 1 ms


def test_model_mismatch_flies_two_aerodynamic_models(small_case):
    mismatch = with_settings(small_case, ["disturbance.truth_aero=2"])
    truth = Truth(mismatch, zero_draw(mismatch))
    from flipnlp.model.dynamics import ConstantDrag
    from flipnlp.model.surrogate import SurrogateAero

    assert isinstance(truth.problem.params.aero, SurrogateAero)
    planner = Truth(small_case, zero_draw(small_case)).problem.params.aero
    assert isinstance(planner, ConstantDrag)
    x = truth.problem.x0
    assert truth.problem.params.aero(x, numpy_ops)[1] != pytest.approx(planner(x, numpy_ops)[1], rel=0.05)


def test_a_disturbed_run_lands_with_guidance_where_the_played_back_optimum_misses(small_case):
    """3 % less thrust and a 4 m/s wind: the estimator finds both and the re-planned flight lands."""
    from flipnlp.studies.closed_loop.study import touchdown

    draw = dataclasses.replace(zero_draw(small_case), thrust_bias=-0.03, wind_mps=4.0)
    spec = RunSpec(0, small_case, draw, methods=("open_loop", "closed_loop"))
    flights = fly_methods(spec)
    open_loop, guided = (touchdown(flights["truth"], flights[m], small_case) for m in spec.methods)
    # 3 % of ~17 m/s² of thrust missing over a ~10 s burn: the open loop arrives metres per second too fast
    # (16 m/s measured), far outside the 0.5 m/s envelope; re-planning on the estimates lands inside it
    assert not open_loop["landed"] and open_loop["velocity_mps"] > 10 * small_case.touchdown.velocity_mps
    assert guided["landed"] and guided["position_m"] < 0.1 * small_case.touchdown.position_m
    flight = flights["closed_loop"]
    _t, thrust, aero, wind, *shape = flight.estimates[-1]
    # case 1 estimates the aerodynamics' shape (prior 0.5); the truth flies the planner's drag, and the shape stays
    # within 2 % of its prior at zero (crossflow 4e-6, axial ratio -1.1e-3 measured)
    assert np.max(np.abs(shape)) < 0.01
    assert thrust == pytest.approx(0.97, abs=0.005)  # the mass flow tells the thrust within I_sp's 0 % error
    assert aero == pytest.approx(1.0, abs=0.03)
    assert wind == pytest.approx(4.0, abs=1.0)  # m/s: seen only through the drag, weakly at the end
    assert FactorEstimator.MEASURED == (3, 4, 6)


def test_a_given_estimator_is_what_the_planner_flies_with(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)

    class Known:
        estimate = np.array([0.97, 1.1, 2.0, 0.0, 0.0])  # thrust and aero factors [-], wind [m/s], shape [-]
        updates = 0

        def update(self, *_):
            Known.updates += 1
            return self.estimate

        def alternative(self, *_):
            return None

    real, thrusts = FlipNlp.solve, []

    def recording(self, guess, **kwargs):
        thrusts.append((kwargs["problem"].params.thrust_max, kwargs["problem"].params.wind_x))
        return real(self, guess, **kwargs)

    monkeypatch.setattr(FlipNlp, "solve", recording)
    truth = Truth(small_case, zero_draw(small_case))
    flight = fly_closed_loop(truth, planner, plan, estimate=True, reserve=0.0, estimator=Known())
    nominal, wind = planner.problem.params.thrust_max, 2.0 / planner.problem.scales.velocity_mps
    assert thrusts and all(t == pytest.approx(0.97 * nominal, rel=1e-12) and w == wind for t, w in thrusts)
    assert Known.updates == len(flight.estimates) > 0


def test_the_alternative_is_one_standard_deviation_along_the_least_certain_direction(small_case):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    _, planner = nominal_plan(small_case)
    shaped = with_settings(small_case, ["guidance.estimation_shape_prior=0.3"])  # every direction estimated
    estimator = FactorEstimator(shape_free(planner.problem), shaped.guidance, 0.05)
    x = planner.problem.x0.copy()  # falling towards -x: a wind towards +x opposes it
    assert x[3] < 0 and estimator.alternative(x, 1.0) is None  # no measurement yet: no direction stands out
    rng = np.random.default_rng(0)
    root = np.array([[0.01], [0.02], [1.0], [0.05], [0.05]]) * rng.normal(size=(5, 5))  # factors, shape, wind [m/s]
    estimator.covariance, estimator.measurements = root @ root.T, 1
    estimator.estimate[3:] = 0.5, 0.0  # a shape inside its range: neither side is clipped
    step = estimator.alternative(x, 2.0) - estimator.estimate
    assert step @ np.linalg.solve(estimator.covariance, step) == pytest.approx(4.0, rel=1e-9)  # 2 sigma
    assert step[2] > 0  # the wind side that opposes the horizontal velocity
    x[3] = -x[3]
    np.testing.assert_allclose(estimator.alternative(x, 2.0) - estimator.estimate, -step, rtol=1e-12)
    # least certain in prior standard deviations: no other direction has a larger share of its prior
    prior = estimator.prior_std
    normalised = estimator.covariance / np.outer(prior, prior)

    def share(d):  # the variance along d over the prior's
        n = d / prior
        return n @ normalised @ n / (n @ n)

    assert share(step) == pytest.approx(np.linalg.eigvalsh(normalised)[-1], rel=1e-9)
    assert all(share(step) >= share(d) for d in rng.normal(size=(200, 5)) * prior)
    # an estimate at the edge of the factors' range: the alternative stays inside it, as the estimate does
    estimator.estimate = np.array([1.5, 0.5, 0.0, 1.0, -0.95])
    estimator.covariance = np.diag(estimator.prior_std**2)
    estimator.covariance[0, 1] = estimator.covariance[1, 0] = -0.9 * estimator.prior_std[0] * estimator.prior_std[1]
    for vx in (-1.0, 1.0):  # both sides of the doubt: 3 sigma outwards on one of them
        x[3] = vx
        edge = estimator.alternative(x, 3.0)
        assert np.all((edge[:2] >= 0.5) & (edge[:2] <= 1.5)) and 0 <= edge[3] <= 1 and -0.95 <= edge[4] <= 1


def test_once_the_reserve_is_released_a_replan_tries_the_alternative_first(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan
    from flipnlp.studies.closed_loop.study import method_row, touchdown

    plan, planner = nominal_plan(small_case)

    class Doubtful:
        estimate = np.array([0.5, 1.0, 0.0, 0.0, 0.0])  # half the thrust: no plan can land
        asked = 0

        def update(self, *_):
            return self.estimate

        def alternative(self, *_):
            Doubtful.asked += 1
            return NOMINAL_ESTIMATE  # the truth

    real, thrusts, limits = FlipNlp.solve, [], []

    def recording(self, guess, **kwargs):
        thrusts.append(kwargs["problem"].params.thrust_max / planner.problem.params.thrust_max)
        limits.append(kwargs["max_iter"])
        return real(self, guess, **kwargs)

    monkeypatch.setattr(FlipNlp, "solve", recording)
    # 20 iterations per 1 s interval, all of them the reserve's; a reserve that fails is released for good
    slow = dataclasses.replace(small_case.guidance, solver_iterations_per_s=20.0, reserve_halvings=0,
                               reserve_attempt_intervals=1.0)  # fmt: skip
    monkeypatch.setattr(planner, "guidance", slow)
    truth = Truth(small_case, zero_draw(small_case))
    flight = fly_closed_loop(truth, planner, plan, estimate=True, reserve=0.05, estimator=Doubtful())
    # the estimate with the reserve fails within one interval's 20 iterations; without the reserve the
    # alternative comes first, and it converges at every re-plan
    assert thrusts == pytest.approx([0.5] + [1.0] * len(flight.resolves), rel=1e-12)
    assert limits[:2] == [20, small_case.guidance.max_iterations]
    assert all(r["accepted"] and r["alternative"] for r in flight.resolves) and Doubtful.asked == len(flight.resolves)
    td = touchdown(truth, flight, small_case)
    assert td["landed"] and method_row(RunSpec(0, small_case, truth.draw), flight, td)["alternative_plans"] > 0
    thrusts.clear()
    asked = Doubtful.asked
    off = dataclasses.replace(slow, alternative_sigmas=0.0)
    monkeypatch.setattr(planner, "guidance", off)
    flight = fly_closed_loop(truth, planner, plan, estimate=True, reserve=0.05, estimator=Doubtful())
    assert Doubtful.asked == asked and all(t == pytest.approx(0.5) for t in thrusts)  # switched off: never asked
    assert not any(r["accepted"] for r in flight.resolves)


def test_a_failed_resolve_keeps_the_previous_plan_and_is_counted(small_case, calm, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    _, _flights = calm
    plan, planner = nominal_plan(small_case)
    real = FlipNlp.solve
    calls = {"n": 0}

    def flaky(self, *args, **kwargs):
        calls["n"] += 1
        result = real(self, *args, **kwargs)
        if 3 <= calls["n"] <= 8:  # re-solves 3..8 "fail"
            result.status = "Maximum_Iterations_Exceeded"
        return result

    monkeypatch.setattr(FlipNlp, "solve", flaky)
    truth = Truth(small_case, zero_draw(small_case))
    g = dataclasses.replace(small_case.guidance, free_time_fallback=False)
    monkeypatch.setattr(planner, "guidance", g)
    flight = fly_closed_loop(truth, planner, plan, estimate=False, reserve=0.0)
    failed = [r for r in flight.resolves if not r["accepted"]]
    assert len(failed) == 6 and all(r["status"] == "Maximum_Iterations_Exceeded" for r in failed)
    from flipnlp.studies.closed_loop.study import touchdown

    td = touchdown(truth, flight, small_case)
    assert td["landing_time_s"] == pytest.approx(20.0)
    assert td["position_m"] < 1.0  # the calm truth flies the kept plan; re-planning resumes after the failures


def every_attempt_fails(monkeypatch, record) -> None:
    """Make every re-solve "fail" after 3 iterations (Ipopt still runs), calling ``record(nlp, guess, kwargs)``."""
    real = FlipNlp.solve

    def failing(self, guess, **kwargs):
        record(self, guess, kwargs)
        result = real(self, guess, **kwargs)
        result.status, result.iterations = "Infeasible_Problem_Detected", 3
        return result

    monkeypatch.setattr(FlipNlp, "solve", failing)


def test_a_replan_falls_back_in_order_and_releases_the_reserve_for_good(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    calls, left = [], []
    ts = planner.problem.scales.time_s

    def record(nlp, guess, kwargs):
        calls.append((kwargs["max_iter"], kwargs["throttle_cap"], nlp.free_time))
        left.append(guess.final_time * ts)  # the time to the landing the attempt starts from [s]

    every_attempt_fails(monkeypatch, record)
    for_good = dataclasses.replace(small_case.guidance, max_iterations=10, reserve_halvings=0)
    monkeypatch.setattr(planner, "guidance", for_good)
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.05)
    # with the reserve, without it, then with a free t_f: each attempt may spend the 10 iterations
    assert calls[:3] == [(10, pytest.approx(1.0 - 0.05), False), (10, None, False), (10, None, True)]
    first = flight.resolves[0]
    assert first["iterations"] == 9 and first["released"] and first["retimed"] and not first["accepted"]
    # all from the plan's landing, each from the state predicted one interval (1 s) after the measurement
    assert left[:3] == pytest.approx([19.0, 19.0, 19.0], abs=1e-9)
    # the reserve stays released: every later re-plan tries the fixed t_f, then a free one, which after
    # a wholly failed re-plan starts from a landing retime_guess_s later
    assert calls[3:] == [(10, None, False), (10, None, True)] * (len(flight.resolves) - 1)
    later = small_case.guidance.retime_guess_s
    assert later == 5.0
    assert all(left[k + 1] == pytest.approx(left[k] + later, abs=1e-9) for k in range(3, len(left), 2))
    assert not any(r["accepted"] for r in flight.resolves)


def test_a_first_retiming_starts_a_share_of_the_time_left_later(small_case, monkeypatch):
    """With ``guidance.retime_guess_fraction`` a free landing time tried from a fixed-time plan starts from a landing
    that share of the time left later, even in the re-plan's first failure; after a wholly failed re-plan the
    longer of it and ``retime_guess_s``."""
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    left, ts = [], planner.problem.scales.time_s
    every_attempt_fails(monkeypatch, lambda nlp, guess, kwargs: left.append((nlp.free_time, guess.final_time * ts)))
    g = dataclasses.replace(small_case.guidance, max_iterations=10, retime_guess_fraction=0.5)
    monkeypatch.setattr(planner, "guidance", g)
    fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.0)
    pairs = list(zip(left[::2], left[1::2], strict=False))  # (fixed, free) per re-plan, each from the plan's landing
    assert all(not fixed and free for (fixed, _), (free, _) in pairs) and len(pairs) > 3
    (_, first_left), (_, first_free) = pairs[0]
    assert first_left == pytest.approx(19.0, abs=1e-9)  # the state predicted 1 s on, the landing at 20 s
    assert first_free == pytest.approx(19.0 + 0.5 * 19.0, abs=1e-9)  # not yet failed: the share alone
    for (_, fixed_left), (_, free_left) in pairs[1:]:
        assert free_left == pytest.approx(fixed_left + max(5.0, 0.5 * fixed_left), abs=1e-9)
    assert any(0.5 * fixed < 5.0 for (_, fixed), _ in pairs[1:])  # late on, retime_guess_s is the longer


def test_a_retiming_from_a_free_time_plan_starts_only_retime_guess_s_later(small_case, monkeypatch):
    """Once a free landing time was flown, the share of the time left is not added again: a re-plan after a wholly
    failed one starts its free-time attempt from a landing ``retime_guess_s`` later than the plan's, as before."""
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    left, ts, real, accepted = [], planner.problem.scales.time_s, FlipNlp.solve, []

    def first_free_time_only(self, guess, **kwargs):  # the first converged free-time attempt is flown, no other
        left.append((self.free_time, guess.final_time * ts))
        result = real(self, guess, **kwargs)
        if self.free_time and result.converged and not accepted:
            accepted.append(len(left))
            return result
        result.status, result.iterations = "Infeasible_Problem_Detected", 3
        return result

    monkeypatch.setattr(FlipNlp, "solve", first_free_time_only)
    g = dataclasses.replace(small_case.guidance, max_iterations=30, retime_guess_fraction=1.0)
    monkeypatch.setattr(planner, "guidance", g)
    fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.0)
    assert accepted, "no free-time attempt converged"
    after = left[accepted[0] :]  # (free, fixed) per re-plan from the free-time plan
    pairs = list(zip(after[::2], after[1::2], strict=False))
    assert len(pairs) >= 3 and all(free and not fixed for (free, _), (fixed, _) in pairs)
    (_, free_left), (_, fixed_left) = pairs[0]
    assert free_left == pytest.approx(fixed_left, abs=1e-9)  # not yet failed: from the plan's own landing
    for (_, free_left), (_, fixed_left) in pairs[1:]:
        assert free_left == pytest.approx(fixed_left + 5.0, abs=1e-9)
    assert any(1.0 * fixed > 5.0 for _, (_, fixed) in pairs[1:])  # where the share would be the longer


def test_ptrs_retiming_after_a_failed_replan_may_run_longer(small_case, monkeypatch):
    """With PTR every attempt runs ``ptr_iterations`` subproblems, but the free landing time tried after a re-plan
    that failed may go on to ``ptr_max_iterations`` while its iterate cannot be flown."""
    from flipnlp.studies.closed_loop import guidance
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    case = with_settings(small_case, ["guidance.solver=ptr", "guidance.ptr_iterations=2",
                                      "guidance.ptr_max_iterations=5"])  # fmt: skip
    plan, planner = nominal_plan(case)
    calls, original = [], guidance.solve_ptr

    def failing(nlp, guess, problem, settings, **options):
        calls.append((settings.max_iterations, options["feasible_after"], nlp.free_time))
        result = original(nlp, guess, problem, dataclasses.replace(settings, max_iterations=1), **options)
        result.status, result.feasible = "Max_Iterations", False
        return result

    monkeypatch.setattr(guidance, "solve_ptr", failing)
    monkeypatch.setattr(planner, "guidance", case.guidance)
    flight = fly_closed_loop(Truth(case, zero_draw(case)), planner, plan, estimate=False, reserve=0.0)
    # the first re-plan, none failed before it: the fixed t_f, then a free one, two subproblems each
    assert calls[:2] == [(2, 2, False), (2, 2, True)]
    # after it failed: the fixed t_f with two, the free t_f with up to five
    assert calls[2:] == [(2, 2, False), (5, 2, True)] * (len(flight.resolves) - 1)
    assert len(flight.resolves) > 3 and not any(r["accepted"] for r in flight.resolves)


def test_a_reserve_that_fails_is_halved_before_its_release(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    caps = []
    every_attempt_fails(monkeypatch, lambda nlp, guess, kwargs: caps.append(kwargs["throttle_cap"]))
    halving = dataclasses.replace(small_case.guidance, max_iterations=10, reserve_halvings=2)
    monkeypatch.setattr(planner, "guidance", halving)
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.08)
    # each re-plan: with the reserve (if any), without it at the fixed t_f, then free; the reserve 8 %, 4 %, 2 %
    firsts = [caps[0], caps[3], caps[6]]
    assert firsts == [pytest.approx(0.92, abs=1e-12), pytest.approx(0.96, abs=1e-12), pytest.approx(0.98, abs=1e-12)]
    assert caps[9:] == [None] * (len(caps) - 9) and len(flight.resolves) > 4  # then released for good
    assert all(r["released"] for r in flight.resolves[:3]) and not flight.resolves[3]["released"]


def test_the_reserve_attempt_may_spend_its_share_of_an_interval(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    real, calls = FlipNlp.solve, []

    def failing(self, guess, **kwargs):
        calls.append((kwargs["max_iter"], kwargs["throttle_cap"] is not None, self.free_time))
        result = real(self, guess, **kwargs)
        result.status = "Infeasible_Problem_Detected"
        return result

    monkeypatch.setattr(FlipNlp, "solve", failing)
    for share, limit in ((1.0, 4), (0.5, 2)):  # 4 iterations per 1 s interval
        calls.clear()
        slow = dataclasses.replace(small_case.guidance, max_iterations=10, solver_iterations_per_s=4.0,
                                   reserve_attempt_intervals=share)  # fmt: skip
        monkeypatch.setattr(planner, "guidance", slow)
        fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.05)
        assert calls[:3] == [(limit, True, False), (10, False, False), (10, False, True)]


def test_a_replans_attempts_share_its_budget(small_case, monkeypatch):
    """With ``replan_budget_intervals`` the attempts of one re-plan together spend at most that many intervals'
    iterations: the last one is cut short, the rest are not tried, and no re-plan is late."""
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    real, calls = FlipNlp.solve, []

    def spends_its_limit(self, guess, **kwargs):
        calls.append((kwargs["max_iter"], kwargs["throttle_cap"] is not None, self.free_time))
        result = real(self, guess, **kwargs)
        result.status, result.iterations = "Maximum_Iterations_Exceeded", kwargs["max_iter"]
        return result

    monkeypatch.setattr(FlipNlp, "solve", spends_its_limit)
    # 20 iterations per 1 s interval, 8 per attempt
    budget = dataclasses.replace(small_case.guidance, max_iterations=8, solver_iterations_per_s=20.0,
                                 reserve_halvings=0, replan_budget_intervals=1)  # fmt: skip
    monkeypatch.setattr(planner, "guidance", budget)
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.05)
    # the first re-plan: the reserve's 8, the fixed t_f's 8, the free t_f's last 4 of the 20
    assert calls[:3] == [(8, True, False), (8, False, False), (4, False, True)]
    # the next (the reserve released): the fixed t_f's 8, the free t_f's 8; none is late
    assert calls[3:5] == [(8, False, False), (8, False, True)]
    assert [r["iterations"] for r in flight.resolves[:2]] == [20, 16]
    # the charged time: the iterations at the solver's 20 per second
    assert [r["charged_s"] for r in flight.resolves[:2]] == pytest.approx([1.0, 0.8], abs=1e-12)
    assert len(flight.resolves) > 3 and not any(r["late"] for r in flight.resolves)
    # without the budget the same first re-plan spends 24 iterations, two intervals: late
    calls.clear()
    monkeypatch.setattr(planner, "guidance", dataclasses.replace(budget, replan_budget_intervals=0))
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.05)
    assert calls[:3] == [(8, True, False), (8, False, False), (8, False, True)]
    first = flight.resolves[0]
    assert first["iterations"] == 24 and first["late"] and first["charged_s"] == pytest.approx(1.2, abs=1e-12)


def test_after_a_free_time_plan_the_next_replan_tries_the_free_time_first(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    real, calls = FlipNlp.solve, []

    def fixed_time_fails(self, *args, **kwargs):
        calls.append(self.free_time)
        result = real(self, *args, **kwargs)
        if not self.free_time:
            result.status = "Infeasible_Problem_Detected"
        return result

    monkeypatch.setattr(FlipNlp, "solve", fixed_time_fails)
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.0)
    assert calls[:2] == [False, True]  # the first re-plan: fixed t_f fails, the free one is flown
    # then the free t_f first, and it converges; the last re-plan (3 s before the landing, 1 s of it latency)
    # reaches Ipopt's iteration limit on the free t_f (measured), and its fixed-time retry is made to fail
    n = len(flight.resolves)
    assert calls[2 : n + 1] == [True] * (n - 1)
    assert all(r["accepted"] and r["retimed"] for r in flight.resolves[:-1])


def test_a_late_resolve_keeps_the_previous_plan_until_its_result_arrives(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan
    from flipnlp.studies.closed_loop.study import method_row, touchdown

    plan, planner = nominal_plan(small_case)
    real, calls = FlipNlp.solve, []

    def slow(self, guess, **kwargs):  # every re-solve converges, after 10 iterations
        calls.append(len(calls) + 1)
        result = real(self, guess, **kwargs)
        result.iterations = 10
        result.controls = result.controls.copy()
        result.controls[1] = 1e-3 * calls[-1]  # marks this plan's gimbal [rad]
        return result

    monkeypatch.setattr(FlipNlp, "solve", slow)
    # 4 iterations per second with a re-plan every second: a 10-iteration re-solve needs 3 intervals, so its
    # plan is applied 3 s after its measurement (1 s of latency at least, 2 s more of computing)
    assert small_case.guidance.replan_every_s == 1.0
    monkeypatch.setattr(planner, "guidance", dataclasses.replace(small_case.guidance, solver_iterations_per_s=4.0))
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.0)
    starts = [r["t_s"] for r in flight.resolves]
    # the solver is busy for two more intervals (the marked plans, one constant gimbal each, fly the vehicle off
    # its optimum: from the third re-plan on, no attempt converges, so only the first two are compared)
    assert starts[:3] == pytest.approx([0.0, 3.0, 6.0])
    assert [r["latency_s"] for r in flight.resolves[:2]] == pytest.approx([3.0, 3.0])
    assert all(r["accepted"] and r["late"] for r in flight.resolves[:2])  # late, not failed: flown when it arrives
    spec = RunSpec(0, small_case, zero_draw(small_case))
    row = method_row(spec, flight, touchdown(Truth(small_case, spec.draw), flight, small_case))
    assert row["late_replans"] == len(flight.resolves) and row["replans"] == len(flight.resolves)
    segments = flight.segments
    for t0, gimbal_deg in zip(segments["t_start_s"], segments["gimbal_cmd_deg"], strict=True):
        if t0 < 3.0 - 1e-9:  # the nominal plan until the first result arrives at 3 s ...
            assert gimbal_deg == pytest.approx(math.degrees(plan.command(t0 + 1e-6)[1]))
        elif t0 < 9.0 - 1e-9:  # ... then the plan of the re-solve that started three intervals earlier
            assert gimbal_deg == pytest.approx(math.degrees(1e-3 * (int(t0 // 3.0))))


def test_a_plan_arriving_in_the_fly_out_is_not_flown(calm, small_case):
    """No re-solve starts in the fly-out (the last ``guidance.flyout_s``), and the plan of the one still
    computing when it began is not flown: the plan flying then is flown out to the end (docs/model.md)."""
    g, flight = small_case.guidance, calm[1]["closed_loop"]
    flown_last, dropped = flight.plans[-2:]
    assert flight.resolves[-1]["accepted"] and not flight.resolves[-1]["late"]
    assert dropped.start_s == pytest.approx(flight.resolves[-1]["t_s"] + g.latency_intervals * g.replan_every_s)
    assert dropped.end_s - dropped.start_s < g.flyout_s  # it arrived inside the fly-out
    starts = np.asarray(flight.segments["t_start_s"])
    after = np.flatnonzero(starts > flown_last.start_s - 1e-9)
    assert after.size and starts[after[0]] == pytest.approx(flown_last.start_s)
    throttles = np.asarray(flight.segments["throttle"])[after]
    gimbals = np.asarray(flight.segments["gimbal_cmd_deg"])[after]
    sent = np.array([flown_last.command(t + 1e-6) for t in starts[after]])
    # the same function of time, to the last bit: the plan that was flying when the fly-out began ...
    np.testing.assert_array_equal(throttles, sent[:, 0])
    # ... its gimbal sent less the trim's offset, which in a calm truth is its servo model's error alone (5e-8°)
    np.testing.assert_allclose(gimbals, np.degrees(sent[:, 1]), rtol=0, atol=1e-6)
    # ... not the dropped one, which differs (a re-solve a second later; the calm truth is not the RK4 model)
    late = starts[after] > dropped.start_s - 1e-9
    other = np.array([dropped.command(t + 1e-6)[0] for t in starts[after][late]])
    assert np.max(np.abs(other - throttles[late])) > 1e-3


def test_with_latency_a_plan_from_the_predicted_state_lands_where_one_from_the_measured_state_misses(small_case):
    """One interval (1 s here) from measurement to command: a plan solved from the stale measured state is a
    second behind the vehicle; predicted to its application time it lands (a fixed full-size draw)."""
    from flipnlp.studies.closed_loop.study import touchdown

    draw = draw_disturbances(small_case, np.random.default_rng(5))
    blind = with_settings(small_case, ["guidance.predict=false"])
    landings = {}
    for name, case in (("predicted", small_case), ("blind", blind)):
        flights = fly_methods(RunSpec(0, case, draw, methods=("closed_loop",)))
        landings[name] = touchdown(flights["truth"], flights["closed_loop"], case)
        assert all(r["latency_s"] >= 1.0 for r in flights["closed_loop"].resolves)
    assert landings["predicted"]["landed"], landings["predicted"]
    # measured 99 m and 75 m/s: each plan's first second of commands is flown a second late
    assert not landings["blind"]["landed"] and landings["blind"]["velocity_mps"] > 10.0


def test_with_zero_latency_the_first_plan_is_the_nominal_optimum_flown_from_the_start(small_case):
    """The ablation: a plan flown from the instant of its measurement. Calm and without a reserve, the first
    re-solve is the open-loop optimum from itself: Ipopt stops within its KKT tolerance (1e-8), where the
    smoothness term lets the throttle move by ~1e-5 at a flat objective."""
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    instant = with_settings(small_case, ["guidance.latency_intervals=0"])
    nominal, planner = nominal_plan(instant)
    flight = fly_closed_loop(Truth(instant, zero_draw(instant)), planner, nominal, estimate=False, reserve=0.0,
                             record_plans=True)  # fmt: skip
    first = flight.plans[0]
    assert first.start_s == 0.0 and flight.resolves[0]["latency_s"] == 0.0
    # measured 1.5e-4 and 3.3e-5: the sink bound, active near the pad, flattens the objective further
    np.testing.assert_allclose(first.controls, nominal.controls, atol=2e-4)
    np.testing.assert_allclose(first.states, nominal.states, atol=5e-5)


def test_multipliers_move_between_the_fixed_and_free_time_nlps(small_case):
    from flipnlp.solvers.nlp import Guess, shared_nlp
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    problem = planner.problem  # the plan's own (the planner's objective: its throttle effort)
    fixed, free = shared_nlp(problem), shared_nlp(problem, free_time=True)
    lam = plan.multipliers
    lifted = free.fitted_multipliers(lam)
    assert lifted["lam_x"].size == lam["lam_x"].size + 1 and lifted["lam_x"][-1] == 0.0  # t_f's bound: inactive
    np.testing.assert_array_equal(fixed.fitted_multipliers(lifted)["lam_x"], lam["lam_x"])
    np.testing.assert_array_equal(lifted["lam_g"], lam["lam_g"])
    guess = Guess(plan.states, plan.controls, problem.final_time, lifted)
    warm, cold = free.solve(guess, problem=problem), free.solve(problem=problem)
    assert warm.converged and warm.objective == pytest.approx(cold.objective, rel=1e-6)
    assert warm.iterations < cold.iterations


def test_landable_says_whether_any_guidance_could_land(small_case):
    from flipnlp.studies.closed_loop.nominal import nominal_plan
    from flipnlp.studies.closed_loop.oracle import landable

    plan, planner = nominal_plan(small_case)
    assert landable(Truth(small_case, zero_draw(small_case)), planner, plan) is True
    weak = dataclasses.replace(zero_draw(small_case), thrust_bias=-0.4)  # 40 % less thrust cannot stop the fall
    assert landable(Truth(small_case, weak), planner, plan) is False
    other = with_settings(small_case, ["disturbance.truth_aero=2"])
    assert landable(Truth(other, zero_draw(other)), planner, plan) is None  # the planner cannot model it


def test_ptr_replans_land_the_disturbed_run_and_are_charged_at_ptrs_speed(small_case, monkeypatch):
    """The disturbed run above, re-planned by PTR (three subproblems per attempt, the guidance's trust-region
    weight): it lands, flying plans that met the dynamics without converging; at a slow PTR speed the same
    iterations make re-solves late."""
    from flipnlp.studies.closed_loop import guidance
    from flipnlp.studies.closed_loop.study import touchdown

    case = with_settings(small_case, ["guidance.solver=ptr"])
    weights = []

    def solve_ptr(nlp, guess, problem, settings, **options):
        weights.append((settings.trust_region_weight, settings.max_iterations, options["feasible_after"]))
        return original(nlp, guess, problem, settings, **options)

    original = guidance.solve_ptr
    monkeypatch.setattr(guidance, "solve_ptr", solve_ptr)
    draw = dataclasses.replace(zero_draw(case), thrust_bias=-0.03, wind_mps=4.0)
    flights = fly_methods(RunSpec(0, case, draw, methods=("closed_loop",)))
    own = case.guidance.ptr_trust_region_weight
    g = case.guidance
    assert set(weights) == {(own, g.ptr_iterations, g.ptr_iterations)} and case.ptr.trust_region_weight != own
    flight = flights["closed_loop"]
    assert touchdown(flights["truth"], flight, case)["landed"]
    accepted = [r for r in flight.resolves if r["accepted"]]
    assert len(accepted) >= 0.8 * len(flight.resolves)  # all 19 here (solver rounding may cost one or two)
    assert all(r["iterations"] <= 4 * 3 for r in flight.resolves)  # at most four attempts of at most 3 each
    assert {r["status"] for r in accepted} <= {"Converged", "Feasible"}  # flown when feasible, converged or not
    assert not any(r["late"] for r in flight.resolves)  # 3 subproblems at 50/s fit a 1 s re-plan interval
    slow = with_settings(case, ["guidance.ptr_iterations_per_s=2"])  # 2 per second: 3 need two intervals
    late = fly_methods(RunSpec(0, slow, draw, methods=("closed_loop",)))["closed_loop"]
    assert all(r["late"] == (r["iterations"] > 2) for r in late.resolves) and any(r["late"] for r in late.resolves)


def test_a_ptr_flight_depends_on_its_draw_not_on_the_flights_its_process_flew_before(small_case):
    """PIQP keeps state from one solve to the next (its regularisation) and a flight's re-plans share one solver;
    each flight sets it up afresh, so a run flown after another draw's is the same to the last bit as flown
    first (it was not: held-out seed 2000's run 1 of case 2 landed at 26.2 s in its study, 22.4 s alone)."""
    case = with_settings(small_case, ["guidance.solver=ptr", "ptr.subproblem_solver=piqp"])
    draw = dataclasses.replace(zero_draw(case), thrust_bias=-0.03, wind_mps=4.0)
    other = dataclasses.replace(zero_draw(case), thrust_bias=0.03, wind_mps=-4.0, aero_factor=0.1)
    first = fly_methods(RunSpec(0, case, draw, methods=("closed_loop",)))["closed_loop"]
    fly_methods(RunSpec(1, case, other, methods=("closed_loop",)))
    again = fly_methods(RunSpec(0, case, draw, methods=("closed_loop",)))["closed_loop"]
    assert [r["iterations"] for r in again.resolves] == [r["iterations"] for r in first.resolves]
    np.testing.assert_array_equal(np.array(again.states), np.array(first.states))


def test_replans_near_the_landing_take_the_final_trust_region_weight(small_case, monkeypatch):
    """With ``ptr_final_s = 8``: every PTR re-plan whose landing is less than 8 s away (its problem's time left)
    runs with ``ptr_final_trust_region_weight`` (0.3), every other with ``ptr_trust_region_weight``; both
    kinds occur in the small case's 1 s re-plans."""
    from flipnlp.studies.closed_loop import guidance

    settings = ["guidance.solver=ptr", "guidance.ptr_final_s=8", "guidance.ptr_final_trust_region_weight=0.3"]
    case = with_settings(small_case, settings)
    seen = []

    def solve_ptr(nlp, guess, problem, settings, **options):
        seen.append((problem.final_time * problem.scales.time_s, settings.trust_region_weight))
        return original(nlp, guess, problem, settings, **options)

    original = guidance.solve_ptr
    monkeypatch.setattr(guidance, "solve_ptr", solve_ptr)
    fly_methods(RunSpec(0, case, zero_draw(case), methods=("closed_loop",)))
    near = {weight for left_s, weight in seen if left_s < 8.0 - 1e-9}
    far = {weight for left_s, weight in seen if left_s >= 8.0 + 1e-9}
    assert near == {0.3} and far == {case.guidance.ptr_trust_region_weight} != {0.3}


def test_the_oracle_asks_ipopt_whoever_replans(small_case):
    from flipnlp.studies.closed_loop.nominal import nominal_plan
    from flipnlp.studies.closed_loop.oracle import landable

    case = with_settings(small_case, ["guidance.solver=ptr"])
    plan, planner = nominal_plan(case)
    weak = dataclasses.replace(zero_draw(case), thrust_bias=-0.4)
    assert landable(Truth(case, zero_draw(case)), planner, plan) is True
    assert landable(Truth(case, weak), planner, plan) is False


def test_landable_tries_the_fixed_time_then_free_times_from_later_landings(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.guidance import Planner
    from flipnlp.studies.closed_loop.nominal import nominal_plan
    from flipnlp.studies.closed_loop.oracle import ORACLE_ITERATIONS, landable

    plan, planner = nominal_plan(small_case)
    starts = []

    def never(self, attempt):
        starts.append((attempt.free_time, attempt.landing_s, attempt.max_iter))
        return None, "Infeasible_Problem_Detected", attempt.max_iter

    monkeypatch.setattr(Planner, "solve", never)
    assert landable(Truth(small_case, zero_draw(small_case)), planner, plan) is False
    n = ORACLE_ITERATIONS
    assert starts == [(False, 20.0, n), (True, 20.0, n), (True, 25.0, n), (True, 30.0, n)]


def test_saved_run_reflies_from_the_file_alone(small_case, tmp_path):
    spec = RunSpec(0, small_case, mild_draw(small_case), save_dir=str(tmp_path), methods=QUICK)
    rows = fly_run(spec)
    doc = json.loads((tmp_path / "0000.json").read_text())
    assert doc["format"] == "flipnlp-closed-loop-run" and len(doc["draw"]["gust_mps"]) > 100
    assert set(doc["methods"]) == set(QUICK)
    for method, row in zip(QUICK, rows, strict=True):
        record = {**doc["methods"][method], "truth_case_toml": doc["truth_case_toml"], "draw": doc["draw"]}
        states = refly(record)
        saved = np.array([doc["methods"][method]["states"][k] for k in ("x", "y", "theta", "vx", "vy")])
        np.testing.assert_allclose(states[:5], saved, rtol=1e-9, atol=1e-9)  # same integrator, same segments
        assert doc["methods"][method]["touchdown"]["position_m"] == pytest.approx(row["position_m"], abs=1e-12)


def test_resume_keeps_complete_runs_and_reflies_cut_ones(small_case, tmp_path):
    specs = [RunSpec(i, small_case, zero_draw(small_case), methods=QUICK) for i in range(2)]
    specs = [dataclasses.replace(s, draw=dataclasses.replace(s.draw, nav_seed=s.index)) for s in specs]
    rows = run_batch(specs[:1], tmp_path, Batch(workers=1, progress=False))  # another batch: refused on resume
    with pytest.raises(InputError, match="another closed-loop batch"):
        run_batch(specs, tmp_path, Batch(workers=1, resume=True, progress=False))
    (tmp_path / "rows.jsonl").unlink()
    rows = run_batch(specs, tmp_path, Batch(workers=1, progress=False))
    path = tmp_path / "rows.jsonl"
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[: len(QUICK) + 1]) + '\n{"id": "0001/closed_lo')  # killed inside run 1
    with pytest.raises(InputError, match="`resume`"):
        run_batch(specs, tmp_path, Batch(workers=1, progress=False))
    again = run_batch(specs, tmp_path, Batch(workers=1, resume=True, progress=False))
    ids = [r["id"] for r in read_rows(path)]
    assert sorted(ids) == sorted(r["id"] for r in rows) and len(ids) == len(set(ids)) == 2 * len(QUICK)
    assert [r["id"] for r in again] == [r["id"] for r in rows]
    summary = summarize(again, small_case)
    assert set(summary) == set(QUICK)
    for method, s in summary.items():
        assert s["runs"] == 2 and s["landed"] == 2 and s["landing_rate"] == 1.0
        assert set(s["position_m"]) == {"p50", "p95", "max"} and s["fuel_kg"]["p50"] > 8000
        if method in REPLANNING:
            assert s["replan_interval_s"] == 1.0 and s["failed_resolves"] == s["late_resolves"] == 0
            assert 0 < s["resolve_time_s"]["p50"] <= s["resolve_time_s"]["p95"] <= s["resolve_time_s"]["max"]


@pytest.mark.parametrize(
    ("setting", "fragment"),
    [
        ("disturbance.thrust_bias=-0.03", "disturbance.thrust_bias: must be >= 0"),
        ("disturbance.wind_mps=nan", "disturbance.wind_mps: must be finite"),
        ("disturbance.imu_velocity_random_walk=-1", "disturbance.imu_velocity_random_walk: must be >= 0"),
        ("guidance.estimation_imu=1", "guidance.estimation_imu: expected true or false"),
        ("disturbance.gusty=1", "disturbance.gusty: unknown key"),
        ("guidance.estimate=3", "guidance.estimate: expected true or false"),
        ("guidance.thrust_reserve=0.9", "guidance.thrust_reserve"),
        ("guidance.reserve_halvings=1.5", "guidance.reserve_halvings: expected an integer, got 1.5"),
        ("guidance.reserve_halvings=-1", "guidance.reserve_halvings: must be >= 0"),
        ("guidance.replan_budget_intervals=-1", "guidance.replan_budget_intervals: must be >= 0"),
        ("guidance.reserve_attempt_intervals=0", "guidance.reserve_attempt_intervals: must be > 0, got 0"),
        ("guidance.retime_guess_s=-1", "guidance.retime_guess_s: must be >= 0"),
        ("guidance.retime_guess_fraction=-1", "guidance.retime_guess_fraction: must be >= 0"),
        ("guidance.approach_floor_mps=0.5", "guidance.approach_floor_s: must be > 0 when guidance.approach_floor_mps"),
        ("guidance.solver_iterations_per_s=-5", "guidance.solver_iterations_per_s: must be >= 0"),
        ("guidance.alternative_sigmas=-1", "guidance.alternative_sigmas: must be >= 0"),
        ("vehicle.isp_s=300", "--set vehicle.isp_s: only disturbance, truth, guidance, touchdown"),
        ("guidance.solver=snopt", "guidance.solver: expected one of ipopt, ptr, got 'snopt'"),
        ("guidance.ptr_iterations=0", "guidance.ptr_iterations: must be >= 1, got 0"),
        ("guidance.ptr_max_iterations=2", "guidance.ptr_max_iterations: must be >= guidance.ptr_iterations (3), got 2"),
        ("guidance.ptr_trust_region_weight=0", "guidance.ptr_trust_region_weight: must be > 0, got 0"),
        ("guidance.ptr_final_trust_region_weight=0", "guidance.ptr_final_trust_region_weight: must be > 0, got 0"),
        ("guidance.ptr_final_s=-1", "guidance.ptr_final_s: must be >= 0"),
        ("touchdown.position_m=0", "touchdown.position_m: must be > 0"),
        ("guidance.final_box_fraction=0", "guidance.final_box_fraction: must be in (0, 1], got 0"),
        ("guidance.final_box_s=-1", "guidance.final_box_s: must be >= 0"),
    ],
)
def test_bad_closed_loop_settings_get_one_line_and_exit_2(setting, fragment, tmp_path):
    result = run_cli("closed-loop", "--runs", "1", "--set", setting, "--out", str(tmp_path / "x"))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], result.stderr
    assert not (tmp_path / "x").exists()


def test_a_nominal_optimum_that_does_not_verify_stops_the_study_in_one_line(tmp_path):
    result = run_cli("closed-loop", "--nodes", "30", "--no-compile", "--runs", "1", "--out", str(tmp_path / "x"))
    assert result.returncode == 1, result.stderr  # K = 30 with two RK4 substeps misses the pad by ~13 m
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "nominal optimum did not verify" in lines[0], result.stderr


@pytest.mark.parametrize("seed", ["7", "1000", "424242"])
def test_a_study_on_a_tuning_seed_is_refused_without_its_label(seed, tmp_path):
    result = run_cli("closed-loop", "--runs", "1", "--seed", seed, "--out", str(tmp_path / "x"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert f"--seed: {seed} is a tuning seed" in result.stderr and not (tmp_path / "x").exists()


def test_a_bad_disturbance_table_in_a_case_file_is_refused(tmp_path):
    from helpers import case1_table, write_case

    table = case1_table()
    table["disturbance"]["gust_time_constant_s"] = 0.0
    result = run_cli("closed-loop", "--case", str(write_case(tmp_path, table)), "--out", str(tmp_path / "x"))
    assert result.returncode == 2 and "disturbance.gust_time_constant_s: must be > 0" in result.stderr


def test_closed_loop_cli_writes_rows_summary_figures_and_runs(tmp_path):
    out = tmp_path / "cl"
    args = ["closed-loop", "--case", str(small_case_file(tmp_path)), "--runs", "2", "--seed", "5", "--tuning"]
    args += ["--workers", "1", "--set", "disturbance.thrust_bias=0", "--set", "disturbance.aero_factor=0.05"]
    args += ["--no-compile"]
    result = run_cli(*args, "--no-progress", "--save-runs", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "closed_loop_naive" in result.stdout and "re-solve" in result.stdout
    rows = read_rows(out / "rows.jsonl")
    assert len(rows) == 2 * len(METHODS) and {r["method"] for r in rows} == set(METHODS)
    assert all(r["thrust_bias"] == 0.0 and abs(r["aero_factor"]) <= 0.05 for r in rows)
    document = json.loads((out / "summary.json").read_text())
    assert document["tuning"] is True and "TUNING seed 5" in result.stdout  # labelled wherever it is reported
    assert "perfect navigation, the planner’s physics" in " ".join(result.stdout.split())  # helpers' ablations
    summary = document["summary"]
    assert summary["closed_loop"]["runs"] == 2
    assert all(r["landable"] for r in rows) and summary["closed_loop"]["landable"] == 2  # mild draws: landable
    assert summary["closed_loop"]["landed_landable"] == summary["closed_loop"]["landed"]
    for name in ("closed_loop.png", "closed_loop_run.png", "runs/0000.json", "runs/0001.json"):
        assert (out / name).stat().st_size > 1000, name


def test_closed_loop_figures_draw_every_row(small_case, calm):
    import matplotlib

    matplotlib.use("Agg")
    from flipnlp.plots.closed_loop import figure_closed_loop, figure_closed_loop_run

    spec, flights = calm
    once = fly_run(spec)
    rows = [dict(r, run=i) for i in range(3) for r in once]
    fig = figure_closed_loop(rows, small_case)
    gids = [c.get_gid() or "" for ax in fig.axes for c in ax.collections]
    scatters = [c for ax in fig.axes for c in ax.collections if (c.get_gid() or "").startswith("touchdown-")]
    points = {c.get_gid(): len(c.get_offsets()) for c in scatters}
    assert points == {f"touchdown-{m}": 3 for m in METHODS}
    rates = {line.get_gid() for ax in fig.axes for line in ax.lines}
    assert {f"rate-{k}-closed_loop" for k in ("thrust_bias", "aero_factor", "wind_mps")} <= rates
    assert {f"interval-{k}-closed_loop" for k in ("thrust_bias", "aero_factor", "wind_mps")} <= set(gids)
    still = figure_closed_loop(rows, with_settings(small_case, ["disturbance.wind_mps=0"]))
    rates = {line.get_gid() for ax in still.axes for line in ax.lines}  # a spread of 0 draws no panel
    assert len(still.axes) == 5 and not any((gid or "").startswith("rate-wind_mps") for gid in rates)
    planes = {line.get_gid() for ax in fig.axes[1:3] for line in ax.lines}  # the full guidance's two planes
    assert {"ellipse-touchdown_x_m", "ellipse-touchdown_vx_mps"} <= planes
    fig = figure_closed_loop_run(flights, small_case)
    plans = [line for line in fig.axes[0].lines if (line.get_gid() or "").startswith("plan-")]
    assert len(plans) == len(flights["closed_loop"].plans) >= 10
    flown = next(line for line in fig.axes[0].lines if line.get_gid() == "flown-closed_loop")
    assert flown.get_ydata()[-1] == pytest.approx(0.0, abs=1.0)  # ends on the pad (heights above it)


def test_only_runs_reflies_a_studys_misses_to_the_same_rows(small_case, tmp_path):
    batch = Batch(workers=1, progress=False)
    full = run_study(small_case, 3, 11, tmp_path / "all", methods=("open_loop",), batch=batch)
    missed = full.summary["open_loop"]["missed_runs"]
    assert missed == [r["run"] for r in full.rows if not r["landed"]] and missed  # full-size draws: playback misses
    again = run_study(small_case, 3, 11, tmp_path / "again", methods=("open_loop",), batch=batch, only=(missed[-1],))
    assert [s.index for s in again.specs] == [missed[-1]] and again.summary["open_loop"]["missed_runs"] == [missed[-1]]
    assert again.rows == [r for r in full.rows if r["run"] == missed[-1]]  # playback: deterministic, field for field
    with pytest.raises(InputError, match=r"`only`: run indices must be in 0\.\.2, got 3"):
        run_study(small_case, 3, 11, tmp_path / "x", methods=("open_loop",), batch=batch, only=(3,))


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        (["--runs", "2", "--only-runs", "2"], "--only-runs: run indices must be in 0..1, got 2"),
        (["--only-runs", "0", "--target-rate", "0.9"], "--only-runs: re-flies runs of a fixed-size study"),
        (["--runs", "3", "--only-runs", "1,2", "--show-run", "0"], "--show-run: must be one of the runs flown (1,2)"),
        (["--runs", "3", "--show-run", "3"], "--show-run: must be one of the runs flown (0-2), got 3"),
    ],
)
def test_bad_run_selections_get_one_line_and_exit_2(flags, fragment, tmp_path):
    result = run_cli("closed-loop", *flags, "--out", str(tmp_path / "x"))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], result.stderr
    assert not (tmp_path / "x").exists()


def test_the_final_replans_aim_inside_the_envelopes_box_in_one_attempt(small_case, monkeypatch):
    from flipnlp.studies.closed_loop.nominal import nominal_plan

    plan, planner = nominal_plan(small_case)
    real, calls = FlipNlp.solve, []
    ts = planner.problem.scales.time_s

    def recording(self, guess, **kwargs):
        calls.append((guess.final_time * ts, kwargs["terminal_box"], kwargs["throttle_cap"], self.free_time))
        return real(self, guess, **kwargs)

    monkeypatch.setattr(FlipNlp, "solve", recording)
    boxed = dataclasses.replace(small_case.guidance, final_box_s=3.5, final_box_fraction=0.5)
    monkeypatch.setattr(planner, "guidance", boxed)
    flight = fly_closed_loop(Truth(small_case, zero_draw(small_case)), planner, plan, estimate=False, reserve=0.05)
    late = [c for c in calls if c[0] < 3.5]
    assert late and all(c[1] is not None and c[2] is None and not c[3] for c in late)  # box, no reserve, fixed t_f
    assert all(c[1] is None for c in calls if c[0] > 3.5)
    assert [r["boxed"] for r in flight.resolves] == [left < 3.5 for left, *_ in calls]  # one attempt each: all converge
    box = late[0][1] * planner.problem.scales.state_si[:6]  # SI: half the envelope, the height on the pad
    td = small_case.touchdown
    each = 0.5 * td.velocity_mps / math.sqrt(2)
    angles = np.radians([0.5 * td.pitch_deg, 0.5 * td.pitch_rate_degps])
    expected = [0.5 * td.position_m, 0.0, angles[0], each, each, angles[1]]
    np.testing.assert_allclose(box, expected, rtol=1e-12, atol=1e-15)


def test_the_final_box_needs_ipopt_in_flight(small_case):
    with pytest.raises(InputError, match=r"guidance\.final_box_s: needs guidance\.solver"):
        with_settings(small_case, ["guidance.final_box_s=1", "guidance.solver=ptr"])
