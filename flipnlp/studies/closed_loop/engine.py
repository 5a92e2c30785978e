"""The flight computer's model of its engine: the thrust follows the throttle command with a first-order lag.

The planner's model lets the thrust follow its command at once. When the truth's engine lags
(``truth.throttle_time_constant_s``), the guidance can still account for it where it flies the
model itself, the navigation filter's prediction, the factor estimator's measurement and the
latency predictor: :func:`delivered` turns the commands sent into the throttle the engine
delivered, from the guidance's own engine model (``guidance.engine_time_constant_s``, the
engine's characterised lag, not the truth's draw), tracked from the commands alone.
"""

from __future__ import annotations

import math

import numpy as np

PIECE_SHARE = 0.5  # delivered pieces last at most half the lag's time constant


def delivered(pieces: list, throttle: float, time_constant: float) -> tuple[list, float]:
    """The ``(dt, u)`` command pieces as the throttle delivered, from ``throttle`` at their start.

    Parameters
    ----------
    pieces
        ``(dt, u)`` commands, ``dt`` non-dimensional, ``u`` = (throttle [-], gimbal [rad]).
    throttle
        The engine's delivered throttle at the start [-]; NaN: at the first command.
    time_constant
        The lag's time constant, non-dimensional; 0: the engine follows at once (``pieces`` returned as given).

    Returns
    -------
    list, float
        Pieces at most ``PIECE_SHARE * time_constant`` long, each holding the delivered throttle's mean over
        it (exact for the first-order lag), and the delivered throttle at the end [-].
    """
    if not time_constant:
        return pieces, float(pieces[-1][1][0]) if pieces else throttle
    if pieces and math.isnan(throttle):
        throttle = float(pieces[0][1][0])  # the engine starts at its first command, as the truth's does
    out = []
    for dt, u in pieces:
        parts = max(1, math.ceil(dt / (PIECE_SHARE * time_constant)))
        h = dt / parts
        decay = math.exp(-h / time_constant)
        mean_share = time_constant / h * (1.0 - decay)  # of the gap to the command still open, averaged over h
        for _ in range(parts):
            gap = throttle - float(u[0])
            out.append((h, np.array([u[0] + gap * mean_share, u[1]])))
            throttle = float(u[0]) + gap * decay
    return out, throttle
