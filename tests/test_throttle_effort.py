"""The closed-loop planner's throttle effort (``problem.throttle_effort``, ``guidance.throttle_effort_weight``):
the term by hand, its convexity with a free landing time (PTR's QP; the block Hessian: tests/test_hessian.py),
and what it does to an optimum: the burn is spread, starting sooner and sitting at the cap for less time, for a
little fuel."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from flipnlp import FlipNlp
from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.problem import objective, parameter_vector
from flipnlp.studies.closed_loop.nominal import planner_problem

from helpers import small_problem

EFFORT = 0.05  # non-dimensional: of the order of case 1's full-thrust fuel flow in J's units (0.3 x it: 0.077)


def test_the_effort_is_the_weighted_sum_of_squared_throttles_by_hand():
    problem = small_problem(nodes=10)
    rng = np.random.default_rng(3)
    controls = np.vstack([rng.uniform(0.25, 1.0, 10), rng.uniform(-0.1, 0.1, 10)])
    grid = np.array([0.05, 0.15] * 5)  # unequal shares: each interval weighs its own
    base = dataclasses.replace(problem, grid=grid)
    paying = dataclasses.replace(base, throttle_effort=EFFORT)
    by_hand = EFFORT * 2.5 * sum(g * u**2 for g, u in zip(grid, controls[0], strict=True))
    plain, effort = (objective(1.0, 0.9, controls, 2.5, p) for p in (base, paying))
    assert effort - plain == pytest.approx(by_hand, rel=1e-14)
    # an integral over time: the same shares over a longer t_f cost in proportion
    longer = objective(1.0, 0.9, controls, 4.0, paying) - objective(1.0, 0.9, controls, 4.0, base)
    assert longer == pytest.approx(by_hand * 4.0 / 2.5, rel=1e-14)


def symmetric(upper) -> np.ndarray:
    upper = np.array(ca.densify(upper))
    return upper + np.triu(upper, 1).T


@pytest.mark.parametrize("free_time", [False, True], ids=["fixed", "free"])
def test_ptrs_model_of_the_objective_stays_convex(free_time):
    """PTR's QP takes ``objective_hessian`` as its matrix: it must be positive semidefinite. With a free t_f
    the effort's ``u² t_f`` makes ∇²J indefinite; the model leaves out t_f's cross terms (with a fixed t_f it is
    ∇²J itself)."""
    problem = dataclasses.replace(small_problem(nodes=6), throttle_effort=EFFORT)
    nlp = FlipNlp(problem, free_time=free_time)
    rng = np.random.default_rng(5)
    w, p = 0.5 + 0.1 * rng.normal(size=nlp._nlp["x"].numel()), parameter_vector(problem)
    model = symmetric(nlp.objective_hessian(w, p))
    exact = symmetric(nlp.oracle("nlp_hess_l")(w, p, 1.0, np.zeros(nlp.constraint_rows)))  # ∇²J: zero multipliers
    curved = np.abs(np.diag(model)) > 0
    assert np.count_nonzero(curved) >= problem.nodes  # the throttles carry the effort's curvature
    scale = np.abs(exact).max()
    assert np.linalg.eigvalsh(model).min() >= -1e-12 * scale
    if free_time:
        assert np.linalg.eigvalsh(exact).min() < -1e-3 * scale  # u² t_f: the reason for the model
        kept = (model[:-1, :-1], exact[:-1, :-1])  # only t_f's cross terms differ
    else:
        kept = (model, exact)
    np.testing.assert_allclose(*kept, rtol=1e-14, atol=0)  # the SX VM against the block assembly: rounding only


def test_an_optimum_with_effort_burns_earlier_and_less_at_the_cap(small_case):
    """The planner's problem of the small test case (K = 30, t_f = 20 s) with a weight of 0.3 against none: the
    throttle rises sooner, sits at full throttle for fewer intervals (measured: 4 against 11), and the fuel rises
    by less than 2 % (measured: 0.7 %)."""
    results = {}
    for weight in (0.0, 0.3):
        case = with_settings(small_case, [f"guidance.throttle_effort_weight={weight}"])
        problem = planner_problem(case)
        result = FlipNlp(problem).solve(problem=problem)
        assert result.converged
        results[weight] = problem, result
    assert results[0.3][0].throttle_effort > 0 == results[0.0][0].throttle_effort
    kg = results[0.0][0].scales.mass_kg
    fuel = {w: (r.states[6, 0] - r.states[6, -1]) * kg for w, (_, r) in results.items()}
    assert fuel[0.0] < fuel[0.3] < 1.02 * fuel[0.0]
    at_cap = {w: int(np.sum(r.controls[0] > 0.99)) for w, (_, r) in results.items()}
    assert at_cap[0.3] < at_cap[0.0]
    # the burn is spread: it passes half throttle two intervals (1.3 s) sooner (measured: intervals 11 and 13)
    onset = {w: int(np.argmax(r.controls[0] > 0.5)) for w, (_, r) in results.items()}
    assert onset[0.3] <= onset[0.0] - 2


def test_a_negative_weight_is_refused(small_case):
    with pytest.raises(InputError, match=r"guidance\.throttle_effort_weight"):
        with_settings(small_case, ["guidance.throttle_effort_weight=-0.1"])
