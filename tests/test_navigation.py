"""The navigation filter: consistent with its own covariance, the mass kept from the commanded thrust alone,
readings with their stated noise and bias."""

import dataclasses
import itertools

import numpy as np
import pytest
from scipy.stats import chi2

from flipnlp.case import with_settings
from flipnlp.studies.closed_loop.estimation import NOMINAL_ESTIMATE, propagate
from flipnlp.studies.closed_loop.navigation import Navigation, NavigationFilter, Sensors
from flipnlp.studies.closed_loop.nominal import nominal_plan
from flipnlp.studies.closed_loop.truth import NAV_AXES, Truth, draw_disturbances, zero_draw

IMU_KEYS = ("imu_accel_bias_mps2", "imu_velocity_random_walk")
REALISTIC = [
    "disturbance.nav_position_m=0.5",
    "disturbance.nav_velocity_mps=0.05",
    "disturbance.nav_pitch_deg=0.1",
    "disturbance.nav_pitch_rate_degps=0.05",
]


def test_the_filter_error_lies_within_its_covariance(small_case):
    """A synthetic truth that is the filter's own process model (the planner's RK4 plus white noise of the
    filter's Q) read with the sensors' white noise: the normalised estimation error squared, averaged over
    5 runs of 20 s (80 readings each), lies inside its two-sided 99 % chi-square bounds (7 states: the gimbal
    is read exactly)."""
    case = with_settings(small_case, REALISTIC)
    plan, planner = nominal_plan(small_case)
    problem, ts = planner.problem, planner.problem.scales.time_s
    sensors = Sensors(Truth(case, zero_draw(case)))
    runs, steps, n = 5, 80, 7
    nees, mass_ratio = [], []
    for run in range(runs):
        rng = np.random.default_rng(100 + run)
        nav = NavigationFilter(problem, case.guidance, sensors.sigma, mass_sigma_kg=300.0)
        x = problem.x0.copy()
        x[6] += 300.0 / problem.scales.mass_kg * rng.standard_normal()  # the mass's prior error
        estimate = nav.start(x[:6] + sensors.sigma * rng.standard_normal(6), x[7])
        for k in range(steps):
            pieces = plan.pieces(0.25 * k, 0.25 * (k + 1), ts)
            Q = nav.process_noise(sum(dt for dt, _ in pieces))
            x = propagate(problem, NOMINAL_ESTIMATE, x, pieces)
            keep = [i for i in range(8) if Q[i, i] > 0]
            x[keep] += np.linalg.cholesky(Q[np.ix_(keep, keep)]) @ rng.standard_normal(len(keep))
            nav.predict(pieces, NOMINAL_ESTIMATE)
            estimate = nav.update(x[:6] + sensors.sigma * rng.standard_normal(6), x[7])
            error = (estimate - x)[:n]
            nees.append(error @ np.linalg.solve(nav.P[:n, :n], error))
            mass_ratio.append(abs(error[6]) / np.sqrt(nav.P[6, 6]))
    dof = runs * steps * n
    low, high = chi2.ppf(0.005, dof) / (runs * steps), chi2.ppf(0.995, dof) / (runs * steps)
    assert low <= np.mean(nees) <= high, (low, np.mean(nees), high)
    # the mass is never read: its error stays within 4 of its own standard deviations throughout
    assert max(mass_ratio) < 4.0


def test_without_a_mass_reading_the_mass_follows_the_commanded_thrust(small_case):
    """Noise-free readings of a calm flight: the filter's mass is the nominal wet mass less the commanded
    burn (the planner's model), within the truth-vs-RK4 difference of kilograms, and its variance never
    falls to zero (no reading tells it)."""
    case = with_settings(small_case, REALISTIC)
    plan, planner = nominal_plan(small_case)
    truth = Truth(small_case, zero_draw(small_case))
    from flipnlp.studies.closed_loop.flight import Flight, fly

    navigation = Navigation(Truth(case, zero_draw(case)), planner.problem, case.guidance)
    navigation.sensors.sigma = np.full(6, 1e-9)  # exact readings, the filter unchanged
    flight = Flight("open_loop")
    z = flight.start(truth)
    estimate = navigation.start(z)
    for k in range(int(plan.duration_s / 0.25)):
        z, flown = fly(truth, flight, z, 0.25 * k, 0.25 * (k + 1), plan)
        estimate = navigation.step(z, flown, NOMINAL_ESTIMATE)
    s = planner.problem.scales
    assert (estimate[6] - z[6]) * s.mass_kg == pytest.approx(0.0, abs=5.0)  # kg, of a 8.6 t burn
    assert navigation.filter.P[6, 6] * s.mass_kg**2 > 1.0


def test_the_readings_carry_the_drawn_bias_and_the_stated_noise(small_case):
    case = with_settings(small_case, [*REALISTIC, "disturbance.nav_position_bias_m=0.3"])
    draw = draw_disturbances(case, np.random.default_rng(4))
    assert abs(draw.nav_bias["y_m"]) <= 0.3 and draw.nav_bias["y_m"] != 0.0 and draw.nav_bias["vx_mps"] == 0.0
    truth = Truth(case, draw)
    sensors = Sensors(truth)
    x = truth.problem.x0
    readings = np.array([sensors.read(x) for _ in range(4000)])
    scale = truth.problem.scales.state_si[:2]
    mean_error = (readings[:, :2] - x[:2]).mean(axis=0) * scale
    spread = (readings[:, :2] - x[:2]).std(axis=0) * scale
    # 4000 readings: the mean within 4 standard errors (0.5 m / sqrt(4000) = 8 mm) of the bias
    np.testing.assert_allclose(mean_error, [draw.nav_bias["x_m"], draw.nav_bias["y_m"]], atol=4 * 0.5 / 63.2)
    np.testing.assert_allclose(spread, 0.5, rtol=0.05)
    assert set(draw.nav_bias) == set(NAV_AXES)
    perfect = Sensors(Truth(small_case, dataclasses.replace(zero_draw(small_case))))
    assert perfect.perfect and not sensors.perfect


def test_the_factor_estimator_measures_each_interval_between_two_readings(small_case, monkeypatch):
    """In a closed-loop flight with navigation noise, every interval the factor estimator folds in starts at the
    reading that ended the interval before (not at the filter's estimate there) and ends at the next reading, and
    the estimator is told √2 one reading's velocity noise (a difference of two readings). With perfect
    navigation the interval's ends are the states themselves."""
    from flipnlp.studies.closed_loop.estimation import FactorEstimator
    from flipnlp.studies.closed_loop.guidance import fly_closed_loop

    case = with_settings(small_case, REALISTIC)
    plan, planner = nominal_plan(case)
    real, intervals, noises = FactorEstimator.update, [], []

    def recording(self, duration_s, x_start, pieces, x_end):
        intervals.append((x_start.copy(), x_end.copy()))
        noises.append(self.noise[0] * planner.problem.scales.velocity_mps)
        return real(self, duration_s, x_start, pieces, x_end)

    monkeypatch.setattr(FactorEstimator, "update", recording)
    fly_closed_loop(Truth(case, zero_draw(case)), planner, plan, estimate=True, reserve=0.05)
    assert len(intervals) > 10
    for (_, end), (start, _) in itertools.pairwise(intervals):
        np.testing.assert_array_equal(start[:6], end[:6])  # the same reading closes one interval, opens the next
    assert noises[0] == pytest.approx(np.sqrt(2.0) * 0.05, rel=1e-12)  # m/s; above estimation_noise_mps (0.05)
    perfect = Navigation(Truth(small_case, zero_draw(small_case)), planner.problem, small_case.guidance)
    a, b = np.arange(8.0), np.arange(8.0) + 1.0
    assert all(x is y for x, y in zip(perfect.interval(a, b), (a, b), strict=True))


def fly_with_a_wrong_model(case, wrong: np.ndarray, consider: bool) -> tuple[float, float, np.ndarray]:
    """The nominal of ``case``'s planner flown in the planner's model (the truth) and read exactly, while the
    filter predicts with the factors ``wrong``: the filter's final mass [kg], its largest mass correction by one
    reading [kg] and its final covariance."""
    plan, planner = nominal_plan(case)
    problem, ts, kg = planner.problem, planner.problem.scales.time_s, planner.problem.scales.mass_kg
    navigating = with_settings(case, [*REALISTIC, f"guidance.nav_mass_consider={str(consider).lower()}"])
    sensors = Sensors(Truth(navigating, zero_draw(navigating)))
    nav = NavigationFilter(problem, navigating.guidance, sensors.sigma, mass_sigma_kg=300.0)
    x = problem.x0.copy()
    nav.start(x[:6], x[7])
    largest = 0.0
    for k in range(int(plan.duration_s / 0.25)):
        pieces = plan.pieces(0.25 * k, 0.25 * (k + 1), ts)
        x = propagate(problem, NOMINAL_ESTIMATE, x, pieces)
        nav.predict(pieces, wrong)
        before = nav.x[6]
        nav.update(x[:6], x[7])
        largest = max(largest, abs(nav.x[6] - before) * kg)
    assert x[6] * kg == pytest.approx(burnt_by_hand(plan, planner.problem), abs=1e-6)  # one thrust factor: the same
    return nav.x[6] * kg, largest, nav.P


def burnt_by_hand(plan, problem) -> float:
    """The wet mass less ``plan``'s commanded burn [kg], summed from its throttle pieces (RK4 is exact for a mass
    rate that is constant over a piece)."""
    p, s = problem.params, problem.scales
    burn = sum(dt * u[0] * p.thrust_max / p.exhaust_velocity for dt, u in plan.pieces(0.0, plan.duration_s, s.time_s))
    return (problem.x0[6] - burn) * s.mass_kg


@pytest.mark.parametrize("consider", [False, True])
def test_a_consider_mass_is_the_commanded_burn_whatever_the_model_gets_wrong(small_case, consider):
    """The filter's model has 30 % more drag than the truth (the mismatch's kind of error): readings then pull the
    corrected mass by hundreds of kilograms per interval (measured: up to 391 kg; it ends 6.45 t heavy), while the
    consider mass is the wet mass less the commanded burn, summed by hand, and its variance stays positive."""
    mass_kg, largest_kg, P = fly_with_a_wrong_model(small_case, np.array([1.0, 1.3, 0.0, 0.0, 0.0]), consider)
    plan, planner = nominal_plan(small_case)
    by_hand_kg = burnt_by_hand(plan, planner.problem)
    if consider:
        assert largest_kg == 0.0 and mass_kg == pytest.approx(by_hand_kg, abs=1e-6)
        assert P[6, 6] > 0 and np.all(np.linalg.eigvalsh(0.5 * (P + P.T)) > -1e-15)
    else:
        assert largest_kg > 100.0 and mass_kg - by_hand_kg > 1000.0  # bounds far inside the measured 391 and 6454


def test_the_accelerometers_read_the_forces_velocity_change_in_body_axes(small_case):
    """The increment is the velocity change less gravity's, worked out by hand: exact without errors; turned by the
    navigation's pitch error; with the drawn bias along the body's axes; with white noise of the stated walk."""
    from flipnlp.studies.closed_loop.navigation import Imu

    exact = with_settings(small_case, [f"disturbance.{key}=0" for key in IMU_KEYS])
    truth = Truth(exact, zero_draw(exact))
    imu, g = Imu(truth), truth.problem.params.gravity
    assert imu.bias.tolist() == [0.0, 0.0] and imu.walk == 0.0
    z0, z1, dt = np.arange(8.0) / 10.0, np.arange(8.0) / 7.0, 0.3
    truth_dv = np.array([z1[3] - z0[3], z1[4] - z0[4] + g * dt])
    body_pitch = 0.5 * (z0[2] + z1[2])
    np.testing.assert_allclose(imu.increment(z0, z1, dt, body_pitch), truth_dv, rtol=1e-12)
    c, s = np.cos(0.01), np.sin(0.01)  # the navigation's pitch 0.01 rad above the body's
    turned = [c * truth_dv[0] - s * truth_dv[1], s * truth_dv[0] + c * truth_dv[1]]
    np.testing.assert_allclose(imu.increment(z0, z1, dt, body_pitch + 0.01), turned, rtol=1e-12)
    biased = with_settings(exact, ["disturbance.imu_accel_bias_mps2=0.02"])
    imu = Imu(Truth(biased, draw_disturbances(biased, np.random.default_rng(3))))
    scale = truth.problem.scales.velocity_mps / truth.problem.scales.time_s
    assert np.all(np.abs(imu.bias * scale) <= 0.02) and np.all(imu.bias != 0.0)
    c, s = np.cos(body_pitch), np.sin(body_pitch)  # the body's bias resolved in the plane
    b = imu.bias * dt
    np.testing.assert_allclose(imu.increment(z0, z1, dt, body_pitch) - truth_dv,
                               [c * b[0] - s * b[1], s * b[0] + c * b[1]], rtol=1e-9)  # fmt: skip
    noisy = with_settings(exact, ["disturbance.imu_velocity_random_walk=0.002"])
    imu = Imu(Truth(noisy, zero_draw(noisy)))
    errors = np.array([imu.increment(z0, z1, dt, body_pitch) - truth_dv for _ in range(4000)])
    speed = truth.problem.scales.velocity_mps
    # 4000 increments: their spread within 5 % (4 standard errors of a standard deviation) of 0.002 sqrt(dt [s])
    np.testing.assert_allclose(errors.std(axis=0) * speed, 0.002 * np.sqrt(dt * truth.problem.scales.time_s), rtol=0.05)


def test_with_the_accelerometers_an_interval_ends_at_the_start_reading_plus_their_increment(small_case):
    """Velocity readings with 0.05 m/s noise and error-free accelerometers: the interval the factor estimator
    measures changes velocity exactly as the truth did (its forces and gravity), where the two readings' difference
    carries their noise; the estimator is told the accelerometers' noise (here 0), not the readings'."""
    exact = [f"disturbance.{key}=0" for key in IMU_KEYS]
    case = with_settings(small_case, [*exact, "disturbance.nav_velocity_mps=0.05", "guidance.estimation_imu=true"])
    plan, planner = nominal_plan(case)
    problem, ts = planner.problem, planner.problem.scales.time_s
    truth = Truth(case, zero_draw(case))  # the planner's model: propagate flies the truth
    navigation = Navigation(truth, problem, case.guidance)
    assert navigation.interval_noise_mps == 0.0
    states = [np.append(problem.x0, np.nan)]
    estimate = navigation.start(states[0])
    for k in range(2):
        pieces = plan.pieces(0.25 * k, 0.25 * (k + 1), ts)
        states.append(np.append(propagate(problem, NOMINAL_ESTIMATE, states[-1][:8], pieces), np.nan))
        previous, estimate = estimate, navigation.step(states[-1], pieces, NOMINAL_ESTIMATE)
    start, end = navigation.interval(previous, estimate)
    # the pitch is read exactly (the filter's 1e-12 floor on its noise): the increment is not turned
    np.testing.assert_allclose(end[3:5] - start[3:5], states[2][3:5] - states[1][3:5], rtol=1e-9, atol=1e-12)
    read = navigation.last_reading[3:5] - navigation.previous_reading[3:5]
    assert np.max(np.abs(read - (states[2][3:5] - states[1][3:5]))) * problem.scales.velocity_mps > 1e-3
