"""What the guidance believes about the vehicle: the planner's model with estimated factors, flown ahead.

:data:`ESTIMATED` names the unknowns (thrust factor, aerodynamic factor, horizontal
wind, the aerodynamics' blend towards a crossflow body); :func:`planner_parameters`
applies them to the planner's model and :func:`propagate` flies that model (RK4, the
case's substeps) over commanded pieces. :class:`FactorEstimator` is the Kalman filter
that estimates them in flight; the guidance uses :func:`propagate` again to predict
the state at the time a new plan will be applied.
"""

from __future__ import annotations

import math

import numpy as np

from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import MODEL_PARAMETERS, dynamics, model_parameter_values, rk4_step, with_model_parameters
from flipnlp.problem import Problem
from flipnlp.sections import Guidance

ESTIMATED = ("thrust_factor", "aero_factor", "wind_x_mps", "crossflow", "axial_ratio")
"""What the guidance estimates: thrust and aerodynamic forces over their nominal values [-], horizontal wind
[m/s], and the blend of the aerodynamics towards a crossflow body with its axial ratio
(:func:`~flipnlp.model.dynamics.crossflow_correction`) [-]."""
NOMINAL_ESTIMATE = np.array([1.0, 1.0, 0.0, 0.0, 0.0])  # the planner's model as it is
FACTOR_RANGE = (0.5, 1.5)  # the thrust and aerodynamic factors a hypothesis may take [-]
SHAPE_RANGE = np.array([[0.0, -0.95], [1.0, 1.0]])  # the blend (0-1) and axial ratio (an axial force > 0) [-]


def planner_parameters(problem: Problem, estimate: np.ndarray):
    """``problem``'s model parameters with an :data:`ESTIMATED` vector applied."""
    theta = model_parameter_values(problem.params)
    theta[0] *= estimate[0]
    theta[3] *= estimate[1]
    theta[4] = estimate[2] / problem.scales.velocity_mps
    theta[MODEL_PARAMETERS.index("crossflow") :] = estimate[3:]
    return with_model_parameters(problem.params, theta)


def propagate(problem: Problem, estimate: np.ndarray, x: np.ndarray, pieces: list) -> np.ndarray:
    """The planner's model with ``estimate`` flown from ``x`` over ``(dt, u)`` pieces (non-dimensional, RK4)."""
    params = planner_parameters(problem, estimate)
    for dt, u in pieces:
        x = rk4_step(lambda xi, ui: dynamics(xi, ui, params, numpy_ops), x, u, dt, problem.substeps)
    return x


class FactorEstimator:
    """A Kalman filter on the thrust and aerodynamic factors, the horizontal wind and the aerodynamics' shape.

    The estimate (:data:`ESTIMATED`) follows a random walk of ``drift`` per
    square-root second (the wind: ``drift`` times its prior; the shape: the
    aerodynamic factor's) from a prior of standard deviation ``prior`` around 1
    (the wind ``wind_prior_mps`` around 0, the crossflow blend and axial ratio
    ``estimation_shape_prior`` around 0 when the planner's problem has them free,
    ``aero_shape_free``; else they stay 0: the planner's drag).
    Each flown interval is one measurement: the read end velocity (and, with
    ``mass_read``, mass) against the planner's model flown from the navigation's
    start reading under the commands actually sent (:func:`propagate`), linearised
    at the current estimate by finite differences, with ``noise_mps`` standard
    deviation per velocity axis (navigation noise and unmodelled forces such as
    gusts) and ``noise_kg`` on the mass. A mass reading separates the thrust
    factor from the drag (in the belly-flop the engine pushes along the same
    horizontal line as a head- or tailwind's drag); without it, only their
    different dependence on throttle and speed does.
    """

    MEASURED = (3, 4, 6)  # vx, vy, mass

    def __init__(self, problem: Problem, guidance: Guidance, noise_mps: float, mass_read: bool = True):
        self.problem, g = problem, guidance
        s = problem.scales
        v_noise = noise_mps / s.velocity_mps
        self.measured = list(self.MEASURED if mass_read else self.MEASURED[:2])  # without a mass reading: vx, vy
        self.noise = np.array([v_noise, v_noise, g.estimation_noise_kg / s.mass_kg])[: len(self.measured)]
        shape = g.estimation_shape_prior if problem.params.aero_shape_free else 0.0  # else the solver ignores it
        shape_drift = g.estimation_aero_drift if shape > 0 else 0.0
        wind_drift = g.estimation_drift * g.estimation_wind_mps
        self.drift = np.array([g.estimation_drift, g.estimation_aero_drift, wind_drift, shape_drift, shape_drift])
        self.estimate = NOMINAL_ESTIMATE.copy()
        self.prior_std = np.array([g.estimation_prior, g.estimation_prior, g.estimation_wind_mps, shape, shape])
        self.covariance = np.diag(self.prior_std**2)
        self.estimated = np.flatnonzero((self.prior_std > 0) | (self.drift > 0))  # the others' columns of H are 0
        self.measurements = 0

    def _predict(self, estimate: np.ndarray, x: np.ndarray, pieces: list) -> np.ndarray:
        return propagate(self.problem, estimate, x, pieces)[self.measured]

    def update(self, duration_s: float, x_start: np.ndarray, pieces: list, x_end: np.ndarray) -> np.ndarray:
        """Fold in one measured interval (states non-dimensional, ``(dt, u)`` pieces); return the estimate."""
        steps = np.diag([1e-4, 1e-4, 1e-2, 1e-4, 1e-4])
        base = self._predict(self.estimate, x_start, pieces)
        H = np.zeros((len(self.measured), len(ESTIMATED)))
        for i in self.estimated:  # finite differences, only along what is estimated (a fixed shape stays 0)
            H[:, i] = (self._predict(self.estimate + steps[i], x_start, pieces) - base) / steps[i, i]
        P = self.covariance + np.diag(self.drift**2) * duration_s
        S = H @ P @ H.T + np.diag(self.noise**2)
        gain = P @ H.T @ np.linalg.inv(S)
        self.estimate = self.estimate + gain @ (x_end[self.measured] - base)
        self.estimate = in_range(self.estimate)
        self.covariance = (np.eye(len(ESTIMATED)) - gain @ H) @ P
        self.measurements += 1
        return self.estimate

    def alternative(self, x: np.ndarray, sigmas: float) -> np.ndarray | None:
        """The estimate moved ``sigmas`` standard deviations along its least-certain direction, to the side
        where the wind opposes the horizontal velocity of ``x``: the same drag now, more as the vehicle slows.
        Kept in range (:func:`in_range`), as the estimate is.
        None before the first measurement (every direction is as uncertain as the prior)."""
        if not self.measurements:
            return None
        prior = np.where(self.prior_std > 0, self.prior_std, 1.0)  # directions in prior standard deviations
        variances, directions = np.linalg.eigh(self.covariance / np.outer(prior, prior))
        step = sigmas * math.sqrt(variances[-1]) * directions[:, -1] * prior
        return in_range(self.estimate + (step if step[2] * x[3] < 0 else -step))


def in_range(estimate: np.ndarray) -> np.ndarray:
    """``estimate`` with its factors in :data:`FACTOR_RANGE` and its shape in :data:`SHAPE_RANGE`."""
    return np.concatenate([np.clip(estimate[:2], *FACTOR_RANGE), estimate[2:3], np.clip(estimate[3:], *SHAPE_RANGE)])
