"""Dispersions of the initial state: the ``[sweep]`` half-widths, and an initial state moved by one draw of them
(the sweep's samples and the closed loop's initial-state disturbance share them)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flipnlp.case import Case
from flipnlp.sections import Initial

DISPERSIONS = ("d_speed_mps", "d_flight_path_deg", "d_pitch_deg", "d_pitch_rate_degps", "d_x_m", "d_y_m")


def offset_initial(initial: Initial, offsets: dict) -> Initial:
    """``initial`` moved by :data:`DISPERSIONS` offsets: speed and flight-path angle, pitch, rate, position."""
    vx, vy = initial.velocity_mps
    speed = math.hypot(vx, vy) + offsets["d_speed_mps"]
    gamma = math.atan2(vy, vx) + math.radians(offsets["d_flight_path_deg"])
    return dataclasses.replace(
        initial,
        position_m=(initial.position_m[0] + offsets["d_x_m"], initial.position_m[1] + offsets["d_y_m"]),
        velocity_mps=(speed * math.cos(gamma), speed * math.sin(gamma)),
        pitch_deg=initial.pitch_deg + offsets["d_pitch_deg"],
        pitch_rate_degps=initial.pitch_rate_degps + offsets["d_pitch_rate_degps"],
    )


def initial_half_widths(case: Case) -> np.ndarray:
    """The ``[sweep]`` half-widths in the order of :data:`DISPERSIONS`."""
    w = case.sweep
    return np.array([w.speed_mps, w.flight_path_deg, w.pitch_deg, w.pitch_rate_degps, w.position_m, w.position_m])
