"""What a closed-loop planner adds to the NLP: a slew limit on the throttle, a tilt and a descent cone above the pad.

Both are linear rows in the NLP's variables (the durations and the target parameters, or with a free t_f
variables), so they hold at every iterate of Ipopt and PTR and add nothing to the Hessian.

- **Throttle slew** (``problem.throttle_rate_max``). A first-order lag of time constant τ delays a ramp by τ
  and nothing else, so a plan whose throttle moves at most ``r`` per unit time is delivered with the
  throttle sent τ ahead (the closed loop's lead, docs/model.md); a step is not. Consecutive intervals'
  throttles differ by at most ``r`` times the time between their midpoints (two rows per pair); the first
  interval's distance from the engine's present throttle is a bound (:func:`first_throttle_bounds`).
- **Tilt cone** (``problem.tilt_cone``: a slope and a floor). Near the pad the pitch may differ from the
  target's by at most ``floor + slope × height``: a plan does not skim the ground mid-flip, so a height
  error of the navigation (or thrust that runs short) meets the ground with the vehicle nearly upright.
  Two rows per node from the third on (a re-plan starts wherever the vehicle is).
- **Descent cone** (``problem.descent_cone``: a rate and a floor). The sink speed is at most
  ``floor + rate × height``: the last metres are flown slowly, so a ground contact earlier than the plan's
  (a height error) comes at nearly the touchdown speed. One row per node from the third on.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from flipnlp.problem import Problem

CONE_SKIP = 2  # nodes after the start that the tilt cone leaves free (as the upright stretch does)


def planner_rows(problem: Problem, X, U, durations, target) -> tuple[list, np.ndarray, np.ndarray]:
    """The rows of :func:`throttle_rate_rows`, :func:`tilt_cone_rows` and :func:`descent_cone_rows` and their
    bounds (none when all are off)."""
    parts = [throttle_rate_rows(problem, U, durations), tilt_cone_rows(problem, X, target)]
    parts.append(descent_cone_rows(problem, X, target))
    rows = [row for part in parts for row in part[0]]
    return rows, np.concatenate([part[1] for part in parts]), np.concatenate([part[2] for part in parts])


def throttle_rate_rows(problem: Problem, U, durations) -> tuple[list, np.ndarray, np.ndarray]:
    """Rows ``Δu ∓ r Δt`` of consecutive intervals' throttle and their bounds; none when the rate is free.

    ``durations``: the K intervals' Δt (1, K), numbers or symbols (non-dimensional).
    """
    rate, K = problem.throttle_rate_max, problem.nodes
    if math.isinf(rate) or K < 2:
        return [], np.zeros(0), np.zeros(0)
    step = U[0, 1:] - U[0, :-1]
    reach = rate * 0.5 * (durations[:, :-1] + durations[:, 1:])
    n = K - 1
    return (
        [ca.vec(step - reach), ca.vec(step + reach)],
        np.r_[np.full(n, -np.inf), np.zeros(n)],
        np.r_[np.zeros(n), np.full(n, np.inf)],
    )


def tilt_cone_rows(problem: Problem, X, target) -> tuple[list, np.ndarray, np.ndarray]:
    """Rows ``±(θ − θ_t) − slope (y − y_t) ≤ floor`` at the nodes from :data:`CONE_SKIP` + 1 on; none when off.

    ``target``: the non-dimensional target (x, y, θ, v_x, v_y, ω), a parameter.
    """
    slope, floor = problem.tilt_cone
    if slope <= 0.0:
        return [], np.zeros(0), np.zeros(0)
    nodes = list(range(CONE_SKIP + 1, problem.nodes + 1))
    tilt, height = X[2, nodes] - target[2], X[1, nodes] - target[1]
    n = len(nodes)
    return (
        [ca.vec(tilt - slope * height), ca.vec(-tilt - slope * height)],
        np.full(2 * n, -np.inf),
        np.full(2 * n, floor),
    )


def descent_cone_rows(problem: Problem, X, target) -> tuple[list, np.ndarray, np.ndarray]:
    """Rows ``−(v_y − v_y,t) − rate (y − y_t) ≤ floor`` at the nodes from :data:`CONE_SKIP` + 1 on; none when off."""
    rate, floor = problem.descent_cone
    if rate <= 0.0:
        return [], np.zeros(0), np.zeros(0)
    nodes = list(range(CONE_SKIP + 1, problem.nodes + 1))
    sink, height = target[4] - X[4, nodes], X[1, nodes] - target[1]
    return [ca.vec(sink - rate * height)], np.full(len(nodes), -np.inf), np.full(len(nodes), floor)


def first_throttle_bounds(problem: Problem, lower: float, upper: float, throttle_now: float) -> tuple[float, float]:
    """The first interval's throttle bounds within ``[lower, upper]``, at most ``r`` × half its duration from
    the engine's ``throttle_now`` [-]: the band's nearest end when it misses the bounds (never empty)."""
    reach = problem.throttle_rate_max * 0.5 * problem.final_time * float(problem.grid[0])
    return max(lower, min(throttle_now - reach, upper)), min(upper, max(throttle_now + reach, lower))
