"""The paper's loss, written once for every backend: the control map, the RK4 rollout, the penalties.

Adam's decision variables are the raw K×2 sequence ``z``; the controls are a
smooth map of it onto the actuator box (``u = mid + half·tanh z``), so
throttle and gimbal limits hold by construction. The loss is the NLP
objective plus penalties on the terminal error (in units of the case
tolerances) and on flying below the pad or below the dry mass. numpy, torch
(:mod:`flipnlp.solvers.adam_torch`) and CasADi (:mod:`flipnlp.solvers.adam`) evaluate these
same functions.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from flipnlp.model.backends import ops_for
from flipnlp.model.dynamics import dynamics, rk4_step
from flipnlp.problem import Problem, objective

if TYPE_CHECKING:
    from flipnlp.solvers.adam_settings import AdamSettings


def raw_scale(problem: Problem, thrust_max=None) -> list:
    """Scale of ``z`` so that, at the centre of the box, one unit of ``z`` is one
    unit of the paper's non-dimensional control (thrust in ``M V²/L``, gimbal
    in rad); the paper's learning rates then keep their meaning. ``thrust_max``
    (default: the problem's) may be a symbol."""
    half = 0.5 * (problem.control_upper - problem.control_lower)
    thrust_max = problem.params.thrust_max if thrust_max is None else thrust_max
    return [half[0] * thrust_max, half[1]]


def controls_from_raw(z, problem: Problem, ops=None, thrust_max=None):
    """Map raw parameters ``z`` (2, K) smoothly into the actuator box."""
    ops = ops or ops_for(z)
    lo, hi = problem.control_lower, problem.control_upper
    mid, half, c = 0.5 * (lo + hi), 0.5 * (hi - lo), raw_scale(problem, thrust_max)
    return ops.stack([mid[i] + half[i] * ops.tanh(z[i, :] / c[i]) for i in range(2)])


def raw_from_controls(controls: np.ndarray, problem: Problem) -> np.ndarray:
    """Inverse of :func:`controls_from_raw` (controls clipped just inside the box)."""
    lo, hi = problem.control_lower[:, None], problem.control_upper[:, None]
    s = np.clip((2.0 * controls - (lo + hi)) / (hi - lo), -1 + 1e-9, 1 - 1e-9)
    return np.asarray(raw_scale(problem))[:, None] * np.arctanh(s)


def rollout(problem: Problem, controls, dt, ops=None):
    """States x_0..x_K as one (8, K+1) array of the RK4 map under zero-order-hold controls."""
    ops = ops or ops_for(controls)
    p = problem.params
    f = lambda x, u: dynamics(x, u, p, ops)  # noqa: E731
    states = [ops.array(problem.x0, like=controls)]
    for k in range(controls.shape[1]):
        states.append(rk4_step(f, states[-1], controls[:, k], dt, problem.substeps))
    return ops.columns(states)


def penalty_loss(states, controls, dt, problem: Problem, settings: AdamSettings, ops=None, target=None):
    """NLP objective + terminal and path penalties (the Adam loss).

    ``states`` (8, K+1) and ``controls`` (2, K) in any backend; ``target``
    defaults to the problem's (a symbol in the parametric CasADi loss).
    """
    ops = ops or ops_for(controls)
    target = problem.target if target is None else target
    end = states[:, -1]
    scale = problem.terminal_scale
    terminal = 0.0
    for i in range(6):
        terminal = terminal + ((end[i] - target[i]) / scale[i]) ** 2
    depth_unit = scale[0]
    m_dry, m_wet = problem.mass_bounds
    mass_unit = 1e-3 * (m_wet - m_dry)
    path = ops.sumsqr(ops.relu((problem.height_min - states[1, 1:]) / depth_unit))
    path = path + ops.sumsqr(ops.relu((m_dry - states[6, 1:]) / mass_unit))
    if math.isfinite(problem.vertical_speed_max):
        path = path + ops.sumsqr(ops.relu((states[4, 1:] - problem.vertical_speed_max) / scale[4]))
    fuel_and_smoothness = objective(states[6, 0], end[6], controls, dt * problem.nodes, problem, ops)
    return fuel_and_smoothness + settings.terminal_weight * terminal + settings.path_weight * path
