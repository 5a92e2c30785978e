"""A hard limit on the flip's duration, as bounds on the pitch at the nodes.

The report measures the flip on the densely re-simulated path, from the time the
pitch leaves ``θ0 ± band`` to the time it first enters ``θf ± band``
(:func:`flipnlp.verification.flip_time`). A limit ``T`` on that duration becomes, for a
chosen start node ``s``, plain variable bounds: the pitch stays within
``θ0 ± (band − margin)`` at nodes ``0..s`` and lies within ``θf ± (band − margin)``
at the arrival node ``a``, the last node with ``t_a − t_s ≤ T``. Then the pitch
leaves after ``t_s`` and has arrived by ``t_a``, so the continuous flip lasts at
most ``t_a − t_s ≤ T`` (on a uniform grid ``⌊T/Δt⌋`` intervals: up to one interval
shorter than the limit); what the pitch does after its arrival is free, as it is
in the report's measure. Each such NLP is smooth (Ipopt keeps exact derivatives,
no rebuild: bounds are solver inputs); the start node is chosen by an outer
search over the nodes (coarse, then refined around the best), and the
least-objective converged solve wins. The margin keeps a node that sits on the
band's edge in the solution from reading as outside it in the re-simulation.
"""

from __future__ import annotations

import math

import numpy as np

from flipnlp.problem import Problem

TABLE1_FLIP_S = 2.4  # the paper's "maximum time for flipping"
MARGIN_DEG = 0.05  # the constraint's band is this much narrower than the report's
COARSE_CANDIDATES = 12  # start nodes tried first, evenly spread; then the best one's neighbours
ROUNDING = 1e-9  # relative slack on node-time comparisons: a limit of exactly n intervals allows n


def arrival_node(problem: Problem, start: int) -> int:
    """The last node whose time is at most the flip limit after node ``start``'s (at most K)."""
    t = problem.node_times()
    return int(np.searchsorted(t, t[start] + problem.flip_limit + ROUNDING * problem.final_time, side="right")) - 1


def pitch_bounds(problem: Problem, start: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper pitch bounds (K+1,) [rad] for a flip that starts after node ``start``."""
    K, arrival = problem.nodes, arrival_node(problem, start)
    lo, hi = np.full(K + 1, -np.inf), np.full(K + 1, np.inf)
    band = math.radians(problem.flip_band_deg - MARGIN_DEG)
    theta0, thetaf = problem.x0[2], problem.target[2]
    lo[: start + 1], hi[: start + 1] = theta0 - band, theta0 + band
    lo[arrival], hi[arrival] = thetaf - band, thetaf + band
    return lo, hi


def start_nodes(problem: Problem) -> list[int]:
    """Every admissible start node: its window (at least one interval long) ends by t_f."""
    t, slack = problem.node_times(), ROUNDING * problem.final_time
    fits = [s for s in range(problem.nodes) if t[s] + problem.flip_limit <= t[-1] + slack]
    return [s for s in fits if arrival_node(problem, s) > s]


def outlasts_horizon(problem: Problem) -> bool:
    """Whether the limit is at least t_f: every flip is within it, nothing to enforce."""
    return problem.flip_limit >= problem.final_time * (1.0 - ROUNDING)


def search(solve, problem: Problem):
    """Best converged result of ``solve(start)`` over the (non-empty) start nodes: coarse grid, then the
    winner's neighbours.

    Returns ``(best result or None, every result by start node)``.
    """
    nodes = start_nodes(problem)
    step = max(1, len(nodes) // COARSE_CANDIDATES)
    tried: dict = {}

    def best():
        ok = {s: r for s, r in tried.items() if r.converged}
        return min(ok.items(), key=lambda item: item[1].objective) if ok else (None, None)

    for s in nodes[::step]:
        tried[s] = solve(s)
    centre, _ = best()
    if centre is not None:
        for s in range(max(nodes[0], centre - step + 1), min(nodes[-1], centre + step - 1) + 1):
            if s not in tried:
                tried[s] = solve(s)
    return best()[1], tried


def engine_only_flip_time_s(case) -> float:
    """The shortest rest-to-rest rotation from θ0 to θf on the engine's torque alone [s] (docs/model.md).

    Bang-bang at the full thrust and gimbal, the wet mass's inertia: ``2 √(Δθ / α_max)``.
    """
    v = case.vehicle
    alpha = (v.engine_from_nose_m - v.cg_from_nose_m) * v.thrust_max_n * math.sin(math.radians(v.gimbal_max_deg))
    alpha /= v.inertia_kgm2
    return 2.0 * math.sqrt(math.radians(abs(case.initial.pitch_deg - case.target.pitch_deg)) / alpha)
