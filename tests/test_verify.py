"""The independent re-simulation accepts the optimum and catches corrupted controls."""

import dataclasses
import math

import numpy as np
import pytest

from flipnlp import solve_ipopt
from flipnlp.transcription.flip_window import engine_only_flip_time_s
from flipnlp.verification import (
    below_pad,
    bound_violations,
    flip_nodes,
    flip_time,
    resimulate,
    resimulate_path,
    sink_excess,
    terminal_errors,
    verify,
)

from helpers import small_problem


@pytest.fixture(scope="module")
def optimum():
    problem = small_problem(1.0)
    _, raw = solve_ipopt(problem)
    return problem, raw


def test_optimum_passes_and_resimulation_matches_solver_states(optimum):
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time, raw.states)
    assert v.passed, v.failures
    assert v.max_state_gap["y"] < 0.5 and v.max_state_gap["vy"] < 0.05
    fuel_solver = (raw.states[6, 0] - raw.states[6, -1]) * problem.scales.mass_kg
    assert v.fuel_kg == pytest.approx(fuel_solver, rel=1e-4)


def test_corrupted_thrust_is_caught(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[0, 10] = min(corrupted[0, 10] + 0.05, 1.0) if corrupted[0, 10] < 0.9 else corrupted[0, 10] - 0.05
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    assert v.position_error_m > problem.case.tolerance.position_m


def test_corrupted_gimbal_is_caught(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[1, 5:8] *= -1.0
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    assert v.pitch_error_deg > 0.1 or v.pitch_rate_error_degps > 0.1


def test_out_of_bound_control_is_caught(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[0, 0] = 1.2  # 120 % throttle
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    assert v.bound_violations["throttle"] == pytest.approx(0.2 / 0.75)


def test_nan_controls_fail_cleanly(optimum):
    problem, raw = optimum
    corrupted = raw.controls.copy()
    corrupted[0, 3] = np.nan
    v = verify(problem, corrupted, raw.final_time)
    assert not v.passed
    # max(0.0, nan) is 0.0 in Python: a NaN must still read as a violation, never as "inside the bounds"
    assert v.bound_violations["throttle"] == math.inf
    assert v.bound_violations["mass"] == math.inf and v.bound_violations["gimbal"] == math.inf  # states NaN after k=3
    assert v.max_bound_violation == math.inf
    assert math.isnan(v.position_error_m) and math.isnan(v.fuel_kg)
    assert "bound violation inf > 1e-06" in v.failures
    assert any(f.startswith("position_error_m nan") for f in v.failures)


def test_resimulation_holds_control_constant_per_interval(problem1):
    # Full throttle, no gimbal: mass drops linearly at T/(Isp g0), independent of the integrator.
    K = 10
    controls = np.vstack([np.ones(K), np.zeros(K)])
    states = resimulate(problem1, controls, problem1.final_time)
    v = problem1.case.vehicle
    burn = v.thrust_max_n / (v.isp_s * problem1.case.environment.gravity_mps2)
    t_s = problem1.final_time * problem1.scales.time_s
    assert states[6, -1] * problem1.scales.mass_kg == pytest.approx(v.mass_wet_kg - burn * t_s, rel=1e-10)


def test_flip_time_reads_the_rotation_phase():
    t = np.linspace(0, 10, 11)
    pitch = np.radians([170, 170, 160, 140, 120, 100, 94, 91, 90, 90, 90])
    # the crossings, linear between samples: 165° at 1.5 s (170 → 160), 95° at 5 + 5/6 s (100 → 94)
    assert flip_time(t, pitch, 170, 90, 5) == pytest.approx(5.0 + 5.0 / 6.0 - 1.5, rel=1e-12)
    assert np.isnan(flip_time(t, np.radians(np.full(11, 170.0)), 170, 90, 5))


def test_a_path_that_dips_below_the_pad_between_nodes_is_caught(problem1):
    # Upright, 1 m above the pad limit, falling at 20 m/s, full thrust (net +7.2 m/s² up): the vehicle stops
    # 27 m below the limit after 2.8 s and climbs back, so both nodes of a 6 s interval lie above the pad.
    s = problem1.scales
    x0 = problem1.x0.copy()
    x0[1] = problem1.height_min + 1.0 / s.length_m
    x0[2], x0[3], x0[4], x0[5] = np.pi / 2, 0.0, -20.0 / s.velocity_mps, 0.0
    start = dataclasses.replace(problem1, x0=x0)
    controls = np.array([[1.0, 1.0], [0.0, 0.0]])
    final_time = 12.0 / s.time_s
    nodes = resimulate(start, controls, final_time)
    assert np.all(nodes[1] > start.height_min)  # every node is above the pad: a node check passes
    v = verify(start, controls, final_time)
    assert v.below_pad_m == pytest.approx(26.7, abs=1.5)  # 20²/(2·7.2) − 1 m, less a little drag
    assert v.below_pad_time_s == pytest.approx(2.8, abs=0.3)
    assert not v.passed and any("below the pad limit" in f for f in v.failures)
    # and it climbs: at the 12 s node v_y is at most -20 + 7.2 * 12 = +66 m/s (drag takes some: measured 61.9)
    assert 55.0 < v.climb_mps < 66.1 and any("above the sink bound" in f for f in v.failures)


def test_the_optimum_stays_above_the_pad_between_nodes(optimum):
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time)
    assert v.below_pad_m <= problem.case.tolerance.position_m and v.passed


def test_an_enforced_flip_limit_fails_the_verdict_when_the_flip_outlasts_it(optimum):
    problem, raw = optimum
    free = verify(problem, raw.controls, raw.final_time)
    assert free.passed and free.flip_time_s > 4.0  # the unconstrained optimum flips in 9.3 s (K = 30)
    to_s = problem.scales.time_s
    tight = verify(dataclasses.replace(problem, flip_limit=4.0 / to_s), raw.controls, raw.final_time)
    assert not tight.passed and tight.failures == [f"flip time {free.flip_time_s:.3g} s > the enforced 4 s"]
    exact = dataclasses.replace(problem, flip_limit=free.flip_time_s / to_s)  # a limit the flip just meets
    assert verify(exact, raw.controls, raw.final_time).passed


def test_the_flip_is_measured_from_the_first_node_out_of_the_start_band_to_the_first_in_the_end_band():
    pitch = np.radians([170, 166, 164, 120, 84, 94, 80, 90])  # leaves 170±5 at node 2, first inside 90±5 at 5
    assert flip_nodes(pitch, 170, 90, 5) == (2, 5)
    assert flip_nodes(np.radians([170, 176, 170]), 170, 90, 5) is None  # leaves, never arrives
    assert flip_nodes(np.radians([170, 174.9, 165.1]), 170, 90, 5) is None  # never leaves
    assert flip_nodes(np.radians([170, 175, 95]), 170, 90, 5) is None  # both bands are open at their edges
    assert flip_nodes(np.radians([170, 175, 150, 90]), 170, 90, 5) == (2, 3)  # 175° has not yet left


def test_the_engine_only_flip_bound_by_hand(case1):
    # 20 m arm (engine at 50 m, CG at 30 m from the nose) × 2.3 MN × sin 10° over J = 1.25e7 kg m²: 0.639 rad/s²;
    # rest to rest through 80° (170° to 90°), accelerating half the way: 2 √(Δθ / α) = 2.956 s
    alpha = 20.0 * 2.3e6 * math.sin(math.radians(10.0)) / 1.25e7
    assert engine_only_flip_time_s(case1) == pytest.approx(2.0 * math.sqrt(math.radians(80.0) / alpha), rel=1e-12)
    assert engine_only_flip_time_s(case1) == pytest.approx(2.956, abs=1e-3)


def test_bound_violations_are_fractions_of_each_range(problem1):
    K = 4
    controls = np.vstack([np.full(K, 0.5), np.zeros(K)])
    states = np.tile(problem1.x0[:, None], (1, K + 1))
    assert bound_violations(problem1, states, controls) == {"throttle": 0.0, "gimbal_cmd": 0.0, "gimbal": 0.0,
                                                            "mass": 0.0}  # fmt: skip
    controls[0, 1], controls[1, 2] = 0.1, -problem1.gimbal_max * 1.5  # 0.15 below 25 %; half a limit past -10°
    states[7, 3] = problem1.gimbal_max * 1.2  # the achieved gimbal 2° past +10°
    m_lo, m_hi = problem1.mass_bounds
    states[6, 4] = m_lo - 0.1 * (m_hi - m_lo)  # 10 % of the propellant below the dry mass
    v = bound_violations(problem1, states, controls)
    assert v["throttle"] == pytest.approx(0.15 / 0.75, rel=1e-12)
    assert v["gimbal_cmd"] == pytest.approx(0.5 / 2.0, rel=1e-12)  # over the full range, 20°
    assert v["gimbal"] == pytest.approx(0.2 / 2.0, rel=1e-12) and v["mass"] == pytest.approx(0.1, rel=1e-9)
    controls[0, 0] = 1.3  # above 100 %: 0.3 of the range beats 0.15 below
    assert bound_violations(problem1, states, controls)["throttle"] == pytest.approx(0.3 / 0.75, rel=1e-12)


def test_below_pad_reports_the_deepest_point_and_its_time(problem1):
    s = problem1.scales
    t = np.array([0.0, 1.0, 2.0, 3.0]) / s.time_s
    states = np.tile(problem1.x0[:, None], (1, 4))
    states[1] = problem1.height_min + np.array([10.0, -0.5, -2.0, 0.0]) / s.length_m
    depth, when = below_pad(problem1, t, states)
    assert depth == pytest.approx(2.0, rel=1e-9) and when == pytest.approx(2.0, rel=1e-12)
    states[1] = problem1.height_min + np.array([10.0, 0.0, 3.0, 1.0]) / s.length_m  # touching is not below
    assert below_pad(problem1, t, states)[0] == 0.0 and math.isnan(below_pad(problem1, t, states)[1])


def test_the_dense_path_samples_the_right_times(problem1):
    # full throttle, no gimbal: the mass falls linearly, so every dense sample's mass dates it
    K, samples = 5, 8
    controls = np.vstack([np.ones(K), np.zeros(K)])
    final_time = 10.0 / problem1.scales.time_s
    t, states = resimulate_path(problem1, controls, final_time, samples)
    assert t.shape == (K * samples + 1,) == states.shape[1:] and t[0] == 0.0 and t[-1] == final_time
    np.testing.assert_allclose(np.diff(t), final_time / (K * samples), rtol=1e-12)
    v, s = problem1.case.vehicle, problem1.scales
    burn = v.thrust_max_n / (v.isp_s * problem1.case.environment.gravity_mps2)  # kg/s
    np.testing.assert_allclose(states[6] * s.mass_kg, v.mass_wet_kg - burn * t * s.time_s, rtol=1e-11)
    check = verify(problem1, controls, final_time)
    assert check.final_mass_kg == pytest.approx(v.mass_wet_kg - burn * 10.0, rel=1e-11)
    assert check.fuel_kg == pytest.approx(burn * 10.0, rel=1e-9)


def test_the_resimulation_is_as_accurate_as_a_tighter_integration(optimum):
    """Against DOP853 at rtol 1e-13 / atol 1e-15, interval by interval: the end state within 2e-11 (measured 1.9e-12;
    RK45 at the same tolerances is 1.2e-10 off; the verdict's tolerances are 1e-3 of the case's units and above)."""
    from scipy.integrate import solve_ivp

    from flipnlp.verification import held_rhs

    problem, raw = optimum
    nodes = resimulate(problem, raw.controls, raw.final_time)
    dt = raw.final_time / problem.nodes
    x = problem.x0.copy()
    for k in range(problem.nodes):
        rhs = held_rhs(problem.params, raw.controls[:, k].tolist())
        x = solve_ivp(rhs, (0.0, dt), x, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    np.testing.assert_allclose(nodes[:, -1], x, rtol=2e-11, atol=2e-11)


def test_an_integrator_failure_leaves_the_rest_of_the_path_unknown_and_fails(monkeypatch, optimum):
    import flipnlp.verification as verification

    problem, raw = optimum
    real, calls = verification.solve_ivp, []

    def failing(*args, **kwargs):
        calls.append(1)
        sol = real(*args, **kwargs)
        sol.success = len(calls) < 4  # the fourth interval fails
        return sol

    monkeypatch.setattr(verification, "solve_ivp", failing)
    check = verify(problem, raw.controls, raw.final_time)
    assert len(calls) == 4 and not check.passed and check.max_bound_violation == math.inf
    calls.clear()
    _, path = resimulate_path(problem, raw.controls, raw.final_time)
    assert np.all(np.isfinite(path[:, : 3 * 16 + 1])) and np.all(np.isnan(path[:, 3 * 16 + 1 :]))


def test_the_verdict_is_inclusive_at_each_tolerance(optimum):
    """Tolerances set to exactly the optimum's errors pass; a hair below, each fails on its own."""
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time)
    exact = dataclasses.replace(
        problem.tolerance,
        position_m=max(v.position_error_m, v.below_pad_m),
        velocity_mps=v.velocity_error_mps,
        pitch_deg=v.pitch_error_deg,
        pitch_rate_degps=v.pitch_rate_error_degps,
        bound_relative=v.max_bound_violation,
    )
    assert verify(dataclasses.replace(problem, tolerance=exact), raw.controls, raw.final_time).passed
    errors = {"velocity_mps": "velocity_error_mps", "pitch_deg": "pitch_error_deg"}
    errors |= {"pitch_rate_degps": "pitch_rate_error_degps"}
    for name, error in errors.items():
        tight = dataclasses.replace(exact, **{name: getattr(exact, name) * (1 - 1e-9)})
        failures = verify(dataclasses.replace(problem, tolerance=tight), raw.controls, raw.final_time).failures
        assert len(failures) == 1 and failures[0].startswith(error), failures
    over = raw.controls.copy()
    over[0, 0] = 1.2  # 120 % throttle: only the bounds are judged here
    loose = dataclasses.replace(exact, position_m=math.inf, velocity_mps=math.inf, pitch_deg=math.inf)
    loose = dataclasses.replace(loose, pitch_rate_degps=math.inf, bound_relative=0.2 / 0.75)
    assert verify(dataclasses.replace(problem, tolerance=loose), over, raw.final_time).passed
    loose = dataclasses.replace(loose, bound_relative=0.2 / 0.75 * (1 - 1e-9))
    failures = verify(dataclasses.replace(problem, tolerance=loose), over, raw.final_time).failures
    assert len(failures) == 1 and failures[0].startswith("bound violation"), failures


def test_the_depth_below_the_pad_tolerance_is_inclusive(problem1):
    s = problem1.scales
    t = np.array([0.0, 1.0]) / s.time_s
    states = np.tile(problem1.x0[:, None], (1, 2))
    states[1] = problem1.height_min - np.array([0.0, 0.5]) / s.length_m
    assert below_pad(problem1, t, states) == (pytest.approx(0.5, rel=1e-9), pytest.approx(1.0, rel=1e-12))
    states[1, 0] = np.nan  # any non-finite height is infinitely deep
    assert below_pad(problem1, t, states)[0] == math.inf


def test_the_sink_bound_is_judged_at_the_nodes_after_the_first(problem1):
    s = problem1.scales
    nodes = np.zeros((8, 4))
    nodes[4] = np.array([5.0, -0.3, -0.05, -0.2]) / s.velocity_mps  # m/s: node 0 may rise, node 2 by 0.05
    assert sink_excess(problem1, nodes) == pytest.approx(0.05, rel=1e-9)  # -0.05 against the bound -0.1
    nodes[4, 2] = -0.1 / s.velocity_mps
    assert sink_excess(problem1, nodes) == 0.0
    nodes[4, 3] = np.nan
    assert sink_excess(problem1, nodes) == math.inf
    assert sink_excess(dataclasses.replace(problem1, vertical_speed_max=math.inf), nodes[:, :3]) == 0.0


def test_terminal_errors_by_hand():
    end = np.array([3.0, 4.0, math.radians(92.0), 0.3, -0.5, math.radians(1.0), 100.0, 0.0])
    target = np.array([0.0, 0.0, math.radians(90.0), 0.0, -0.1, math.radians(-1.0)])
    errors = terminal_errors(end, target)
    assert errors["position_error_m"] == 5.0 and errors["velocity_error_mps"] == pytest.approx(0.5, rel=1e-12)
    assert errors["pitch_error_deg"] == pytest.approx(2.0, rel=1e-12)
    assert errors["pitch_rate_error_degps"] == pytest.approx(2.0, rel=1e-12)


def test_the_reported_flip_is_the_dense_pitch_path_not_the_nodes(optimum):
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time)
    t, path = resimulate_path(problem, raw.controls, raw.final_time)
    t_s = t * problem.scales.time_s
    assert v.flip_time_s == flip_time(t_s, path[2], 170.0, 90.0, 5.0) and v.flip_time_s > 4.0  # case 1's band
    start, end = flip_nodes(path[2, ::16], 170.0, 90.0, 5.0)  # the nodes' measure: whole intervals
    dt_s = problem.case.time.final_time_s / problem.nodes
    assert abs(v.flip_time_s - (end - start) * dt_s) < dt_s  # within an interval of it, and not a multiple of Δt
    assert min(abs(v.flip_time_s / dt_s - round(v.flip_time_s / dt_s)), 0.5) > 1e-3
    tight = dataclasses.replace(problem, flip_limit=(v.flip_time_s - 0.01) / problem.scales.time_s)
    assert not verify(tight, raw.controls, raw.final_time).passed  # 10 ms over the limit fails


def test_the_dense_flip_of_a_constant_torque_rotation_by_hand(problem1):
    # No aerodynamics, full thrust, the gimbal held at -10° from t = 0: a constant torque from rest,
    # θ(t) = 170° − ½ α t² with α = 20 m × 2.3 MN × sin 10° / 1.25e7 kg m² = 0.639 rad/s². The flip leaves
    # 170 ± 5° at √(2 · 5° / α) = 0.523 s and enters 90 ± 5° at √(2 · 75° / α) = 2.024 s: 1.501 s.
    s = problem1.scales
    params = dataclasses.replace(problem1.params, aero=dataclasses.replace(problem1.params.aero, drag_factor=0.0))
    x0 = problem1.x0.copy()
    x0[7] = -math.radians(10.0)
    held = dataclasses.replace(problem1, params=params, x0=x0)
    controls = np.array([[1.0] * 3, [-math.radians(10.0)] * 3])  # three 1 s intervals
    alpha = 20.0 * 2.3e6 * math.sin(math.radians(10.0)) / 1.25e7
    by_hand = math.sqrt(2 * math.radians(75.0) / alpha) - math.sqrt(2 * math.radians(5.0) / alpha)
    v = verify(held, controls, 3.0 / s.time_s)
    # linear interpolation between 16 samples a second places each crossing within h² α / (8 θ') < 1e-3 s
    assert v.flip_time_s == pytest.approx(by_hand, abs=2e-3) and by_hand == pytest.approx(1.501, abs=1e-3)
    pitch = resimulate(held, controls, 3.0 / s.time_s)[2]
    # the nodes, 1 s apart, read 151.7°, 96.8° and 5.2°: never inside 90 ± 5°, so a node measure finds no flip
    np.testing.assert_allclose(np.degrees(pitch[1:]), 170.0 - np.degrees(0.5 * alpha * np.arange(1, 4) ** 2), atol=1e-6)
    assert math.isnan(flip_time(np.arange(4.0), pitch, 170.0, 90.0, 5.0))


def test_solver_state_gaps_are_reported_in_si_per_state(optimum):
    problem, raw = optimum
    assert verify(problem, raw.controls, raw.final_time).max_state_gap == {}  # no solver states, no gaps
    claimed = resimulate(problem, raw.controls, raw.final_time)
    claimed[1, 7] += 2.0 / problem.scales.length_m  # the solver claims 2 m more height at one node
    claimed[3, 4] -= 0.25 / problem.scales.velocity_mps
    gaps = verify(problem, raw.controls, raw.final_time, claimed).max_state_gap
    assert gaps["y"] == pytest.approx(2.0, rel=1e-9) and gaps["vx"] == pytest.approx(0.25, rel=1e-9)
    assert gaps["x"] == 0.0 and set(gaps) == {"x", "y", "theta", "vx", "vy", "omega", "mass", "gimbal"}


def test_a_verification_is_a_plain_dictionary(optimum):
    problem, raw = optimum
    v = verify(problem, raw.controls, raw.final_time)
    data = v.to_dict()
    assert data["passed"] is True and data["fuel_kg"] == v.fuel_kg and data["failures"] == []
    assert set(data) == {f.name for f in dataclasses.fields(v)}
