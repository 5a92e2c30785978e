"""LQR feedback around the plan being flown: the re-plans' inner loop.

Between re-plans the engine flies a plan's commands open loop; a plan flown on after a failed
re-solve, or through the fly-out, drifts with every disturbance until the next plan arrives.
With ``guidance.tracking`` the flight computer adds, at every re-plan instant, the feedback

    u = clip(u_plan(t) - K_j (x_estimated(t) - x_plan(t)))

held over the interval, ``K_j`` the gain of a discrete LQR at the re-plan rate: the plan's RK4 map
(:func:`~flipnlp.studies.closed_loop.lqr.linearise`, the estimate's factors) composed over each
re-plan interval, a correction held over that interval, ``[lqr]``'s Bryson weights, the
backward Riccati recursion from the plan's end. A matrix product per interval: no solver time.
``"stale"`` corrects only a plan flown on past its first interval (a failed or late re-solve,
the fly-out); ``"always"`` every plan, the one just applied included (its start state was
predicted one latency earlier, so the correction also takes out the prediction's error).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from flipnlp.studies.closed_loop.estimation import propagate
from flipnlp.studies.closed_loop.flight import EPS_S, Plan
from flipnlp.studies.closed_loop.lqr import bryson_weights, linearise, riccati_gains


def window_maps(A: np.ndarray, B: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plan-grid maps ``A`` (K, n, n), ``B`` (K, n, m) composed over the windows ``edges[j]..edges[j+1]``
    (node indices): ``Φ_j`` and ``Γ_j``, the effect of a state deviation and of a correction held over window j."""
    n, m = B.shape[1], B.shape[2]
    phis, gammas = [], []
    for a, b in itertools.pairwise(edges):
        phi, gamma = np.eye(n), np.zeros((n, m))
        for k in range(a, b):
            phi, gamma = A[k] @ phi, A[k] @ gamma + B[k]
        phis.append(phi)
        gammas.append(gamma)
    return np.array(phis), np.array(gammas)


class PlanTracker:
    """The feedback of the module docstring for one flight's ``planner`` (a
    :class:`~flipnlp.studies.closed_loop.guidance.Planner`), its gains computed once per plan."""

    def __init__(self, planner, mode: str):
        self.planner, self.interval_s, self.mode = planner, planner.guidance.replan_every_s, mode
        self._plan, self._gains, self._edges, self._factors = None, None, None, None

    def _prepare(self, plan: Plan, factors: np.ndarray) -> None:
        problem = self.planner.problem_at(plan.states[:, 0], plan.start_s, plan.end_s, factors)
        K = plan.controls.shape[1]
        windows = max(1, math.ceil(plan.duration_s / self.interval_s - 1e-6))
        edges = np.unique(np.round(np.linspace(0.0, K, windows + 1)).astype(int))
        phi, gamma = window_maps(*linearise(problem, plan), edges)
        Q, R = bryson_weights(problem, problem.case.lqr)
        self._plan, self._edges, self._factors = plan, edges, factors
        self._gains = riccati_gains(phi, gamma, Q, R, problem.case.lqr.terminal_weight * Q)

    def _reference(self, plan: Plan, t_s: float, node: float) -> np.ndarray:
        """``plan``'s state at ``t_s`` [s], ``node`` intervals from its start: its node before, flown on in the
        planner's model under its control (a linear interpolation between nodes would be off by the path's
        curvature, and the feedback would chase it)."""
        k = min(math.floor(node + 1e-9), plan.controls.shape[1] - 1)
        dt = (t_s - plan.node_times_s[k]) / self.planner.problem.scales.time_s
        if dt <= 0.0:
            return plan.states[:, k]
        return propagate(self.planner.problem, self._factors, plan.states[:, k], [(dt, plan.controls[:, k])])

    def corrected(self, plan: Plan, estimate: np.ndarray, t_s: float, factors: np.ndarray) -> Plan:
        """``plan`` with the feedback on ``estimate`` at ``t_s`` [s] added to its controls (the gains in the
        model with the :data:`~flipnlp.studies.closed_loop.estimation.ESTIMATED` ``factors``); ``plan`` itself
        when the mode does not correct it here."""
        fresh = t_s < plan.start_s + self.interval_s - EPS_S
        if self.mode == "off" or (self.mode == "stale" and fresh) or t_s > plan.end_s - EPS_S:
            return plan
        if self._plan is not plan:
            self._prepare(plan, factors)
        K = plan.controls.shape[1]
        node = (t_s - plan.start_s) / plan.duration_s * K
        j = min(int(np.searchsorted(self._edges, node + 1e-6, side="right")) - 1, len(self._gains) - 1)
        reference = self._reference(plan, t_s, node)
        delta = -self._gains[j] @ (estimate - reference)
        p = self.planner.problem
        controls = np.clip(plan.controls + delta[:, None], p.control_lower[:, None], p.control_upper[:, None])
        return Plan(plan.start_s, plan.duration_s, plan.states, controls, plan.multipliers, plan.free_time)
