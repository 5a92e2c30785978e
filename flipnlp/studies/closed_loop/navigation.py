"""Navigation: what the guidance is told about the vehicle's state, and the filter between sensors and guidance.

:class:`Sensors` read the truth's position, pitch, velocity and pitch rate once per
re-plan interval with white noise of the ``[disturbance]`` table's ``nav_*`` standard
deviations plus a constant bias per run (drawn with the run, ``Draw.nav_bias``); the
gimbal's deflection is read exactly (its encoder) and the mass is not read at all.
:class:`NavigationFilter` is an extended Kalman filter on the 8 states: it predicts with
the planner's model (with the current factor estimate) under the commands sent, so
the mass is the commanded thrust's integral from the nominal wet mass, and corrects
with each reading. The bias is not estimated (no second sensor makes it observable):
it passes to the guidance, as it would in flight. With every ``nav_*`` at zero the
navigation is perfect: the guidance reads the truth (the ablation).
:class:`Imu` is the accelerometers: each interval's velocity change from the forces
other than gravity, which the factor estimator measures with ``guidance.estimation_imu``.
"""

from __future__ import annotations

import math

import numpy as np

from flipnlp.problem import Problem
from flipnlp.sections import Guidance
from flipnlp.studies.closed_loop.estimation import propagate
from flipnlp.studies.closed_loop.trim import GimbalTrim
from flipnlp.studies.closed_loop.truth import NAV_AXES, Truth

READ = slice(0, 6)  # x, y, pitch, vx, vy, pitch rate


def nav_scale(problem: Problem) -> np.ndarray:
    """SI over non-dimensional for the six read states, with angles in degrees (as the case file states them)."""
    s = problem.scales.state_si[READ].copy()
    s[[2, 5]] = np.degrees(s[[2, 5]])
    return s


class Sensors:
    """The run's navigation readings: ``read(x)`` = ``x[:6]`` + bias + white noise (non-dimensional)."""

    def __init__(self, truth: Truth):
        d, scale = truth.case.disturbance, nav_scale(truth.problem)
        pos, vel, pitch, rate = d.nav_position_m, d.nav_velocity_mps, d.nav_pitch_deg, d.nav_pitch_rate_degps
        self.sigma = np.array([pos, pos, pitch, vel, vel, rate]) / scale
        self.bias = np.array([truth.draw.nav_bias[name] for name in NAV_AXES]) / scale
        self.perfect = not (np.any(self.sigma) or np.any(self.bias))
        self.rng = np.random.default_rng(truth.draw.nav_seed)

    def read(self, x: np.ndarray) -> np.ndarray:
        """One reading of the truth's state ``x`` (8,): the six read states (6,)."""
        return x[READ] + self.bias + self.sigma * self.rng.standard_normal(6)


def rotated(v: np.ndarray, angle: float) -> np.ndarray:
    """The plane vector ``v`` (2,) turned by ``angle`` [rad] counter-clockwise."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class Imu:
    """The accelerometers' velocity increment over an interval (non-dimensional): the truth's change of velocity
    less gravity's, in body axes, with a constant bias per body axis (uniform in ± ``imu_accel_bias_mps2``, drawn
    per run) and white noise (``imu_velocity_random_walk`` per √s), resolved in the plane with the navigation's
    pitch: its error turns the increment."""

    def __init__(self, truth: Truth):
        d, s = truth.case.disturbance, truth.problem.scales
        self.rng = np.random.default_rng([truth.draw.nav_seed, 1])  # the readings' stream is the navigation's
        accel = s.velocity_mps / s.time_s
        self.bias = self.rng.uniform(-1.0, 1.0, 2) * d.imu_accel_bias_mps2 / accel
        self.walk = d.imu_velocity_random_walk / (s.velocity_mps / math.sqrt(s.time_s))
        self.gravity = truth.problem.params.gravity

    def increment(self, z0: np.ndarray, z1: np.ndarray, dt: float, pitch: float) -> np.ndarray:
        """The increment (2,) from the truth's states ``z0`` to ``z1`` over ``dt``, read with the navigation's
        mean ``pitch`` [rad] (the truth's mean pitch is the body's)."""
        specific = z1[3:5] - z0[3:5] + np.array([0.0, self.gravity * dt])
        body = rotated(specific, -0.5 * (z0[2] + z1[2]))
        body = body + self.bias * dt + self.walk * math.sqrt(dt) * self.rng.standard_normal(2)
        return rotated(body, pitch)


class NavigationFilter:
    """An extended Kalman filter on the state (8,), non-dimensional; the gimbal is read exactly.

    Process noise: white accelerations of ``guidance.nav_accel_noise_mps2`` per axis and
    ``guidance.nav_angular_accel_noise_degps2`` (the unmodelled forces: gusts, factor
    errors), integrated into position and pitch, and ``guidance.nav_mass_flow_noise_kgps``
    on the mass. Measurement noise: the sensors' white noise. Initial state: the first
    reading, the nominal wet mass (standard deviation ``mass_sigma_kg``) and the gimbal.
    With ``guidance.nav_mass_consider`` the mass is a consider state (Schmidt): its row of the
    gain is zero, so the readings never move it, and its covariance is still the one that gain
    leaves (Joseph's form holds for any gain): the model's errors cannot pass as mass.
    """

    def __init__(self, problem: Problem, guidance: Guidance, sigma: np.ndarray, mass_sigma_kg: float):
        s = problem.scales
        accel = guidance.nav_accel_noise_mps2 / (s.velocity_mps / s.time_s)
        angular = math.radians(guidance.nav_angular_accel_noise_degps2) / (s.state_si[5] / s.time_s)
        self.problem, self.R = problem, np.diag(np.maximum(sigma, 1e-12) ** 2)
        self.q = np.array([accel, accel, angular]) ** 2  # spectral densities of x, y, pitch's second derivatives
        self.q_mass = (guidance.nav_mass_flow_noise_kgps / (s.mass_kg / s.time_s)) ** 2
        self.mass_sigma = mass_sigma_kg / s.mass_kg
        self.mass_consider = guidance.nav_mass_consider
        self.x, self.P = None, None

    def start(self, reading: np.ndarray, gimbal: float) -> np.ndarray:
        """Initialise from the first reading and the read gimbal; return the estimate."""
        self.x = np.concatenate([reading, [self.problem.x0[6], gimbal]])
        self.P = np.zeros((8, 8))
        self.P[READ, READ] = self.R
        self.P[6, 6] = self.mass_sigma**2
        return self.x.copy()

    def process_noise(self, dt: float) -> np.ndarray:
        """``Q`` (8, 8) over ``dt``: white acceleration into (position, velocity) pairs, and the mass flow."""
        Q = np.zeros((8, 8))
        for axis, (pos, vel) in enumerate(((0, 3), (1, 4), (2, 5))):
            q = self.q[axis]
            Q[pos, pos], Q[vel, vel] = q * dt**3 / 3.0, q * dt
            Q[pos, vel] = Q[vel, pos] = q * dt**2 / 2.0
        Q[6, 6] = self.q_mass * dt
        return Q

    def predict(self, pieces: list, estimate: np.ndarray) -> None:
        """Fly the estimate ahead over the commanded ``(dt, u)`` pieces; grow the covariance."""

        def step(x):
            return propagate(self.problem, estimate, x, pieces)

        base = step(self.x)
        F = np.empty((8, 8))
        for j in range(8):
            h = 1e-7 * max(1.0, abs(self.x[j]))
            moved = self.x.copy()
            moved[j] += h
            F[:, j] = (step(moved) - base) / h
        self.x = base
        self.P = F @ self.P @ F.T + self.process_noise(sum(dt for dt, _ in pieces))

    def update(self, reading: np.ndarray, gimbal: float) -> np.ndarray:
        """Correct with one reading (6,) and the read gimbal (Joseph form); return the estimate."""
        H = np.zeros((6, 8))
        H[:, READ] = np.eye(6)
        S = H @ self.P @ H.T + self.R
        gain = np.linalg.solve(S, H @ self.P).T
        if self.mass_consider:  # the readings never move the mass; Joseph's form keeps P that gain's covariance
            gain[6, :] = 0.0
        self.x = self.x + gain @ (reading - self.x[READ])
        keep = np.eye(8) - gain @ H
        self.P = keep @ self.P @ keep.T + gain @ self.R @ gain.T
        self.x[7] = gimbal
        self.P[7, :] = self.P[:, 7] = 0.0
        return self.x.copy()


class Navigation:
    """What the guidance is told, once per interval: the filtered state (or the truth, when perfect).

    ``trim``: estimate the gimbal servo's offset from the encoder (:attr:`trim`, a
    :class:`~flipnlp.studies.closed_loop.trim.GimbalTrim` of ``guidance.gimbal_trim_prior_deg`` and
    ``gimbal_trim_noise_deg``; without it the trim stays at zero).
    """

    def __init__(self, truth: Truth, problem: Problem, guidance: Guidance, trim: bool = False):
        self.sensors = Sensors(truth)
        mass_sigma = truth.case.disturbance.mass_kg / math.sqrt(3.0)  # the draw's uniform spread
        self.filter = NavigationFilter(problem, guidance, self.sensors.sigma, max(mass_sigma, 1.0))
        prior = guidance.gimbal_trim_prior_deg if trim else 0.0
        self.trim = GimbalTrim(problem, prior, guidance.gimbal_trim_noise_deg)
        self.previous_reading, self.last_reading, self.gimbal = None, None, math.nan
        d, dt_s = truth.case.disturbance, guidance.replan_every_s
        self.imu = Imu(truth) if guidance.estimation_imu else None
        self.z, self.increment = None, None  # the truth's state at the last reading; the last interval's (Δv, dt)
        # what the factor estimator is told per velocity axis [m/s]: two readings' difference (:meth:`interval`)
        # has √2 one reading's white noise; the accelerometers' increment their white noise and bias
        imu_mps = math.hypot(d.imu_velocity_random_walk * math.sqrt(dt_s), d.imu_accel_bias_mps2 * dt_s / math.sqrt(3))
        self.interval_noise_mps = imu_mps if self.imu else math.sqrt(2.0) * d.nav_velocity_mps

    def start(self, z: np.ndarray) -> np.ndarray:
        """The first estimate, from the truth's initial state ``z``."""
        self.gimbal, self.z = float(z[7]), z
        if self.sensors.perfect:
            return z[:8].copy()
        self.last_reading = self.sensors.read(z)
        return self.filter.start(self.last_reading, self.gimbal)

    def step(self, z: np.ndarray, pieces: list, estimate: np.ndarray) -> np.ndarray:
        """The estimate after flying ``pieces`` (the commands meant), read at the truth's state ``z``."""
        before, self.gimbal = self.gimbal, float(z[7])
        self.trim.update(before, pieces, self.gimbal)
        if self.sensors.perfect:
            return z[:8].copy()
        pitch = self.filter.x[2]
        self.filter.predict(pieces, estimate)
        self.previous_reading, self.last_reading = self.last_reading, self.sensors.read(z)
        x = self.filter.update(self.last_reading, self.gimbal)
        if self.imu is not None:
            dt = sum(piece[0] for piece in pieces)
            self.increment = self.imu.increment(self.z, z, dt, 0.5 * (pitch + x[2])), dt
        self.z = z
        return x

    def interval(self, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The last interval's two ends as the factor estimator measures them: the estimates ``start`` and ``end``
        (8,) with their read states replaced by the readings taken there (unchanged when navigation is perfect).

        Raw readings at both ends, not the filtered start: the filter predicts with the factor estimate, so a
        residual measured from its state would partly compare the estimate with itself, and its error is
        correlated with the readings before. Two readings' difference carries √2 the white noise of one
        (:attr:`interval_noise_mps`, what the factor estimator is told), and their common bias cancels.
        With the accelerometers (:class:`Imu`) the end's velocity is the start reading's plus their increment
        and gravity's: the estimator then compares the forces' velocity change with the model's.
        """
        if self.previous_reading is None:
            return start, end
        start, end = start.copy(), end.copy()
        start[READ], end[READ] = self.previous_reading, self.last_reading
        if self.increment is not None:
            dv, dt = self.increment
            end[3:5] = start[3:5] + dv - np.array([0.0, self.imu.gravity * dt])
        return start, end
