"""Navigation: what the guidance is told about the vehicle's state."""

from __future__ import annotations

import numpy as np

from flipnlp.studies.closed_loop.truth import Truth


def measure(x: np.ndarray, noise_nd: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The navigation's estimate of ``x``: Gaussian noise of ``noise_nd`` (8,) standard deviations added."""
    return x + noise_nd * rng.standard_normal(x.size) if np.any(noise_nd) else x.copy()


def navigation_noise(truth: Truth) -> np.ndarray:
    """Standard deviations of the measured state (8,), non-dimensional; mass and gimbal are exact."""
    d, scale = truth.case.disturbance, truth.problem.scales.state_si
    pos, vel = d.nav_position_m, d.nav_velocity_mps
    si = np.array([pos, pos, np.radians(d.nav_pitch_deg), vel, vel, np.radians(d.nav_pitch_rate_degps), 0.0, 0.0])
    return si / scale
