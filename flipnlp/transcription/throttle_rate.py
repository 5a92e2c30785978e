"""A slew limit on the planned throttle: plans an engine with a throttle lag can follow.

A first-order lag of time constant τ delays a ramp by τ and nothing else, so a plan whose throttle moves at
most ``r`` per unit time is delivered with the throttle sent τ ahead (the closed loop's lead, docs/model.md);
a step is not. With a finite ``problem.throttle_rate_max`` the throttle of consecutive intervals differs by
at most ``r`` times the time between their midpoints: two linear rows per pair, in the NLP's variables
(the duration a parameter, or with a free t_f a variable), exact in every iterate of Ipopt and PTR. The
first interval's distance from the engine's present throttle is a bound (:func:`first_throttle_bounds`).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from flipnlp.problem import Problem


def throttle_rate_rows(problem: Problem, U, durations) -> tuple[list, np.ndarray, np.ndarray]:
    """Rows ``Δu ∓ r Δt`` of consecutive intervals' throttle and their bounds; none when the rate is free.

    ``durations``: the K intervals' Δt (1, K), numbers or symbols (non-dimensional).
    """
    rate, K = problem.throttle_rate_max, problem.nodes
    if math.isinf(rate) or K < 2:
        return [], np.zeros(0), np.zeros(0)
    step = U[0, 1:] - U[0, :-1]
    reach = rate * 0.5 * (durations[:, :-1] + durations[:, 1:])
    rows = [ca.vec(step - reach), ca.vec(step + reach)]
    n = K - 1
    return rows, np.r_[np.full(n, -np.inf), np.zeros(n)], np.r_[np.zeros(n), np.full(n, np.inf)]


def first_throttle_bounds(problem: Problem, lower: float, upper: float, throttle_now: float) -> tuple[float, float]:
    """The first interval's throttle bounds within ``[lower, upper]``, at most ``r`` × half its duration from
    the engine's ``throttle_now`` [-]: the band's nearest end when it misses the bounds (never empty)."""
    reach = problem.throttle_rate_max * 0.5 * problem.final_time * float(problem.grid[0])
    return max(lower, min(throttle_now - reach, upper)), min(upper, max(throttle_now + reach, lower))
