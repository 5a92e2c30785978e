"""What phases add to the NLP: a duration per phase, per-interval control bounds and the path constraints.

With ``[[phase]]`` tables every phase's duration ``T_p`` is a decision variable (bounded by its
``duration_min_s..max_s``; equal bounds fix it) and their sum lies within ``[time]``'s bounds. The
path limits are linear in the NLP's variables, so they stay exact:

- **gimbal rate**: the actual gimbal moves at :func:`~flipnlp.model.dynamics.gimbal_rate` of the command
  error ``δ_cmd − δ``, fastest at an interval's start (it then decays towards the held command), so
  ``|u_k − δ_k| ≤`` the error at that rate (``rate · T_d`` for the linear lag) bounds the whole interval;
  none where the vehicle's servo is never faster than the phase allows;
- **glide slope**: ``|x − x_pad| ≤ tan γ · (y − y_pad)`` at the phase's nodes (two rows per node);
- **tilt**: ``|θ − θ_about| ≤ tilt`` at the phase's nodes (variable bounds, in :meth:`FlipNlp.bounds`).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import gimbal_error_at_rate
from flipnlp.problem import Problem, interval_bounds, phase_nodes, phase_of, phase_shares


def durations_row(problem: Problem, phase_durations) -> ca.MX:
    """The K intervals' Δt (1, K): each phase's duration shared by its intervals (:func:`phase_shares`)."""
    return ca.DM(phase_shares(problem)).T * ca.vec(phase_durations[phase_of(problem).tolist()]).T


def path_constraints(problem: Problem, X, U, phase_durations, target) -> tuple[list, np.ndarray, np.ndarray]:
    """Rows of the phases' constraints and their lower and upper bounds: the total duration, the gimbal rate
    per interval, the glide slope per node (``target``: the non-dimensional target, a parameter)."""
    rows, lower, upper = [ca.sum1(phase_durations)], [problem.final_time_bounds[0]], [problem.final_time_bounds[1]]
    start = 0
    for ph, nodes in zip(problem.phases, phase_nodes(problem), strict=True):
        reach = gimbal_error_at_rate(ph.gimbal_rate_max, problem.params)
        if math.isfinite(reach):
            k = np.arange(start, start + ph.intervals)
            rows.append(ca.vec(U[1, k.tolist()] - X[7, k.tolist()]))
            lower += [-reach] * k.size
            upper += [reach] * k.size
        if math.isfinite(ph.glide_slope):
            across, height = X[0, nodes.tolist()] - target[0], X[1, nodes.tolist()] - target[1]
            rows += [ca.vec(across - ph.glide_slope * height), ca.vec(-across - ph.glide_slope * height)]
            lower += [-math.inf] * (2 * nodes.size)
            upper += [0.0] * (2 * nodes.size)
        start += ph.intervals
    return rows, np.array(lower), np.array(upper)


def phase_bounds(problem: Problem, lo: dict, hi: dict) -> None:
    """Per-interval control bounds, each phase's duration bounds and its tilt limit, into the bound blocks."""
    lo["U"][:], hi["U"][:] = interval_bounds(problem)
    for p, (ph, nodes) in enumerate(zip(problem.phases, phase_nodes(problem), strict=True)):
        lo["tf"][p], hi["tf"][p] = ph.duration_bounds
        if math.isfinite(ph.tilt_max):
            lo["X"][2, nodes] = np.maximum(lo["X"][2, nodes], ph.tilt_about - ph.tilt_max)
            hi["X"][2, nodes] = np.minimum(hi["X"][2, nodes], ph.tilt_about + ph.tilt_max)
