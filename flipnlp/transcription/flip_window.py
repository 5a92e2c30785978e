"""A hard limit on the flip's duration, as bounds on the pitch at the nodes.

The report measures the flip from the first node whose pitch leaves
``θ0 ± band`` to the first node that enters ``θf ± band``. A limit ``T`` on that
duration becomes, for a chosen start node ``s``, plain variable bounds: the pitch
stays within ``θ0 ± (band − margin)`` at nodes ``0..s`` and lies within
``θf ± (band − margin)`` at node ``s + n``, with ``n = ⌊T/Δt⌋ + 1``. Then the
pitch leaves at node ``s + 1`` at the earliest and has first arrived by ``s + n``,
so the measured flip lasts at most ``(n − 1) Δt ≤ T``; what the pitch does after
its arrival is free, as it is in the report's measure. Each such NLP is smooth
(Ipopt keeps exact derivatives, no rebuild: bounds are solver inputs); the
start node is chosen by an outer search over the nodes (coarse, then refined
around the best), and the least-objective converged solve wins. The margin keeps
a node that sits on the band's edge in the solution from reading as outside
it in the re-simulation.
"""

from __future__ import annotations

import math

import numpy as np

from flipnlp.problem import Problem

TABLE1_FLIP_S = 2.4  # the paper's "maximum time for flipping"
MARGIN_DEG = 0.05  # the constraint's band is this much narrower than the report's
COARSE_CANDIDATES = 12  # start nodes tried first, evenly spread; then the best one's neighbours


def window_nodes(problem: Problem) -> int:
    """``n``: the arrival node lies at most this many nodes after the last node in the start band."""
    dt = problem.final_time / problem.nodes
    return math.floor(problem.flip_limit / dt + 1e-9) + 1


def pitch_bounds(problem: Problem, start: int) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper pitch bounds (K+1,) [rad] for a flip that starts after node ``start``."""
    K, n = problem.nodes, window_nodes(problem)
    lo, hi = np.full(K + 1, -np.inf), np.full(K + 1, np.inf)
    band = math.radians(problem.flip_band_deg - MARGIN_DEG)
    theta0, thetaf = problem.x0[2], problem.target[2]
    lo[: start + 1], hi[: start + 1] = theta0 - band, theta0 + band
    lo[start + n], hi[start + n] = thetaf - band, thetaf + band
    return lo, hi


def start_nodes(problem: Problem) -> list[int]:
    """Every admissible start node (the window must end by node K)."""
    return list(range(0, problem.nodes - window_nodes(problem) + 1))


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
