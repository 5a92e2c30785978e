"""Time-varying LQR tracking of the nominal optimum: the closed-loop baseline that does not re-plan.

The planner's RK4 map is linearised about the nominal optimum at every node,
``A_k = dF/dx``, ``B_k = dF/du`` (CasADi, exact), and the discrete Riccati
recursion, run backwards from ``P_K = terminal_weight Q``, gives the gains of

    u_k = clip(u_nom_k - K_k (x_measured_k - x_nom_k)),

clipped to the hard throttle and gimbal bounds and held over the interval.
The weights follow Bryson's rule from the case's ``[lqr]`` table:
``Q = diag(1 / dx_max^2)`` on position, pitch, velocity and pitch rate (the
mass and the gimbal's own state are not tracked), ``R = diag(1 / du_max^2)``.

**The terminal descent** (:func:`descend`), flown by LQR and by the re-planning guidance alike: with
``guidance.gate_height_m`` the plans end that high above the pad, upright and sinking at
``guidance.gate_speed_mps`` (:func:`~flipnlp.studies.closed_loop.nominal.planner_problem`), so that a
navigation error in height does not meet the ground fast. From the plan's end the flight computer
sinks on at the target's sink rate until the truth reaches the pad, in legs of ``guidance.descent_hold_s``
(each designed afresh from the estimate of its start) until ground contact or until the truth's propellant
is gone: it tracks a hover sinking above the target (the planner's model with the
current estimate, each interval's throttle holding the estimated weight) with LQR feedback of its
own position, velocity and gimbal weights (``guidance.descent_position_m``, ``descent_velocity_mps``,
``descent_gimbal_deg``; the rest ``[lqr]``'s), once per re-plan interval. That nominal continues below
the pad: where the ground really is, the truth's contact event ends the flight. With
``guidance.descent_calm_fraction`` a vehicle handed over outside that fraction of the ``[touchdown]``
envelope in pitch, pitch rate or sideways speed first hovers where it is, for at most
``guidance.descent_hover_max_s``, and sinks from the first estimate within it (:func:`is_calm`) or once
that time is spent. With the guidance's engine model (``guidance.engine_time_constant_s``) the descent's
LQR is designed on it (:func:`with_engine_lag`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import model_parameter_values
from flipnlp.problem import Problem, hover_throttle, structure_key
from flipnlp.sections import Lqr
from flipnlp.studies.closed_loop.engine import delivered
from flipnlp.studies.closed_loop.estimation import ESTIMATED, NOMINAL_ESTIMATE, planner_parameters, propagate
from flipnlp.studies.closed_loop.flight import Flight, Plan, fly
from flipnlp.studies.closed_loop.navigation import Navigation
from flipnlp.studies.closed_loop.truth import Truth
from flipnlp.transcription.schemes import interval_expression, interval_symbols

_JACOBIANS: dict[str, ca.Function] = {}  # the RK4 map's Jacobians per structure (structure_key)


def rk4_jacobians(problem: Problem) -> ca.Function:
    """``(x, u, dt, theta) -> (dF/dx, dF/du)`` of ``problem``'s RK4 map, built once per structure."""
    key = structure_key(problem)
    if key not in _JACOBIANS:
        x, u, dt, theta = interval_symbols()
        x_next = interval_expression(problem, x, u, dt, theta)
        jac = ca.Function("rk4_jacobians", [x, u, dt, theta], [ca.jacobian(x_next, x), ca.jacobian(x_next, u)])
        _JACOBIANS[key] = jac
    return _JACOBIANS[key]


def linearise(problem: Problem, plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (K, 8, 8) and ``B`` (K, 8, 2): the planner's RK4 map differentiated at ``plan``'s nodes."""
    jac = rk4_jacobians(problem)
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


def with_engine_lag(A: np.ndarray, B: np.ndarray, h: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (K, n, n), ``B`` (K, n, m) of a map whose throttle (control 0) the engine delivers through a
    first-order lag ``tau`` over intervals ``h`` (non-dimensional): a state more, the engine's throttle at the
    node, and each interval flown on the lag's mean throttle, ``c + (a - c) tau / h (1 - exp(-h / tau))`` from
    throttle ``a`` under command ``c``."""
    decay = math.exp(-h / tau)
    carried = tau / h * (1.0 - decay)  # the engine's throttle's share of the interval's mean
    K, n, m = B.shape
    A_lag, B_lag = np.zeros((K, n + 1, n + 1)), np.zeros((K, n + 1, m))
    A_lag[:, :n, :n], A_lag[:, :n, n], A_lag[:, n, n] = A, carried * B[:, :, 0], decay
    B_lag[:, :n], B_lag[:, n, 0] = B, 1.0 - decay
    B_lag[:, :n, 0] *= 1.0 - carried
    return A_lag, B_lag


def tracking_gains(problem: Problem, plan: Plan, lqr: Lqr, engine_time_constant: float = 0.0) -> np.ndarray:
    """The LQR gains (K, 2, 8) that track ``plan`` in ``problem``'s model (non-dimensional); with an
    ``engine_time_constant`` (non-dimensional) designed on that engine (:func:`with_engine_lag`): (K, 2, 9)."""
    Q, R = bryson_weights(problem, lqr)
    A, B = linearise(problem, plan)
    if engine_time_constant:
        h = plan.duration_s / problem.scales.time_s / plan.controls.shape[1]
        A, B = with_engine_lag(A, B, h, engine_time_constant)
        Q = np.pad(Q, (0, 1))
    return riccati_gains(A, B, Q, R, lqr.terminal_weight * Q)


def fly_lqr(truth: Truth, problem: Problem, nominal: Plan, gains: np.ndarray) -> Flight:
    """Fly ``nominal`` in the truth with the LQR feedback of ``gains`` on the measured state, once per interval."""
    navigation, flight = Navigation(truth, problem, truth.case.guidance), Flight("lqr")
    z = flight.start(truth)
    end = track(truth, flight, navigation, problem, nominal, gains, (z, navigation.start(z), math.nan))
    if flight.contact_s is None and truth.case.guidance.descent_hold_s > 0:
        descend(truth, flight, navigation, problem, end, NOMINAL_ESTIMATE, nominal.end_s)
    return flight


def track(
    truth: Truth,
    flight: Flight,
    navigation: Navigation,
    problem: Problem,
    nominal: Plan,
    gains: np.ndarray,
    start: tuple,
    factors: np.ndarray = NOMINAL_ESTIMATE,
    until: Callable[[np.ndarray], bool] | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Fly ``nominal`` from ``start`` = (the truth's state, its estimate, the engine model's throttle [-]) with
    the feedback ``gains`` (K, 2, 8) on ``navigation``'s estimate, once per node, until contact, its end or an
    estimate for which ``until`` holds; the filter predicts with the
    :data:`~flipnlp.studies.closed_loop.estimation.ESTIMATED` ``factors``. Returns the same triple at the end."""
    engine_time_constant = truth.case.guidance.engine_time_constant_s / problem.scales.time_s
    z, estimate, throttle = start
    times = nominal.node_times_s
    for k in range(gains.shape[0]):
        deviation = estimate - nominal.states[:, k]
        if gains.shape[2] > deviation.size:  # gains with the engine's throttle as a state (:func:`with_engine_lag`)
            deviation = np.append(deviation, 0.0 if math.isnan(throttle) else throttle - nominal.controls[0, k])
        command = np.clip(nominal.controls[:, k] - gains[k] @ deviation, problem.control_lower, problem.control_upper)
        held = Plan(times[k], times[k + 1] - times[k], nominal.states[:, k : k + 2], command[:, None])
        z, flown = fly(truth, flight, z, times[k], times[k + 1], held, trim=navigation.trim)
        flown, throttle = delivered(flown, throttle, engine_time_constant)
        if flight.contact_s is not None:
            break
        estimate = navigation.step(z, flown, factors)
        if until is not None and until(estimate):
            break
    return z, estimate, throttle


def sinking_hover(
    problem: Problem, factors: np.ndarray, estimate: np.ndarray, start_s: float, hold_s: float, sink: bool = True
) -> Plan:
    """The descent's nominal from ``start_s`` [s] for ``hold_s`` [s] (whole re-plan intervals, rounded up): above
    the target at the estimate's height and mass, upright, at rest but for the target's sink
    (``problem.target``; none when not ``sink``: a hover), each interval's throttle holding that interval's
    weight; in calm air (the estimated wind is left to the feedback: no trim tilt)."""
    g = problem.case.guidance
    steps = max(1, math.ceil(hold_s / g.replan_every_s - 1e-9))
    calm = np.array(factors, dtype=float)
    calm[ESTIMATED.index("wind_x_mps")] = 0.0  # the estimate without its wind
    params, h = planner_parameters(problem, calm), g.replan_every_s / problem.scales.time_s
    x = estimate.copy()
    x[[0, 2, 3, 4, 5]] = problem.target[[0, 2, 3, 4, 5]]
    if not sink:
        x[4] = 0.0
    x[7] = 0.0
    states, controls = [x], []
    for _ in range(steps):
        controls.append([hover_throttle(problem, states[-1][6], params), 0.0])
        states.append(propagate(problem, calm, states[-1], [(h, np.array(controls[-1]))]))
    return Plan(start_s, steps * g.replan_every_s, np.array(states).T, np.array(controls).T)


def is_calm(problem: Problem, estimate: np.ndarray) -> bool:
    """Whether the estimate (8,) lies within ``guidance.descent_calm_fraction`` of the ``[touchdown]`` envelope in
    pitch (from the target's), pitch rate and sideways speed: calm enough to sink to the ground."""
    fraction, td = problem.case.guidance.descent_calm_fraction, problem.case.touchdown
    s = problem.scales.state_si
    return bool(
        abs(estimate[2] - problem.target[2]) * s[2] <= fraction * math.radians(td.pitch_deg)
        and abs(estimate[5]) * s[5] <= fraction * math.radians(td.pitch_rate_degps)
        and abs(estimate[3]) * s[3] <= fraction * td.velocity_mps
    )


def descend(
    truth: Truth, flight: Flight, navigation: Navigation, problem: Problem, start: tuple, factors, t_s: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Fly the terminal descent from ``t_s`` [s] (the module docstring) with the estimate's ``factors``
    (:data:`~flipnlp.studies.closed_loop.estimation.ESTIMATED`): a hover until :func:`is_calm` (with
    ``guidance.descent_calm_fraction``), for at most ``guidance.descent_hover_max_s``, then the sink, in legs of
    ``guidance.descent_hold_s``, until ground contact or until the truth's mass is down to the dry mass;
    ``start`` and the result as :func:`track`'s."""
    g = problem.case.guidance
    if g.descent_calm_fraction > 0 and g.descent_hover_max_s > 0 and not is_calm(problem, start[1]):
        hover = (t_s, g.descent_hover_max_s)
        start = _descent_leg(truth, flight, navigation, problem, start, factors, hover, sink=False)
        t_s = flight.segments["t_end_s"][-1]
    dry = truth.problem.mass_bounds[0]  # the vehicle's dry mass: the truth's problem keeps no fuel reserve
    while flight.contact_s is None and start[0][6] > dry:
        start = _descent_leg(truth, flight, navigation, problem, start, factors, (t_s, g.descent_hold_s), sink=True)
        t_s = flight.segments["t_end_s"][-1]
    return start


def _descent_leg(truth, flight, navigation, problem: Problem, start: tuple, factors, leg: tuple, sink: bool):
    """One leg of :func:`descend`, ``leg`` = (its start, its longest duration) [s]: the sink, or a hover that ends
    once calm."""
    g, lqr = problem.case.guidance, problem.case.lqr
    nominal = sinking_hover(problem, factors, start[1], *leg, sink)
    estimated = dataclasses.replace(problem, params=planner_parameters(problem, factors))
    weights = dataclasses.replace(
        lqr, position_m=g.descent_position_m, velocity_mps=g.descent_velocity_mps, gimbal_deg=g.descent_gimbal_deg
    )
    gains = tracking_gains(estimated, nominal, weights, g.engine_time_constant_s / problem.scales.time_s)
    until = None if sink else functools.partial(is_calm, problem)
    return track(truth, flight, navigation, problem, nominal, gains, start, factors, until)
