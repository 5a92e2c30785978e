"""The truth's own physics ([truth]) and ground contact, each against a value worked out by hand or by a
second, independent integration; and a flight with all of it re-flown from its saved data alone."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flipnlp.case import with_settings
from flipnlp.model.backends import casadi_ops
from flipnlp.model.dynamics import dynamics
from flipnlp.studies.closed_loop.estimation import NOMINAL_ESTIMATE, propagate
from flipnlp.studies.closed_loop.nominal import planner_problem
from flipnlp.studies.closed_loop.study import RunSpec, fly_methods, run_document, touchdown
from flipnlp.studies.closed_loop.truth import Truth, refly, zero_draw

G = 9.80665  # m/s², the case's gravity


def state(truth: Truth, height_m: float, vy_mps: float, throttle: float, gimbal_deg: float = 0.0) -> np.ndarray:
    """A 9-state (non-dimensional) upright over the pad, ``height_m`` above it, at rest horizontally."""
    s = truth.problem.scales
    x = truth.problem.x0.copy()
    x[0] = truth.problem.target[0]
    x[1] = truth.physics.pad_y + height_m / s.length_m
    x[2], x[3], x[4], x[5] = math.pi / 2, 0.0, vy_mps / s.velocity_mps, 0.0
    x[7] = math.radians(gimbal_deg)
    return np.append(x, throttle)


def segment(duration_s: float, throttle: float, gimbal_deg: float = 0.0) -> dict:
    return {"t_start_s": 0.0, "t_end_s": duration_s, "throttle": throttle, "gimbal_cmd_deg": gimbal_deg,
            "thrust_factor": 1.0, "gust_x_mps": 0.0, "gust_y_mps": 0.0}  # fmt: skip


def test_a_path_that_dips_below_the_pad_between_segment_ends_is_caught(small_case):
    """0.5 m above the pad, sinking at 2 m/s, braking at 2 m/s²: below the pad from 0.29 s to 1.71 s, and
    0.5 m above it again at the segment's end (2 s) — both ends above, the path through the pad."""
    truth = Truth(small_case, zero_draw(small_case))
    s, m = truth.problem.scales, small_case.vehicle.mass_wet_kg
    throttle = (G + 2.0) * m / small_case.vehicle.thrust_max_n  # thrust - weight = 2 m/s² x m
    z, end_s = truth.fly(state(truth, 0.5, -2.0, throttle), segment(2.0, throttle))
    # by hand: 0.5 - 2 t + t² = 0 at t = 1 - 1/sqrt(2); drag (0.003 m/s²) and the mass flow move it by < 1 ms
    assert end_s == pytest.approx(1.0 - 1.0 / math.sqrt(2.0), abs=1e-3)
    assert z[1] == pytest.approx(truth.physics.pad_y, abs=1e-9 / s.length_m)
    assert z[4] * s.velocity_mps == pytest.approx(-math.sqrt(2.0), abs=5e-3)  # -2 + 2 t_contact
    flight = fly_methods(RunSpec(0, small_case, zero_draw(small_case), methods=("open_loop",)))["open_loop"]
    flight.states.append(z[:8] * s.state_si)
    flight.segments["t_end_s"].append(end_s)
    flight.contact_s = end_s
    landing = touchdown(truth, flight, small_case)
    assert landing["contact"] and not landing["landed"] and landing["velocity_mps"] > 1.0  # judged at the contact


def test_a_lagged_throttle_delivers_less_impulse_than_the_command(small_case):
    lagged = with_settings(small_case, ["truth.throttle_time_constant_s=0.2"])
    truth, instant = Truth(lagged, zero_draw(lagged)), Truth(small_case, zero_draw(small_case))
    s = truth.problem.scales
    start = state(truth, 500.0, 0.0, 0.25)
    z, _ = truth.fly(start, segment(0.5, 1.0))
    z_instant, _ = instant.fly(start, segment(0.5, 1.0))
    assert z[8] == pytest.approx(1.0 - 0.75 * math.exp(-0.5 / 0.2), abs=1e-9)  # first order, by hand
    # the missing impulse: T/m x 0.75 tau (1 - e^(-D/tau)) = 2.35 m/s; 1 %: the mass burns 0.25 % in 0.5 s
    deficit = (z_instant[4] - z[4]) * s.velocity_mps
    thrust_acc = small_case.vehicle.thrust_max_n / small_case.vehicle.mass_wet_kg
    assert deficit == pytest.approx(thrust_acc * 0.75 * 0.2 * (1.0 - math.exp(-2.5)), rel=1e-2)


def test_the_gimbal_slews_at_its_rate_limit(small_case):
    """A 10° step with T_d = 0.1 s asks for 100 °/s; limited to 20 °/s the gimbal is at 4° after 0.2 s."""
    limited = with_settings(small_case, ["truth.gimbal_rate_max_degps=20"])
    truth, free = Truth(limited, zero_draw(limited)), Truth(small_case, zero_draw(small_case))
    assert small_case.vehicle.gimbal_time_constant_s == 0.1
    start = state(truth, 500.0, 0.0, 0.5)
    z, _ = truth.fly(start, segment(0.2, 0.5, 10.0))
    z_free, _ = free.fly(start, segment(0.2, 0.5, 10.0))
    # the lag's own rate (10° - delta) / 0.1 s stays above 20 °/s while delta < 8°: limited all the way
    assert math.degrees(z[7]) == pytest.approx(4.0, abs=1e-6)
    assert math.degrees(z_free[7]) == pytest.approx(10.0 * (1.0 - math.exp(-2.0)), abs=1e-6)


def test_the_guidances_servo_model_slews_as_the_rate_limited_gimbal_does(small_case):
    """With ``guidance.gimbal_rate_max_degps`` the planner's gimbal is the saturating servo
    r tanh(e / (T_d r)) of the command error e: by hand, de/dt = -r tanh(e / (T_d r)) integrates to
    sinh(e / (2°)) = sinh(5) exp(-10 t / s) for the 10° step at 20 °/s, so the gimbal is at
    10° - 2° asinh(sinh(5) e^-2) = 3.9958° after 0.2 s, near the truth's clipped 4° and far from the lag's 8.65°."""
    case = with_settings(small_case, ["truth.gimbal_rate_max_degps=20", "guidance.gimbal_rate_max_degps=20"])
    problem, factors = planner_problem(case), NOMINAL_ESTIMATE
    start = state(Truth(case, zero_draw(case)), 500.0, 0.0, 0.5)[:8]
    pieces = [(0.2 / problem.scales.time_s / 40, np.array([0.5, math.radians(10.0)]))] * 40
    by_hand = 10.0 - 2.0 * math.asinh(math.sinh(5.0) * math.exp(-2.0))
    assert math.degrees(propagate(problem, factors, start, pieces)[7]) == pytest.approx(by_hand, abs=1e-6)
    assert by_hand == pytest.approx(4.0, abs=0.005)  # the truth's clip: 20 °/s x 0.2 s
    lag = math.degrees(propagate(planner_problem(small_case), factors, start, pieces)[7])
    assert lag == pytest.approx(10.0 * (1.0 - math.exp(-2.0)), abs=1e-6)


def test_thinner_air_raises_the_touchdown_speed_of_an_unpowered_fall(small_case):
    """Engine off, upright, from 1 km at 60 m/s: the truth against a 1-D fall integrated separately in SI."""
    height_m, scale_height_m = 1000.0, 2000.0
    aero, env = small_case.aero, small_case.environment
    mass = small_case.vehicle.mass_wet_kg

    def fall(h_scale):
        def rhs(_t, y):
            rho = env.air_density_kgm3 * (math.exp(-y[0] / h_scale) if h_scale else 1.0)
            return [y[1], -G + 0.5 * rho * aero.reference_area_m2 * aero.drag_coefficient * y[1] ** 2 / mass]

        ground = lambda _t, y: y[0]  # noqa: E731
        ground.terminal = True
        sol = solve_ivp(rhs, (0.0, 100.0), [height_m, -60.0], rtol=1e-11, atol=1e-9, events=ground)
        return -sol.y[1, -1], sol.t[-1]

    speeds = {}
    for h_scale in (0.0, scale_height_m):
        case = with_settings(small_case, [f"truth.density_scale_height_m={h_scale}"])
        truth = Truth(case, zero_draw(case))
        z, end_s = truth.fly(state(truth, height_m, -60.0, 0.0), segment(100.0, 0.0))
        speeds[h_scale] = -z[4] * truth.problem.scales.velocity_mps
        expected_speed, expected_time = fall(h_scale)
        assert speeds[h_scale] == pytest.approx(expected_speed, rel=1e-6)
        assert end_s == pytest.approx(expected_time, rel=1e-6)
    assert speeds[scale_height_m] > speeds[0.0] + 1.0  # m/s: the thinner air brakes less


def test_the_guidances_atmosphere_is_the_truths_thin_air_when_they_agree(small_case):
    """The planner's model with ``guidance.density_scale_height_m`` (RK4, numpy) flies the unpowered fall of
    the thin-air test as the truth does with the same scale height (DOP853), and CasADi's graph of it equals
    numpy's; with the constant density it does not."""

    h = 2000.0
    case = with_settings(small_case, [f"truth.density_scale_height_m={h}", f"guidance.density_scale_height_m={h}"])
    truth = Truth(case, zero_draw(case))
    start = state(truth, 1000.0, -60.0, 0.0)
    z, _ = truth.fly(start, segment(8.0, 0.0))
    problem, factors = planner_problem(case), NOMINAL_ESTIMATE
    pieces = [(8.0 / problem.scales.time_s / 400, np.array([0.0, 0.0]))] * 400
    s = problem.scales.state_si
    planned = propagate(problem, factors, start[:8], pieces)
    np.testing.assert_allclose(planned[:6] * s[:6], z[:6] * s[:6], atol=1e-6)  # m, m/s: RK4 at 20 ms
    constant = propagate(planner_problem(small_case), factors, start[:8], pieces)
    assert abs(constant[4] - planned[4]) * s[4] > 1.0  # m/s: the constant density brakes more
    x = ca.SX.sym("x", 8)
    graph = ca.Function("f", [x], [dynamics(x, [0.4, 0.01], problem.params, casadi_ops)])
    np.testing.assert_allclose(np.array(graph(start[:8])).ravel(), dynamics(start[:8], [0.4, 0.01], problem.params),
                               rtol=1e-12, atol=1e-15)  # fmt: skip


def test_the_steady_wind_grows_with_height_by_the_power_law(small_case):
    sheared = with_settings(small_case, ["truth.wind_shear_exponent=0.14285714285714285"])
    draw = dataclasses.replace(zero_draw(sheared), wind_mps=3.0)
    physics = Truth(sheared, draw).physics
    assert physics.steady_wind_mps(10.0) == pytest.approx(3.0, rel=1e-12)  # the drawn wind, at 10 m
    assert physics.steady_wind_mps(1280.0) == pytest.approx(6.0, rel=1e-12)  # 128^(1/7) = 2
    assert physics.steady_wind_mps(0.0) == 0.0 and physics.steady_wind_mps(-1.0) == 0.0
    uniform = Truth(small_case, draw).physics
    assert uniform.steady_wind_mps(1280.0) == uniform.steady_wind_mps(0.0) == 3.0


def test_a_flight_through_every_truth_effect_is_reflown_from_its_saved_data(small_case):
    realistic = with_settings(
        small_case,
        [
            "truth.throttle_time_constant_s=0.2",
            "truth.gimbal_rate_max_degps=20",
            "truth.density_scale_height_m=8500",
            "truth.wind_shear_exponent=0.143",
        ],
    )
    draw = dataclasses.replace(zero_draw(realistic), wind_mps=4.0, gimbal_misalignment_deg=0.2)
    spec = RunSpec(0, realistic, draw, methods=("open_loop",))
    flights = fly_methods(spec)
    landings = {"open_loop": touchdown(flights["truth"], flights["open_loop"], realistic)}
    document = run_document(spec, flights, landings)
    record = {
        **document["methods"]["open_loop"],
        "truth_case_toml": document["truth_case_toml"],
        "draw": document["draw"],
    }
    flown = np.array(flights["open_loop"].states).T
    np.testing.assert_allclose(refly(record), flown, rtol=0, atol=1e-9 * np.abs(flown).max())
    # the played-back optimum misses: the truth's physics alone, without any draw but the wind
    assert not landings["open_loop"]["landed"]


def test_the_planner_holds_the_vehicle_upright_over_its_last_stretch():
    """Case 1, K = 90, t_f = 20 s: without the stretch the optimum still turns at 4 °/s 0.2 s before t_f, so an
    early ground contact catches it rotating; the closed-loop planner's bounds hold nodes 88-90 (the last 0.5 s)
    within 1° and 1 °/s of upright."""
    import math

    from flipnlp.case import load_case
    from flipnlp.problem import build_problem, upright_nodes
    from flipnlp.solvers.nlp import shared_nlp
    from flipnlp.studies.closed_loop.nominal import planner_problem

    case = load_case("1")
    planner, paper = planner_problem(case), build_problem(case)
    assert case.guidance.upright_final_s == 0.5 and upright_nodes(planner) == 88  # ceil(90 (1 - 0.5 / 20))
    assert upright_nodes(paper) == 91  # the main job's problem is the paper's: no stretch
    s = planner.scales.state_si
    rates = {}
    for name, problem in (("planner", planner), ("paper", paper)):
        result = shared_nlp(problem).solve(problem=problem)
        assert result.converged
        rates[name] = np.degrees(np.abs(result.states[5, 88:]) * s[5])
        pitch_error = np.degrees(np.abs(result.states[2, 88:] - math.pi / 2))
        if name == "planner":
            assert np.all(pitch_error <= 1.0 + 1e-6) and np.all(rates[name] <= 1.0 + 1e-6)
    assert rates["paper"].max() > 3.0  # °/s: measured 4.3 at node 89
