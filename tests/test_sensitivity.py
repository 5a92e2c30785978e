"""Sensitivities of the optimum from its KKT point agree with finite differences of re-solves."""

import json

import pytest

from flipnlp import build_problem, load_case
from flipnlp.ipopt import solution_from_nlp
from flipnlp.nlp import shared_nlp
from flipnlp.sensitivity import PARAMETERS, reported, sensitivities, shifted

from helpers import run_cli


@pytest.fixture(scope="module")
def optimum():
    problem = build_problem(load_case(1))
    nlp = shared_nlp(problem)
    # the process's shared solver may have been built for another problem of this structure (another test):
    # its parameter values come from ``problem``, passed explicitly
    return problem, nlp, nlp.solve(problem=problem)


def _central_difference(problem, nlp, name, step=0.1):
    """Fuel [kg] and objective per unit of ``name`` by two re-solves at ±``step`` units."""
    ends = []
    for sign in (1.0, -1.0):
        moved = shifted(problem, name, sign * step)
        result = nlp.solve(problem=moved)
        assert result.converged, name
        ends.append((solution_from_nlp(moved, result).verification.fuel_kg, result.objective))
    return ((ends[0][0] - ends[1][0]) / (2 * step), (ends[0][1] - ends[1][1]) / (2 * step))


@pytest.mark.parametrize("name", ["drag_coefficient", "target_x_m", "target_y_m", "final_time_s", "isp_s"])
def test_sensitivity_matches_a_central_difference_of_two_resolves(optimum, name):
    problem, nlp, result = optimum
    s = sensitivities(nlp, result, problem)[name]
    fd_fuel, fd_objective = _central_difference(problem, nlp, name)
    # 2 % (the bound; measured 0.3-0.6 %, Isp 0.002 %): the KKT derivative is exact at the optimum,
    # the difference quotient carries the curvature over ±0.1 units and Ipopt's stopping tolerance
    assert s.d_fuel_kg == pytest.approx(fd_fuel, rel=0.02)
    # the objective's sensitivity is the envelope theorem on the multipliers (measured: ≤ 0.02 %, 0.13 % for
    # target y, whose step also moves the pad bound): 0.5 %
    assert s.d_objective == pytest.approx(fd_objective, rel=5e-3)


def test_signs_and_sizes_make_physical_sense(optimum):
    problem, nlp, result = optimum
    s = sensitivities(nlp, result, problem)
    assert set(s) == set(PARAMETERS)  # constant drag, fixed t_f: every parameter applies
    assert s["drag_coefficient"].d_fuel_kg < 0  # more drag, less propellant to brake
    assert s["final_time_s"].d_fuel_kg > 0  # a fixed t_f above the free-time optimum (17.8 s) costs fuel
    assert s["isp_s"].d_fuel_kg < 0 and s["thrust_max_n"].d_fuel_kg < 0
    assert s["drag_coefficient"].per == "+0.1 C_D" and s["final_time_s"].per == "+1 s of t_f"


def test_case2_and_free_time_report_only_what_applies():
    problem = build_problem(load_case(2))
    assert "drag_coefficient" not in reported(problem, False)
    assert "final_time_s" not in reported(problem, True)


def test_cli_writes_the_sensitivities_into_the_solution(tmp_path):
    out = tmp_path / "run"
    result = run_cli("solve", "--no-adam", "--no-plots", "--sensitivities", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "sensitivities of the ipopt (cold) optimum" in result.stdout
    data = json.loads((out / "solution_ipopt.json").read_text())["sensitivities"]
    assert set(data) == set(PARAMETERS)
    entry = data["drag_coefficient"]
    assert set(entry) == {"d_fuel_kg", "per", "d_objective"} and entry["per"] == "+0.1 C_D"
    assert entry["d_fuel_kg"] == pytest.approx(-239.4, abs=3.0)  # -240.1 by finite differences (docs/results.md)


@pytest.mark.parametrize("name", ["throttle_min", "gimbal_max_deg"])
def test_bound_sensitivities_match_resolves_of_rebuilt_problems(optimum, name):
    from flipnlp.nlp import FlipNlp

    problem, nlp, result = optimum
    s = sensitivities(nlp, result, problem)[name]
    ends = []
    for sign in (1.0, -1.0):
        moved = shifted(problem, name, 0.5 * sign)
        moved_result = FlipNlp(moved).solve()  # the controls' ranges scale the objective: another structure
        assert moved_result.converged
        ends.append((solution_from_nlp(moved, moved_result).verification.fuel_kg, moved_result.objective))
    fd_fuel, fd_objective = ((ends[0][i] - ends[1][i]) / 1.0 for i in (0, 1))
    # measured 0.6-0.7 % (fuel) and 0.03-0.34 % (objective): curvature over ±0.5 units and Ipopt's tolerance
    assert s.d_fuel_kg == pytest.approx(fd_fuel, rel=0.02)
    assert s.d_objective == pytest.approx(fd_objective, rel=5e-3)
    assert (s.d_fuel_kg > 0) == (name == "throttle_min")  # a higher floor costs fuel, a wider gimbal saves it
