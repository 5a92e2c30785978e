"""Time-varying LQR tracking of the nominal optimum: the closed-loop baseline that does not re-plan.

The planner's RK4 map is linearised about the nominal optimum at every node,
``A_k = dF/dx``, ``B_k = dF/du`` (CasADi, exact), and the discrete Riccati
recursion, run backwards from ``P_K = terminal_weight Q``, gives the gains of

    u_k = clip(u_nom_k - K_k (x_measured_k - x_nom_k)),

clipped to the hard throttle and gimbal bounds and held over the interval.
The weights follow Bryson's rule from the case's ``[lqr]`` table:
``Q = diag(1 / dx_max^2)`` on position, pitch, velocity and pitch rate (the
mass and the gimbal's own state are not tracked), ``R = diag(1 / du_max^2)``.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import model_parameter_values
from flipnlp.problem import Problem
from flipnlp.sections import Lqr
from flipnlp.studies.closed_loop.engine import delivered
from flipnlp.studies.closed_loop.guidance import Flight, Plan, fly
from flipnlp.studies.closed_loop.navigation import Navigation
from flipnlp.studies.closed_loop.truth import Truth
from flipnlp.transcription.schemes import interval_expression, interval_symbols


def linearise(problem: Problem, plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (K, 8, 8) and ``B`` (K, 8, 2): the planner's RK4 map differentiated at ``plan``'s nodes."""
    x, u, dt, theta = interval_symbols()
    x_next = interval_expression(problem, x, u, dt, theta)
    jac = ca.Function("rk4_jacobians", [x, u, dt, theta], [ca.jacobian(x_next, x), ca.jacobian(x_next, u)])
    K = plan.controls.shape[1]
    h = plan.duration_s / problem.scales.time_s / K
    A, B = jac.map(K)(plan.states[:, :K], plan.controls, h, model_parameter_values(problem.params))
    n = problem.x0.size
    return np.array(A).reshape(n, K, n).transpose(1, 0, 2), np.array(B).reshape(n, K, -1).transpose(1, 0, 2)


def riccati_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P_final: np.ndarray) -> np.ndarray:
    """Gains (K, m, n) of the finite-horizon discrete LQR, ``u_k = -K_k x_k``, by the backward Riccati recursion."""
    P, gains = P_final, np.empty((A.shape[0], B.shape[2], A.shape[1]))
    for k in reversed(range(A.shape[0])):
        a, b = A[k], B[k]
        gains[k] = np.linalg.solve(R + b.T @ P @ b, b.T @ P @ a)
        P = Q + a.T @ P @ (a - b @ gains[k])
        P = 0.5 * (P + P.T)
    return gains


def bryson_weights(problem: Problem, lqr: Lqr) -> tuple[np.ndarray, np.ndarray]:
    """``Q`` (8, 8) and ``R`` (2, 2) on the non-dimensional state and control (Bryson's rule, ``[lqr]``)."""
    s = problem.scales.state_si
    pos, vel = lqr.position_m, lqr.velocity_mps
    largest = np.array([pos, pos, np.radians(lqr.pitch_deg), vel, vel, np.radians(lqr.pitch_rate_degps)]) / s[:6]
    q = np.zeros(problem.x0.size)
    q[:6] = 1.0 / largest**2
    return np.diag(q), np.diag(1.0 / np.array([lqr.throttle, np.radians(lqr.gimbal_deg)]) ** 2)


def tracking_gains(problem: Problem, plan: Plan, lqr: Lqr) -> np.ndarray:
    """The LQR gains (K, 2, 8) that track ``plan`` in ``problem``'s model (non-dimensional)."""
    Q, R = bryson_weights(problem, lqr)
    return riccati_gains(*linearise(problem, plan), Q, R, lqr.terminal_weight * Q)


def fly_lqr(truth: Truth, problem: Problem, nominal: Plan, gains: np.ndarray) -> Flight:
    """Fly ``nominal`` in the truth with the LQR feedback of ``gains`` on the measured state, once per interval."""
    g = truth.case.guidance
    navigation, nominal_factors = Navigation(truth, problem, g), np.array([1.0, 1.0, 0.0])
    engine_time_constant = g.engine_time_constant_s / problem.scales.time_s  # the filter flies the delivered throttle
    flight = Flight("lqr")
    z = flight.start(truth)
    estimate, flown, throttle = navigation.start(z), None, math.nan
    times = nominal.node_times_s
    for k in range(gains.shape[0]):
        if flight.contact_s is not None:
            break
        if flown is not None:
            estimate = navigation.step(z, flown, nominal_factors)
        deviation = estimate - nominal.states[:, k]
        command = np.clip(nominal.controls[:, k] - gains[k] @ deviation, problem.control_lower, problem.control_upper)
        held = Plan(times[k], times[k + 1] - times[k], nominal.states[:, k : k + 2], command[:, None])
        z, flown = fly(truth, flight, z, times[k], times[k + 1], held)
        flown, throttle = delivered(flown, throttle, engine_time_constant)
    return flight
