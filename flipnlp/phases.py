"""Phases: stretches of one flight with their own grid, duration bounds, thrust range and path limits.

A case's ``[[phase]]`` tables (SI, :class:`flipnlp.sections.Phase`) become
:class:`PhaseSpec` objects, non-dimensional, on the :class:`~flipnlp.problem.Problem`.
Intervals are numbered through the phases in order; phase ``p`` owns its
``intervals`` and the nodes from its first interval's start to its last one's
end (so the node between two phases belongs to both: the state is continuous
there, and both phases' node limits hold). A case without ``[[phase]]`` tables
has no specs: one phase, the vehicle's limits and ``[time]``'s grid.

The thrust range of a phase is ``engines`` times the vehicle's one-engine range
(``vehicle.throttle_min..max`` of ``thrust_max_n``); the model's full thrust is
that of the most engines any phase lights, and each phase's throttle bounds are
fractions of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flipnlp.case import Case

OFF = math.inf  # a path limit a phase does not have


@dataclass(frozen=True)
class PhaseSpec:
    """One phase, non-dimensional (time in ``L/V``, angles in rad)."""

    name: str
    intervals: int
    duration: float  # the initial guess
    duration_bounds: tuple[float, float]
    throttle_bounds: tuple[float, float]  # fractions of the model's full thrust
    exhaust_factor: float  # the phase's I_sp over the vehicle's
    gimbal_max: float
    gimbal_rate_max: float  # of the actual gimbal, rad per time unit (OFF)
    tilt_max: float  # from tilt_about, at the phase's nodes (OFF)
    tilt_about: float  # rad
    glide_slope: float  # tan of the cone's half angle from the vertical above the pad (OFF)


def engines_max(case: Case) -> float:
    """The most engines any phase lights (1 without phases): the model's full thrust is this many engines'."""
    return max((ph.engines for ph in case.phase), default=1.0)


def phase_specs(case: Case, time_s: float) -> tuple[PhaseSpec, ...]:
    """The case's ``[[phase]]`` tables as :class:`PhaseSpec` (``time_s``: the time reference [s])."""
    v, most = case.vehicle, engines_max(case)

    def limit(value: float, scale: float) -> float:
        return value * scale if value > 0 else OFF

    return tuple(
        PhaseSpec(
            name=ph.name,
            intervals=ph.intervals,
            duration=ph.duration_s / time_s,
            duration_bounds=(ph.duration_min_s / time_s, ph.duration_max_s / time_s),
            throttle_bounds=(ph.engines / most * v.throttle_min, ph.engines / most * v.throttle_max),
            exhaust_factor=ph.isp_s / v.isp_s,
            gimbal_max=math.radians(ph.gimbal_max_deg),
            gimbal_rate_max=limit(ph.gimbal_rate_max_degps, math.radians(1.0) * time_s),
            tilt_max=limit(ph.tilt_max_deg, math.radians(1.0)),
            tilt_about=math.radians(ph.tilt_about_deg),
            glide_slope=math.tan(math.radians(ph.glide_slope_deg)) if ph.glide_slope_deg > 0 else OFF,
        )
        for ph in case.phase
    )


def phase_grid(phases: tuple[PhaseSpec, ...], durations) -> np.ndarray:
    """Interval shares of the total time (K,) for phase ``durations``, each phase's intervals equal."""
    durations = np.asarray(durations, float)
    total = float(np.sum(durations))
    pieces = [np.full(ph.intervals, d / ph.intervals / total) for ph, d in zip(phases, durations, strict=True)]
    return np.concatenate(pieces)
