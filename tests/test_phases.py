"""Phases: one-line errors for bad [[phase]] tables, a one-phase table equal to today's problem, the phase switch
(continuous state, each phase's thrust range), every path limit caught when violated, and case 3 end to end."""

import dataclasses
import json
import math

import numpy as np
import pytest

from flipnlp import FlipNlp, build_problem, load_case
from flipnlp.problem import interval_bounds, phase_nodes, solved_grid
from flipnlp.solution import Solution
from flipnlp.verification import phase_excess, resimulate, verify

from helpers import case1_table, case3_table, run_cli, write_case


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t["phase"][0].update(intervals=0), "phase[1].intervals: must be >= 1, got 0"),
        (lambda t: t["phase"][1].update(duration_min_s=-1.0), "phase[2].duration_min_s: must be > 0, got -1.0"),
        (
            lambda t: t["phase"][0].update(duration_min_s=t["phase"][0]["duration_s"] + 1.0),
            "phase[1].duration_s: need duration_min_s <= duration_s",
        ),
        (lambda t: t["phase"][0].update(glide_slope=27.0), "phase[1].glide_slope: unknown key"),
        (lambda t: t["phase"][1].pop("engines"), "phase[2].engines: missing key"),
        (lambda t: t["time"].update(nodes=13), "time.nodes: must equal the phases' intervals (12), got 13"),
        (lambda t: t["phase"][1].update(name="flip"), "phase.name: must differ between phases"),
        (
            lambda t: t["phase"][0].update(tilt_max_deg=15.0),
            "phase[1].tilt_max_deg: the initial pitch is 90 deg from tilt_about_deg",
        ),
        (lambda t: t.update(phase={"name": "x"}), "phase: expected an array of tables [[phase]]"),
        (
            lambda t: t["vehicle"].update(gimbal_rate_max_degps=-20.0),
            "vehicle.gimbal_rate_max_degps: must be >= 0, got -20.0",
        ),
    ],
    ids=[
        "zero intervals",
        "negative duration",
        "overlapping bounds",
        "unknown constraint",
        "missing key",
        "nodes",
        "names",
        "tilt at the start",
        "not an array",
        "negative servo rate",
    ],
)
def test_bad_phase_tables_get_one_line_errors(tmp_path, edit, message):
    table = case3_table()
    edit(table)
    result = run_cli("case", "show", "--case", str(write_case(tmp_path, table)))
    assert result.returncode == 2 and message in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_one_phase_table_through_the_phase_machinery_equals_todays_problem(tmp_path):
    table = case1_table()
    table["time"].update(nodes=30, rk4_substeps=6)
    plain = build_problem(load_case(write_case(tmp_path, table, "plain.toml")))
    v = table["vehicle"]
    table["phase"] = [{"name": "all", "intervals": 30, "duration_s": 20.0, "duration_min_s": 20.0,
                       "duration_max_s": 20.0, "engines": 1.0, "isp_s": v["isp_s"],
                       "gimbal_max_deg": v["gimbal_max_deg"], "gimbal_rate_max_degps": 0.0, "tilt_max_deg": 0.0,
                       "tilt_about_deg": 90.0, "glide_slope_deg": 0.0}]  # fmt: skip
    phased = build_problem(load_case(write_case(tmp_path, table, "phased.toml")))
    assert phased.phases and not plain.phases
    a, b = FlipNlp(plain).solve(), FlipNlp(phased).solve()  # blocks and a parameter t_f; generic and a fixed T
    assert a.converged and b.converged and b.final_time == pytest.approx(a.final_time, rel=1e-15)
    # the same problem, written two ways: the same optimum to Ipopt's tolerance (1e-8 on the scaled problem)
    assert b.objective == pytest.approx(a.objective, rel=1e-8)
    np.testing.assert_allclose(b.controls, a.controls, atol=1e-5)
    np.testing.assert_allclose(b.grid, plain.grid, rtol=1e-12)


@pytest.fixture(scope="module")
def case3_small():
    """Case 3 as shipped (30 + 30 intervals), solved in the VM (~20 s): ``(problem, result, solution)``."""
    problem = build_problem(load_case(3))
    result = FlipNlp(problem).solve()
    return problem, result, Solution.from_result(problem, result, "ipopt")


def test_the_switch_keeps_the_state_and_each_phase_its_thrust_range(case3_small):
    problem, result, solution = case3_small
    assert result.converged and solution.verification.passed, solution.verification.failures
    flip, landing = solution.phases
    assert flip["last_node"] == landing["first_node"] == 30 and flip["end_s"] == landing["start_s"]
    assert solution.t[-1] == pytest.approx(flip["duration_s"] + landing["duration_s"], rel=1e-12)
    # one state at the switch, shared by both phases: the re-simulation through it matches the solver's nodes
    assert solution.verification.max_state_gap["y"] < 0.5 and solution.verification.max_state_gap["vy"] < 0.05
    one_engine = np.array([880e3, 2210e3])
    thrust = solution.controls[0]
    assert np.all(thrust[:30] >= 3 * one_engine[0] - 1) and np.all(thrust[:30] <= 3 * one_engine[1] + 1)
    assert np.all(thrust[30:] >= one_engine[0] - 1) and np.all(thrust[30:] <= one_engine[1] + 1)
    assert thrust[:30].max() > one_engine[1]  # the flip uses more than one engine can give
    lower, upper = interval_bounds(problem)
    assert upper[0, 29] == pytest.approx(1.0) and upper[0, 30] == pytest.approx(1 / 3)  # fractions of 3 engines
    over = result.controls.copy()
    over[0, 40] = 0.9  # three engines' worth in the landing phase: a bound violation there
    check = verify(dataclasses.replace(problem, grid=result.grid, final_time=result.final_time), over,
                   result.final_time)  # fmt: skip
    assert check.bound_violations["throttle"] == pytest.approx((0.9 - 1 / 3) / (1.0 - lower[0].min()), rel=1e-9)
    assert not check.passed


def test_every_phase_limit_is_caught_when_violated(case3_small):
    problem, result, _ = case3_small
    solved = dataclasses.replace(problem, grid=result.grid, final_time=result.final_time)
    nodes, controls = result.states.copy(), result.controls.copy()
    # the solver's own nodes meet every limit to Ipopt's tolerance (1e-5 °/s and 1e-6° measured)
    assert all(v < 1e-3 for v in phase_excess(solved, nodes, controls).values())
    s, landing = problem.scales, phase_nodes(problem)[1]
    bad = controls.copy()
    bad[1] = nodes[7, :-1]  # every command where its gimbal is (no motion) but one 2° step, at which the servo
    bad[1, 10] += math.radians(2.0)  # slews at 20 tanh(2) °/s ...
    slow = [dataclasses.replace(ph, gimbal_rate_max=ph.gimbal_rate_max / 2) for ph in problem.phases]
    slow_phases = dataclasses.replace(solved, phases=tuple(slow))  # ... over a phase limit of 10 °/s
    expected = 20.0 * math.tanh(2.0 / (0.05 * 20.0)) - 10.0  # °/s: the servo's rate by hand, T_d = 0.05 s
    assert phase_excess(slow_phases, nodes, bad)["gimbal_rate_degps"] == pytest.approx(expected, rel=1e-6)
    assert phase_excess(solved, nodes, bad)["gimbal_rate_degps"] == 0.0  # the servo never exceeds its 20 °/s
    tilted = nodes.copy()
    tilted[2, landing[3]] = problem.target[2] + math.radians(17.0)  # 2° past the landing phase's 15°
    assert phase_excess(solved, tilted, controls)["tilt_deg"] == pytest.approx(2.0, rel=1e-9)
    outside = nodes.copy()
    outside[0, 40], outside[1, 40] = 100.0 / s.length_m, 100.0 / s.length_m  # 45° off the vertical at 100 m
    expected = 100.0 - math.tan(math.radians(27.0)) * 100.0  # m outside the 27° cone
    assert phase_excess(solved, outside, controls)["glide_slope_m"] == pytest.approx(expected, rel=1e-9)
    check = verify(slow_phases, bad, result.final_time)  # the verdict reports it
    assert not check.passed and any(f.startswith("gimbal_rate_degps") for f in check.failures)


def test_case3_solves_from_the_case_file_and_other_commands_refuse_it(tmp_path):
    out = tmp_path / "run"
    result = run_cli("solve", "--case", "3", "--no-compile", "--no-plots", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "Adam (the paper's one-phase method) skipped" in result.stderr and "phases of the" in result.stdout
    data = json.loads((out / "solution_ipopt.json").read_text())
    assert data["success"] and [p["name"] for p in data["phases"]] == ["flip", "landing"]
    limits = data["verification"]["phase_limits"]
    assert limits["tilt_deg"] <= 0.1 and limits["glide_slope_m"] <= 0.5 and limits["gimbal_rate_degps"] <= 0.5
    # the best optimum found (docs/results.md): 9.8 t of propellant, the switch at 303 m; a local solver's
    # answer from the same start moves in the last digits between CPUs, so 1 % and 5 m
    assert data["verification"]["fuel_kg"] == pytest.approx(9809.3, rel=0.01)
    switch = data["phases"][1]["first_node"]
    assert data["y"][switch] == pytest.approx(303.3, abs=5.0)
    for command in (("closed-loop", "--runs", "1"), ("sweep", "--dispersions", "1"), ("warmstart",)):
        refused = run_cli(*command, "--case", "3", "--out", str(tmp_path / "x"))
        assert refused.returncode == 2 and "case3 has 2 phases" in refused.stderr, refused.stderr
    refused = run_cli("solve", "--case", "3", "--sensitivities", "--out", str(tmp_path / "s"))
    assert refused.returncode == 2 and "--sensitivities: not for a phased case" in refused.stderr


def test_each_phase_burns_at_its_own_isp_by_hand(tmp_path):
    # full thrust in each phase (three engines, then one), the landing engine at half the I_sp: the mass falls
    # at T / (I_sp g0) per phase, whatever the integrator
    table = case3_table()
    table["phase"][1]["isp_s"] = 165.0
    problem = build_problem(load_case(write_case(tmp_path, table)))
    controls = np.vstack([np.r_[np.ones(6), np.full(6, 1 / 3)], np.zeros(12)])
    states = resimulate(problem, controls, problem.final_time)
    flip_s, landing_s = (p["duration_s"] for p in table["phase"])
    burn = 3 * 2210e3 / (330.0 * 9.81) * flip_s + 2210e3 / (165.0 * 9.81) * landing_s
    s = problem.scales
    assert (states[6, 0] - states[6, -1]) * s.mass_kg == pytest.approx(burn, rel=1e-9)


def test_a_refined_phase_keeps_its_unequal_intervals_in_the_solved_grid():
    # after refinement a phase's intervals differ: its solved duration is shared in those proportions
    problem = build_problem(load_case(3))
    grid = problem.grid.copy()
    grid[:30] = np.linspace(1.0, 2.0, 30) * grid[0]
    refined = dataclasses.replace(problem, grid=grid / grid.sum())
    out = solved_grid(refined, [5.0, 20.0])
    np.testing.assert_allclose(out[:30] / out[:30].sum(), grid[:30] / grid[:30].sum(), rtol=1e-13)
    np.testing.assert_allclose(out[30:], 0.8 / 30, rtol=1e-13)  # the landing's equal intervals: 20 of 25 s
    assert out[:30].sum() == pytest.approx(0.2, rel=1e-13)


@pytest.mark.parametrize("servo_degps", [20.0, 0.0])
def test_the_gimbal_servo_slews_at_its_rate_by_hand(tmp_path, servo_degps):
    # a 10° command held from a centred gimbal, nodes every 0.1 s. The servo's error e = command − actual obeys
    # e' = −r tanh(e / (T r)), solved by sinh(e / (T r)) = sinh(e0 / (T r)) exp(−t / T): it slews at about
    # 20 °/s for 0.45 s; without the limit (0) the lag alone, e = e0 exp(−t / T), is there in 0.25 s
    table = case3_table()
    table["vehicle"]["gimbal_rate_max_degps"] = servo_degps
    table["phase"][0].update(duration_s=0.6, duration_min_s=0.5)
    table["time"]["final_time_s"] = 0.6 + table["phase"][1]["duration_s"]  # the phases' durations
    problem = build_problem(load_case(write_case(tmp_path, table)))
    controls = np.vstack([np.full(12, 0.5), np.full(12, math.radians(10.0))])
    t = np.r_[0.0, np.cumsum(problem.grid)][:7] * problem.final_time * problem.scales.time_s
    actual = np.degrees(resimulate(problem, controls, problem.final_time)[7, :7])
    np.testing.assert_allclose(t, np.arange(7) * 0.1, atol=1e-12)
    lag, e0 = 0.05, 10.0  # s, deg
    if servo_degps:
        reach = lag * servo_degps  # 1°: the error at which the servo's lag and its slew meet
        expected = e0 - reach * np.arcsinh(np.sinh(e0 / reach) * np.exp(-t / lag))
        assert actual[1] == pytest.approx(2.0, abs=0.01)  # 0.1 s at 20 °/s
    else:
        expected = e0 * (1.0 - np.exp(-t / lag))
    np.testing.assert_allclose(actual, expected, atol=1e-4)  # the re-simulation's tolerance, in degrees


def test_ptr_from_the_cold_start_reaches_ipopts_case3_optimum(case3_small):
    """Case 3's [ptr] (the gimbal's trust unit 0.3 of its limit, w_tr 0.1): PTR from the library's cold
    start reaches the point Ipopt reaches, through the saturating servo, and it verifies."""
    from flipnlp.solvers.ptr import solve_ptr

    problem, ipopt, reference = case3_small
    ptr = solve_ptr(FlipNlp(problem))
    assert ptr.converged, (ptr.status, ptr.iterations)  # 164 subproblems (docs/results.md)
    solution = Solution.from_result(problem, ptr, "ptr")
    assert solution.success
    # both stop at their own tolerances (PTR: steps below 0.1 % of each range, 0.3 of that for the gimbal);
    # their objectives agree to 2e-7 here, so 1e-4; the fuel to 1e-7, so #31's 0.1 %
    assert ptr.objective == pytest.approx(ipopt.objective, rel=1e-4)
    assert solution.verification.fuel_kg == pytest.approx(reference.verification.fuel_kg, rel=1e-3)


def test_case3s_optimum_is_the_same_on_a_coarser_grid(case3_small):
    # the rate limit is the actuator's own (a servo), not a bound on each held command's step, so 20 + 20
    # intervals reach the optimum of 30 + 30 (docs/results.md); the two grids' discretisations differ by
    # ~0.1 % in the objective, so 0.5 %
    _, fine, _ = case3_small
    case = load_case(3)
    phases = tuple(dataclasses.replace(ph, intervals=20) for ph in case.phase)
    coarse = build_problem(dataclasses.replace(case, phase=phases, time=dataclasses.replace(case.time, nodes=40)))
    result = FlipNlp(coarse).solve()
    assert result.converged and Solution.from_result(coarse, result, "ipopt").success
    assert result.objective == pytest.approx(fine.objective, rel=5e-3)
