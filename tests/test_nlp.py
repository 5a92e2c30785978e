"""Ipopt on both transcriptions: converges, verifies, and the two agree."""

import dataclasses

import numpy as np
import pytest

from flipnlp import FlipNlp, Guess, load_case, solve_ipopt, with_overrides
from flipnlp.problem import build_problem
from flipnlp.solvers.ipopt import solution_from_nlp

from helpers import small_problem

# The documented optima (docs/results.md, multiple shooting, K = 90, t_f = 20 s) [kg]. Tolerance 0.5 kg: the
# docs round to 0.1 kg, collocation's integration differs from the RK4 map by up to 0.13 kg (measured), and
# Ipopt's stopping tolerance moves the fuel by about 0.01 kg; a modelling regression moves it by kilograms.
OPTIMUM_FUEL_KG = {0.5: 10007.1, 1.0: 8573.8, 1.5: 7570.0}  # with the sink bound (docs/model.md)


@pytest.mark.parametrize("cd", [0.5, 1.0, 1.5])
def test_both_transcriptions_verify_and_agree(cd):
    problem = build_problem(with_overrides(load_case(1), drag_coefficient=cd))
    fuel = {}
    for transcription in ("multiple-shooting", "collocation"):
        solution, raw = solve_ipopt(problem, transcription)
        assert raw.status == "Solve_Succeeded"
        assert solution.success, solution.verification.failures
        v = solution.verification
        assert v.position_error_m < 0.5 and v.velocity_error_mps < 0.05
        assert v.max_bound_violation <= 1e-6
        fuel[transcription] = v.fuel_kg
    assert fuel["collocation"] == pytest.approx(fuel["multiple-shooting"], abs=0.5)
    assert fuel["multiple-shooting"] == pytest.approx(OPTIMUM_FUEL_KG[cd], abs=0.5)


def test_hard_constraints_hold_on_the_grid():
    problem = small_problem(1.0)
    _, raw = solve_ipopt(problem)
    lo, hi = problem.control_lower, problem.control_upper
    assert np.all(raw.controls >= lo[:, None] - 1e-6) and np.all(raw.controls <= hi[:, None] + 1e-6)
    assert np.all(raw.states[6] >= problem.mass_bounds[0] - 1e-6)
    np.testing.assert_allclose(raw.states[:, 0], problem.x0, atol=1e-12)
    np.testing.assert_allclose(raw.states[:6, -1], problem.target, atol=1e-7)
    assert np.all(raw.states[1] >= problem.height_min - 1e-6)


def test_more_drag_needs_less_fuel():
    fuels = [solve_ipopt(small_problem(cd))[0].verification.fuel_kg for cd in (0.5, 1.0, 1.5)]
    assert fuels[0] > fuels[1] > fuels[2]


def test_free_time_is_no_worse_than_fixed_time():
    problem = small_problem(1.0)
    fixed, _ = solve_ipopt(problem)
    free, _ = solve_ipopt(problem, free_time=True)
    assert free.success
    assert free.objective <= fixed.objective + 1e-9


# docs/model.md: the free-time optima at K = 90. t_f ± 0.05 s (the two transcriptions agree to 3e-5 s, a
# flat optimum moves more with the stopping tolerance than the fuel does) and fuel ± 1 kg (they agree to 0.01 kg).
FREE_TIME_OPTIMA = [(1, "multiple-shooting", 17.81, 7882.7), (1, "collocation", 17.81, 7882.7)]
FREE_TIME_OPTIMA += [(2, "multiple-shooting", 13.77, None), (2, "collocation", 13.77, None)]


@pytest.mark.parametrize(("case", "transcription", "final_time_s", "fuel_kg"), FREE_TIME_OPTIMA)
def test_free_time_reaches_the_documented_optimum(case, transcription, final_time_s, fuel_kg):
    solution, raw = solve_ipopt(build_problem(load_case(case)), transcription, free_time=True)
    assert raw.converged and solution.success, solution.verification.failures
    assert solution.final_time_s == pytest.approx(final_time_s, abs=0.05)
    if fuel_kg is not None:
        assert solution.verification.fuel_kg == pytest.approx(fuel_kg, abs=1.0)


def test_warm_start_at_own_optimum_finishes_fast():
    problem = small_problem(1.0)
    nlp = FlipNlp(problem)
    cold = nlp.solve()
    warm = nlp.solve(Guess(cold.states, cold.controls, cold.final_time, cold.multipliers))
    assert warm.converged
    # acados' check: from its own optimum and multipliers Ipopt needs about one iteration (1 here, 21 cold)
    assert warm.iterations <= 3 and 5 * warm.iterations <= cold.iterations
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)


@pytest.mark.parametrize(
    ("status", "converged"),
    [("Solved_To_Acceptable_Level", True), ("Restoration_Failed", False), ("Maximum_Iterations_Exceeded", False)],
)
def test_status_is_reported_as_such_and_success_needs_the_resimulation(status, converged):
    problem = small_problem(1.0)
    raw = FlipNlp(problem).solve()
    relabelled = dataclasses.replace(raw, status=status)
    solution = solution_from_nlp(problem, relabelled)
    assert solution.status == status and solution.converged is converged
    assert solution.success is converged  # these controls verify, so success follows convergence
    corrupted = dataclasses.replace(relabelled, controls=raw.controls * 0.9)
    assert solution_from_nlp(problem, corrupted).success is False


def test_iteration_limit_is_not_success():
    problem = small_problem(1.0)
    raw = FlipNlp(problem).solve(max_iter=3)
    assert raw.status == "Maximum_Iterations_Exceeded" and not raw.converged


def test_extra_ipopt_options_are_applied():
    problem = small_problem(1.0)
    default = FlipNlp(problem).solve()
    capped = FlipNlp(problem, ipopt_options={"max_iter": 2}).solve()
    assert capped.status == "Maximum_Iterations_Exceeded" and capped.iterations == 2
    adaptive = FlipNlp(problem, ipopt_options={"mu_strategy": "adaptive"}).solve()
    assert adaptive.status == "Solve_Succeeded"
    assert adaptive.objective == pytest.approx(default.objective, rel=1e-6)


def test_the_active_set_comes_from_the_multipliers_and_agrees_with_the_values(problem1):
    result = FlipNlp(problem1).solve()
    active = result.active_bounds
    K, (lo, hi), span = problem1.nodes, problem1.throttle_bounds, problem1.control_range
    assert {len(active[k]) for k in ("throttle_min", "throttle_max", "gimbal_min", "gimbal_max")} == {K}
    assert len(active["pad"]) == len(active["dry_mass"]) == K + 1
    throttle = result.controls[0]
    # the multipliers and the values tell the same story here: Ipopt ends within 1e-8 of an active bound
    assert active["throttle_min"] == list(throttle <= lo + 1e-4 * span[0])
    assert active["throttle_max"] == list(throttle >= hi - 1e-4 * span[0])
    assert sum(active["throttle_min"]) > 5 and sum(active["throttle_max"]) > 5  # coast at 25 %, burn at 100 %
    assert not any(a and b for a, b in zip(active["throttle_min"], active["throttle_max"], strict=True))


def test_a_terminal_box_is_a_relaxation_whose_optimum_ends_inside_it():
    problem = small_problem(1.0)
    nlp = FlipNlp(problem)
    exact = nlp.solve(problem=problem)
    box = np.array([0.5, 0.0, np.radians(1.0), 0.2, 0.2, np.radians(1.0)]) / problem.scales.state_si[:6]
    boxed = nlp.solve(problem=problem, terminal_box=box)
    assert exact.converged and boxed.converged
    error = boxed.states[:6, -1] - problem.target
    assert np.all(np.abs(error) <= box + 1e-8)  # Ipopt's constraint tolerance is 1e-8 (non-dimensional)
    assert abs(error[1]) <= 1e-8 and np.max(np.abs(error) / np.maximum(box, 1e-300)) > 0.5  # the box is used
    assert boxed.objective < exact.objective - 1e-6  # a relaxation with room in it: strictly less fuel
    zero = nlp.solve(problem=problem, terminal_box=np.zeros(6))
    assert zero.objective == pytest.approx(exact.objective, rel=1e-6)  # a zero box is the exact target
    flip = dataclasses.replace(problem, flip_limit=2.4)
    with pytest.raises(ValueError, match="terminal_box: not with a flip limit"):
        nlp.solve(problem=flip, terminal_box=box)
