"""The gimbal trim: the servo's offset from its commands, estimated from the gimbal's encoder.

The truth's servo drives the gimbal towards its command plus a misalignment ``e``
(``disturbance.gimbal_misalignment_deg``); the encoder reads the deflection it reached. Over each
interval the guidance's servo model (:func:`~flipnlp.model.dynamics.gimbal_rate`), flown from the
previous reading under the commands meant, says where the gimbal should be; the reading differs by
the offset's error ``e - ê`` times the model's sensitivity to it. A scalar Kalman filter on a
constant offset folds each interval in, and the flight computer sends every gimbal command minus
its estimate ``ê``: the gimbal then reaches the commands meant, and the planner's model (which has
no offset) holds again. Without a trim the feedback holds the offset with a standing deviation
(the descent's LQR has no integral action), and every filter reads the unexplained force and torque
as thrust, drag or wind.
"""

from __future__ import annotations

import math

import numpy as np

from flipnlp.model.backends import scalar_ops
from flipnlp.model.dynamics import gimbal_rate, rk4_step
from flipnlp.problem import Problem

STEP_RAD = 1e-4  # the offset's finite-difference step for the sensitivity [rad]
STEPS_PER_TIME_CONSTANT = 10  # the servo's RK4 steps per lag time constant: ~1e-6 of a move (the plans' are coarser)


class GimbalTrim:
    """The offset estimate ``ê`` [rad] (:attr:`offset`) of the module docstring.

    ``prior_deg``: the prior standard deviation of the offset [deg] (0: no trim, :attr:`offset` stays 0);
    ``noise_deg``: the reading's error against the servo model per interval [deg] (the encoder is
    exact: this is the model's error, e.g. a slew limit it has as a smooth saturation).
    """

    def __init__(self, problem: Problem, prior_deg: float, noise_deg: float):
        self.params = problem.params
        self.active = prior_deg > 0.0
        self.offset, self.variance = 0.0, math.radians(prior_deg) ** 2
        self.noise = math.radians(noise_deg) ** 2

    def _reached(self, gimbal: float, pieces: list, error: float) -> float:
        """The deflection [rad] reached from ``gimbal`` under the commands meant of ``(dt, u)`` pieces, with the
        servo driving towards each command plus ``error`` (the offset the trim has not taken out)."""

        def rate(delta, target):
            return gimbal_rate(target - delta, self.params, scalar_ops)

        for dt, u in pieces:
            steps = math.ceil(STEPS_PER_TIME_CONSTANT * dt / self.params.gimbal_time_constant)
            gimbal = rk4_step(rate, gimbal, float(u[1]) + error, dt, max(steps, 1))
        return gimbal

    def update(self, read_before: float, pieces: list, read_after: float) -> float:
        """Fold in one interval: the encoder's readings [rad] at its ends and the commands meant over it (``(dt, u)``
        pieces, non-dimensional time); return the offset estimate [rad]."""
        if not self.active or not pieces:
            return self.offset
        expected = self._reached(read_before, pieces, 0.0)
        sensitivity = (self._reached(read_before, pieces, STEP_RAD) - expected) / STEP_RAD
        gain = self.variance * sensitivity / (sensitivity**2 * self.variance + self.noise)
        self.offset += gain * (read_after - expected)
        self.variance *= 1.0 - gain * sensitivity
        return self.offset

    def sent(self, command: np.ndarray) -> np.ndarray:
        """The command to send for ``command`` meant (throttle, gimbal [rad]): its gimbal less the offset."""
        if not self.offset:
            return command
        return np.array([command[0], command[1] - self.offset])
