"""The plans' throttle slew limit (``problem.throttle_rate_max``, ``guidance.throttle_rate_max_per_s``):
consecutive throttles of an optimum, the first interval's distance from the engine's throttle, and the same
derivatives from the blocks as from CasADi's generic ones."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from flipnlp import FlipNlp
from flipnlp.case import with_settings
from flipnlp.problem import parameter_vector
from flipnlp.studies.closed_loop.study import RunSpec, fly_methods
from flipnlp.studies.closed_loop.truth import zero_draw
from flipnlp.transcription.throttle_rate import first_throttle_bounds

from helpers import block_and_generic, small_problem

RATE_PER_S = 0.1  # on K = 20 (1 s intervals) case 1's fuel optimum steps its throttle by up to 0.35 per interval


def limited(problem):
    """``problem`` with the throttle slew limit :data:`RATE_PER_S` (non-dimensional in the problem)."""
    return dataclasses.replace(problem, throttle_rate_max=RATE_PER_S * problem.scales.time_s)


def steps_and_reach(problem, result) -> tuple[np.ndarray, np.ndarray]:
    """|Δu| of consecutive intervals and the limit between their midpoints (non-dimensional)."""
    dt = result.final_time * problem.grid
    return np.abs(np.diff(result.controls[0])), problem.throttle_rate_max * 0.5 * (dt[:-1] + dt[1:])


@pytest.mark.parametrize("free_time", [False, True], ids=["fixed", "free"])
def test_an_optimum_keeps_its_throttle_steps_within_the_slew_limit(free_time):
    problem = small_problem(nodes=20)
    free = FlipNlp(problem, free_time=free_time).solve()
    limited_problem = limited(problem)
    slow = FlipNlp(limited_problem, free_time=free_time).solve()
    assert free.converged and slow.converged
    steps, reach = steps_and_reach(limited_problem, free)
    assert np.max(steps - reach) > 0.1  # the fuel optimum switches faster than the limit: it binds
    steps, reach = steps_and_reach(limited_problem, slow)
    assert np.max(steps - reach) <= 1e-8  # Ipopt's constraint tolerance on linear rows
    assert np.min(reach - steps) < 1e-6  # and somewhere it is active
    # a limit costs fuel: the objective rises (fuel and the smoothness term; 1e-6 above Ipopt's tolerance)
    assert slow.objective > free.objective + 1e-6


def test_the_first_throttle_starts_within_reach_of_the_engines():
    problem = limited(small_problem(nodes=20))
    nlp = FlipNlp(problem)
    reach = problem.throttle_rate_max * 0.5 * problem.final_time * problem.grid[0]
    for now in (0.3, 0.9):
        result = nlp.solve(problem=problem, throttle_now=now)
        assert result.converged
        assert abs(result.controls[0, 0] - now) <= reach + 1e-8
    # a band outside the bounds collapses onto their nearest end, never an empty interval
    assert first_throttle_bounds(problem, 0.25, 0.95, 1.0 + 2 * reach) == (0.95, 0.95)
    assert first_throttle_bounds(problem, 0.25, 0.95, 0.6) == pytest.approx((0.6 - reach, 0.6 + reach), abs=1e-15)


def test_without_a_limit_the_nlp_and_its_bounds_are_unchanged():
    problem = small_problem(nodes=20)
    nlp = FlipNlp(problem)
    assert nlp.constraint_bounds == (0.0, 0.0)
    assert all(
        np.array_equal(a, b) for a, b in zip(nlp.bounds(problem), nlp.bounds(problem, throttle_now=0.3), strict=True)
    )


@pytest.mark.parametrize("free_time", [False, True], ids=["fixed", "free"])
def test_the_block_derivatives_carry_the_slew_rows(free_time):
    """The rows are linear (CasADi's Jacobian of the non-defect rows, no Hessian term): the same numbers as the
    generic derivatives of the whole graph."""
    rng = np.random.default_rng(7)
    for name, option in (("nlp_jac_g", "jac_g"), ("nlp_hess_l", "hess_lag")):
        problem, nlp, blocks, generic = block_and_generic(1, free_time, name, option, throttle_rate_max=0.01)
        assert nlp.constraint_rows == nlp.defect_rows + 8 + 6 + 2 * (problem.nodes - 1)  # x0, target, 2 per pair
        n, m = nlp._nlp["x"].numel(), nlp.constraint_rows
        w, p = 0.5 + 0.1 * rng.normal(size=n), parameter_vector(problem)
        args = (w, p) if name == "nlp_jac_g" else (w, p, 1.3, rng.normal(size=m))
        expected, got = (
            np.array(ca.densify(f(*args)[-1] if name == "nlp_jac_g" else f(*args))) for f in (generic, blocks)
        )
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


def test_in_flight_every_plan_starts_at_the_engines_throttle_and_keeps_the_slew(small_case):
    """A calm truth but for the engine's 0.2 s lag, the guidance with its engine model and a 0.2/s slew limit:
    each accepted plan's first throttle lies within the limit's reach of the throttle the engine model says the
    engine delivers when the plan starts, and its steps within the limit (Ipopt's tolerance)."""
    lag = ["truth.throttle_time_constant_s=0.2", "guidance.engine_time_constant_s=0.2"]
    case = with_settings(small_case, [*lag, "guidance.throttle_rate_max_per_s=0.2"])
    flight = fly_methods(RunSpec(0, case, zero_draw(case), methods=("closed_loop",)), record_plans=True)["closed_loop"]
    segments = flight.segments
    t0, t1, sent = (np.array(segments[k]) for k in ("t_start_s", "t_end_s", "throttle"))
    engine = [sent[0]]  # the engine model's delivered throttle at each segment's end (the first-order lag)
    for a, b, u in zip(t0, t1, sent, strict=True):
        engine.append(u + (engine[-1] - u) * math.exp(-(b - a) / 0.2))
    plans = flight.plans[1:]  # the first plan is solved at t = 0, before any command
    assert len(plans) > 5
    for plan in plans:
        dt = plan.duration_s / plan.controls.shape[1]
        i = int(np.searchsorted(t1, plan.start_s - 1e-9))  # the segment that ends where the plan starts
        reach = 0.2 * 0.5 * dt
        assert abs(plan.controls[0, 0] - engine[i + 1]) <= reach + 1e-6
        assert np.abs(np.diff(plan.controls[0])).max() <= 0.2 * dt + 1e-6
