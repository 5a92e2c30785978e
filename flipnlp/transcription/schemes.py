"""Direct transcriptions of the flip-landing problem into CasADi expressions.

Each transcription is a small strategy object with two duties (after rockit):
declare its extra decision variables and return the defect constraints that
tie states to controls. Both use the model of :mod:`flipnlp.model.dynamics`, with the
vehicle's :data:`~flipnlp.model.dynamics.MODEL_PARAMETERS` as a symbolic input ``theta``
so that one built NLP serves every value of them.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from flipnlp.model.backends import casadi_ops
from flipnlp.model.dynamics import MODEL_PARAMETERS, N_CONTROLS, N_STATES, dynamics, rk4_step, with_model_parameters
from flipnlp.problem import Problem, exhaust_factors, phase_of, phase_shares, split_parameters


def continuous_rhs(problem: Problem) -> ca.Function:
    """``f(x, u, theta) -> dx/dt`` as an SX function; ``theta`` are the :data:`MODEL_PARAMETERS`."""
    x, u, theta = _symbols()
    xdot = dynamics(x, u, with_model_parameters(problem.params, theta), casadi_ops)
    return ca.Function("f", [x, u, theta], [xdot], ["x", "u", "theta"], ["xdot"])


def discrete_map(problem: Problem) -> ca.Function:
    """``F(x, u, dt, theta) -> x_next``: the RK4 map the simulator uses, as SX."""
    x, u, dt, theta = interval_symbols()
    x_next = interval_expression(problem, x, u, dt, theta)
    return ca.Function("F", [x, u, dt, theta], [x_next], ["x", "u", "dt", "theta"], ["x_next"])


def interval_symbols() -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """SX symbols ``x``, ``u``, ``dt``, ``theta`` of one control interval."""
    x, u, theta = _symbols()
    return x, u, ca.SX.sym("dt"), theta


def interval_expression(problem: Problem, x, u, dt, theta, ops=casadi_ops):
    """The RK4 map's ``x_next`` as an SX expression (``ops``: a CasADi backend namespace)."""
    params = with_model_parameters(problem.params, theta)
    return rk4_step(lambda xi, ui: dynamics(xi, ui, params, ops), x, u, dt, problem.substeps)


def _symbols() -> tuple[ca.SX, ca.SX, ca.SX]:
    return ca.SX.sym("x", N_STATES), ca.SX.sym("u", N_CONTROLS), ca.SX.sym("theta", len(MODEL_PARAMETERS))


def interval_step(horizon, share):
    """One interval's Δt: its ``share`` of the ``horizon`` t_f (a parameter, or a decision variable when free)."""
    return horizon * share


def interval_variables(x, u, horizon, free_time: bool):
    """An interval's own decision variables: ``(x, u)``, and t_f (``horizon``) when it is free."""
    return ca.vertcat(x, u, horizon) if free_time else ca.vertcat(x, u)


def interval_durations(problem: Problem, horizon):
    """The K intervals' Δt as a (1, K) row: ``problem.grid`` shares of ``horizon`` (t_f, a number or symbol)."""
    return horizon * ca.DM(problem.grid).T


def horizon_positions(problem: Problem, size: int) -> np.ndarray:
    """Position in the decision vector (of ``size``) of each interval's t_f (K,): the last entry, or with
    phases its own phase's duration (the vector's last ``len(phases)`` entries)."""
    return size - max(len(problem.phases), 1) + phase_of(problem)


def decision_index(local: np.ndarray, k: int, nodes: int, horizon: int) -> np.ndarray:
    """Position in the multiple-shooting decision vector ``[vec X, vec U, t_f]`` of interval ``k``'s local
    variable ``local`` (:func:`interval_variables` order); ``horizon``: the position of its t_f."""
    controls_start = N_STATES * (nodes + 1)
    return np.where(
        local < N_STATES,
        local + N_STATES * k,
        np.where(local < N_STATES + N_CONTROLS, controls_start + (local - N_STATES) + N_CONTROLS * k, horizon),
    )


def interval_arguments(w, p, problem: Problem, free_time: bool) -> tuple:
    """The K intervals' ``(x_k, u_k, t_f, share_k, θ)`` from the decision vector ``w`` and parameters ``p``, for
    a mapped interval function. Without phases t_f and θ are shared by every interval; with phases each
    interval's t_f is its phase's duration, its share that of the phase, and θ carries the phase's I_sp."""
    nodes = problem.nodes
    X = ca.reshape(w[: N_STATES * (nodes + 1)], N_STATES, nodes + 1)
    U = ca.reshape(w[N_STATES * (nodes + 1) : N_STATES * (nodes + 1) + N_CONTROLS * nodes], N_CONTROLS, nodes)
    P = split_parameters(p)
    if problem.phases:
        horizon = w[horizon_positions(problem, w.numel()).tolist()].T
        return X[:, :-1], U, horizon, ca.DM(phase_shares(problem)).T, phase_parameters(problem, P["model"])
    horizon = w[w.numel() - 1] if free_time else P["final_time"]
    return X[:, :-1], U, horizon, ca.DM(problem.grid).T, P["model"]


def phase_parameters(problem: Problem, model: ca.MX) -> ca.MX:
    """Each interval's model parameters (len(MODEL_PARAMETERS), K): ``model``'s, with its phase's I_sp on the
    exhaust velocity."""
    factors = np.ones((len(MODEL_PARAMETERS), problem.nodes))
    factors[MODEL_PARAMETERS.index("exhaust_velocity")] = exhaust_factors(problem)
    return ca.repmat(model, 1, problem.nodes) * ca.DM(factors)


class MultipleShooting:
    """States at the K+1 nodes; each interval closed by the RK4 map."""

    name = "multiple-shooting"

    def __init__(self, problem: Problem):
        self.nodes = problem.nodes
        self._F = discrete_map(problem).map(problem.nodes)

    def extra_shapes(self) -> dict[str, tuple[int, int]]:
        return {}

    def defects(self, X, U, dt, theta, extra) -> list:
        """``dt``: the (1, K) interval durations (:func:`interval_durations`)."""
        return [X[:, 1:] - self._F(X[:, :-1], U, dt, theta)]  # close the gaps

    def extra_guess(self, states: np.ndarray, controls: np.ndarray) -> dict:
        return {}


class Collocation:
    """Legendre–Gauss direct collocation of degree ``d`` on each interval."""

    name = "collocation"

    def __init__(self, problem: Problem, degree: int | None = None):
        self.nodes = problem.nodes
        self.degree = degree or problem.collocation_degree
        self.tau = np.asarray(ca.collocation_points(self.degree, "legendre"))
        self._C, self._D = _lagrange_coefficients(np.concatenate([[0.0], self.tau]))
        self._f = continuous_rhs(problem).map(problem.nodes)

    def extra_shapes(self) -> dict[str, tuple[int, int]]:
        return {"Xc": (N_STATES, self.nodes * self.degree)}

    def _points(self, X, extra) -> list:
        d = self.degree
        return [X[:, :-1]] + [extra["Xc"][:, r::d] for r in range(d)]

    def defects(self, X, U, dt, theta, extra) -> list:
        pts = self._points(X, extra)
        out = []
        for j in range(1, self.degree + 1):
            slope = sum(self._C[r, j] * pts[r] for r in range(self.degree + 1))
            out.append(slope - ca.repmat(dt, N_STATES, 1) * self._f(pts[j], U, theta))
        out.append(X[:, 1:] - sum(self._D[r] * pts[r] for r in range(self.degree + 1)))
        return out

    def extra_guess(self, states: np.ndarray, controls: np.ndarray) -> dict:
        """Collocation states by linear interpolation between the node states."""
        cols = [states[:, :-1] + t * (states[:, 1:] - states[:, :-1]) for t in self.tau]
        return {"Xc": np.stack(cols, axis=2).reshape(N_STATES, -1)}


def _lagrange_coefficients(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Derivative matrix ``C[r, j] = l_r'(tau_j)`` and end weights ``D[r] = l_r(1)``."""
    n = len(points)
    C, D = np.zeros((n, n)), np.zeros(n)
    for r in range(n):
        basis = np.poly1d([1.0])
        for s in range(n):
            if s != r:
                basis *= np.poly1d([1.0, -points[s]]) / (points[r] - points[s])
        D[r] = basis(1.0)
        C[r] = np.polyder(basis)(points)
    return C, D


TRANSCRIPTIONS = {cls.name: cls for cls in (MultipleShooting, Collocation)}
