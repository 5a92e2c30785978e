"""Sensitivities of the optimum from its KKT point agree with finite differences of re-solved, edited case files."""

import json

import numpy as np
import pytest

from flipnlp import build_problem, load_case
from flipnlp.problem import parameter_vector
from flipnlp.solvers.ipopt import solution_from_nlp
from flipnlp.solvers.nlp import FlipNlp, shared_nlp
from flipnlp.solvers.sensitivity import PARAMETERS, reported, sensitivities, shifted

from helpers import case1_table, run_cli, write_case


@pytest.fixture(scope="module")
def optimum():
    problem = build_problem(load_case(1))
    nlp = shared_nlp(problem)
    # the process's shared solver may have been built for another problem of this structure (another test):
    # its parameter values come from ``problem``, passed explicitly
    return problem, nlp, nlp.solve(problem=problem)


# Where each reported parameter lives in the case file, and its unit there per reported step (PARAMETERS): the
# references below edit the file and rebuild the problem, independently of ``sensitivity.shifted``.
CASE_FILE = {
    "drag_coefficient": ("aero", "drag_coefficient", None, 0.1),
    "target_x_m": ("target", "position_m", 0, 1.0),
    "target_y_m": ("target", "position_m", 1, 1.0),  # [path] is relative to the target: the pad moves with it
    "final_time_s": ("time", "final_time_s", None, 1.0),
    "thrust_max_n": ("vehicle", "thrust_max_n", None, 1e3),
    "isp_s": ("vehicle", "isp_s", None, 1.0),
    "inertia_kgm2": ("vehicle", "inertia_kgm2", None, 1e6),
    "throttle_min": ("vehicle", "throttle_min", None, 0.01),
    "gimbal_max_deg": ("vehicle", "gimbal_max_deg", None, 1.0),
}


def edited_problem(tmp_path, name: str, steps: float, drag_coefficient: float = 1.0):
    """Case 1 with ``name`` moved by ``steps`` of its reported unit in the case file itself, rebuilt."""
    section, key, index, unit = CASE_FILE[name]
    table = case1_table()
    table["aero"]["drag_coefficient"] = drag_coefficient
    if index is None:
        table[section][key] += steps * unit
    else:
        table[section][key][index] += steps * unit
    return build_problem(load_case(write_case(tmp_path, table, f"{name}{steps:+g}.toml")))


@pytest.mark.parametrize("steps", [1.0, -2.5])
@pytest.mark.parametrize("name", list(PARAMETERS))
def test_each_shift_is_the_edited_case_file(tmp_path, name, steps):
    """``shifted`` moves exactly what editing the case file by ``steps`` units moves: a unit slip (I_sp without g0,
    N for kN) shows here to every digit. At C_D 1.5, so that a ratio to C_D is not hidden by C_D = 1."""
    assert set(CASE_FILE) == set(PARAMETERS)
    base = edited_problem(tmp_path, name, 0.0, drag_coefficient=1.5)
    moved = shifted(base, name) if steps == 1.0 else shifted(base, name, steps)  # the library's call: one unit
    edited = edited_problem(tmp_path, name, steps, drag_coefficient=1.5)
    np.testing.assert_allclose(parameter_vector(moved), parameter_vector(edited), rtol=1e-13, atol=1e-15)
    for field in ("throttle_bounds", "gimbal_max", "height_min", "mass_bounds", "final_time"):
        np.testing.assert_allclose(getattr(moved, field), getattr(edited, field), rtol=1e-13, err_msg=field)
    np.testing.assert_allclose(moved.params.aero.drag_factor, edited.params.aero.drag_factor, rtol=1e-13)
    if name not in ("throttle_min", "gimbal_max_deg"):  # those two move bounds, not the parameter vector
        assert np.any(parameter_vector(moved) != parameter_vector(base))


def _central_difference(tmp_path, nlp, name, step):
    """Fuel [kg] and objective per unit of ``name`` by two re-solves of case files edited by ±``step`` units."""
    ends = []
    for sign in (1.0, -1.0):
        moved = edited_problem(tmp_path, name, sign * step)
        result = nlp.solve(problem=moved) if nlp is not None else FlipNlp(moved).solve()
        assert result.converged, name
        ends.append((solution_from_nlp(moved, result).verification.fuel_kg, result.objective))
    return ((ends[0][0] - ends[1][0]) / (2 * step), (ends[0][1] - ends[1][1]) / (2 * step))


# Relative agreement of the KKT derivative with the re-solves' difference quotient, which carries the curvature
# over ±0.1 units and Ipopt's stopping tolerance. 2 % is the bound (measured 0.002-0.7 %); full thrust
# gets 6 %: measured 3.8 %, because with the burn at full throttle on several intervals a change of the limit
# moves where the throttle leaves its bound, which the fixed-active-set linearisation does not see
# (docs/results.md). A unit slip is a factor of 10 or 1000.
FUEL_RTOL = {"thrust_max_n": 0.06}


@pytest.mark.parametrize(
    "name", ["drag_coefficient", "target_x_m", "target_y_m", "final_time_s", "thrust_max_n", "isp_s", "inertia_kgm2"]
)
def test_sensitivity_matches_a_central_difference_of_edited_case_files(tmp_path, optimum, name):
    problem, nlp, result = optimum
    s = sensitivities(nlp, result, problem)[name]
    fd_fuel, fd_objective = _central_difference(tmp_path, nlp, name, 0.1)
    assert s.d_fuel_kg == pytest.approx(fd_fuel, rel=FUEL_RTOL.get(name, 0.02))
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
def test_bound_sensitivities_match_resolves_of_rebuilt_problems(tmp_path, optimum, name):
    problem, nlp, result = optimum
    s = sensitivities(nlp, result, problem)[name]
    # the controls' ranges scale the objective: each edited case is another structure, solved by its own NLP
    fd_fuel, fd_objective = _central_difference(tmp_path, None, name, 0.5)
    # measured 0.6-0.7 % (fuel) and 0.03-0.34 % (objective): curvature over ±0.5 units and Ipopt's tolerance
    assert s.d_fuel_kg == pytest.approx(fd_fuel, rel=0.02)
    assert s.d_objective == pytest.approx(fd_objective, rel=5e-3)
    assert (s.d_fuel_kg > 0) == (name == "throttle_min")  # a higher floor costs fuel, a wider gimbal saves it
