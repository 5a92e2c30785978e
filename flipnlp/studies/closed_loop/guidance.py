"""Closed-loop guidance: shrinking-horizon re-planning from the measured state.

Every ``guidance.replan_every_s`` the parametric NLP (:class:`~flipnlp.solvers.nlp.FlipNlp`,
one built solver for the whole flight) is re-solved from the measured state
over the time left to the fixed t_f, warm-started from the previous plan
resampled on the new grid. The engine flies the newest accepted plan's
commands (zero-order hold on the plan's own grid). A re-solve that fails is
counted and the previous plan flown on. The solver runs
``guidance.solver_iterations_per_s`` Ipopt iterations per second (the flight
computer's speed, as a count so that runs are reproducible): a re-solve that
needs more than one re-plan interval's worth is late, and the previous plan is
flown on until its result arrives, when the next re-solve starts. With less
than ``guidance.flyout_s`` left the last plan is flown out.

Two switchable aids (docs/model.md): an online least-squares estimate of the
thrust and aerodynamic factors from the measured velocity (:class:`FactorEstimator`),
fed to the planner's model parameters, and a throttle reserve (plans keep the
throttle ``thrust_reserve`` below its maximum; the reserve is released for a
re-solve that is infeasible with it). Once it is released, a re-plan first
tries the estimate's alternative hypothesis (:meth:`FactorEstimator.alternative`,
``guidance.alternative_sigmas``), then the estimate.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics, model_parameter_values, rk4_step, with_model_parameters
from flipnlp.problem import Problem
from flipnlp.sections import Guidance
from flipnlp.solvers.nlp import FlipNlp, Guess
from flipnlp.studies.closed_loop.truth import Truth

EPS_S = 1e-9  # time comparisons [s]
FACTOR_RANGE = (0.5, 1.5)  # the thrust and aerodynamic factors a hypothesis may take [-]


@dataclass
class Plan:
    """A plan from ``start_s`` over ``duration_s`` on K equal intervals (states and controls non-dimensional)."""

    start_s: float
    duration_s: float
    states: np.ndarray
    controls: np.ndarray
    multipliers: dict | None = None
    free_time: bool = False  # solved with a free landing time

    @property
    def end_s(self) -> float:
        """The plan's landing time [s]."""
        return self.start_s + self.duration_s

    @property
    def node_times_s(self) -> np.ndarray:
        return self.start_s + self.duration_s * np.linspace(0.0, 1.0, self.controls.shape[1] + 1)

    def command(self, t_s) -> np.ndarray:
        """The commands held at time(s) ``t_s`` [s]: (2,) or (2, n), throttle [-] and gimbal [rad]."""
        K = self.controls.shape[1]
        index = np.clip(np.floor((np.asarray(t_s) - self.start_s) / self.duration_s * K + 1e-9), 0, K - 1)
        return self.controls[:, index.astype(int)]

    def switch_times(self, t0_s: float, t1_s: float) -> np.ndarray:
        """The plan's control switches inside ``(t0, t1)`` [s]."""
        t = self.node_times_s
        return t[(t > t0_s + EPS_S) & (t < t1_s - EPS_S)]


@dataclass
class Flight:
    """What one method flew: segments (SI), states at their ends, re-solves, estimates, plans."""

    method: str
    segments: dict = field(default_factory=dict)
    states: list = field(default_factory=list)
    resolves: list = field(default_factory=list)
    estimates: list = field(default_factory=list)
    plans: list = field(default_factory=list)


def fly(truth: Truth, flight: Flight, x: np.ndarray, t0_s: float, t1_s: float, plan: Plan) -> tuple:
    """Fly ``plan``'s commands from ``t0`` to ``t1`` [s] in the truth, appending segments.

    Returns the state and the commands flown as ``(dt, u)`` pieces (non-dimensional, for the estimator).
    """
    cuts = np.unique(np.concatenate([[t0_s, t1_s], plan.switch_times(t0_s, t1_s), truth.gust_times(t0_s, t1_s)]))
    flown = []
    for a, b in itertools.pairwise(cuts):
        command = plan.command(0.5 * (a + b))
        segment = truth.segment(float(a), float(b), command)
        x = truth.fly(x, segment)
        for key, value in segment.items():
            flight.segments.setdefault(key, []).append(value)
        flight.states.append(x * truth.problem.scales.state_si)
        flown.append(((b - a) / truth.problem.scales.time_s, command))
    return x, flown


def fly_open_loop(truth: Truth, plan: Plan, final_time_s: float) -> Flight:
    """Play ``plan``'s controls back in the truth, no feedback."""
    flight = Flight("open_loop")
    x = truth.problem.x0.copy()
    flight.states.append(x * truth.problem.scales.state_si)
    fly(truth, flight, x, 0.0, final_time_s, plan)
    return flight


ESTIMATED = ("thrust_factor", "aero_factor", "wind_x_mps")
"""What the guidance estimates: thrust and aerodynamic forces over their nominal values [-], horizontal wind [m/s]."""


def planner_parameters(problem: Problem, estimate: np.ndarray):
    """``problem``'s model parameters with an :data:`ESTIMATED` vector applied."""
    theta = model_parameter_values(problem.params)
    theta[0] *= estimate[0]
    theta[3] *= estimate[1]
    theta[4] = estimate[2] / problem.scales.velocity_mps
    return with_model_parameters(problem.params, theta)


class FactorEstimator:
    """A Kalman filter on the thrust and aerodynamic factors and the horizontal wind.

    The estimate (:data:`ESTIMATED`) follows a random walk of ``drift`` per
    square-root second (the wind: ``drift`` times its prior) from a prior of
    standard deviation ``prior`` around 1 (the wind ``wind_prior_mps`` around 0).
    Each flown interval is one measurement: the measured end velocity and mass
    against the planner's model flown from the measured start state under the
    commands actually sent (RK4 per segment), linearised at the current
    estimate by finite differences, with ``noise_mps`` standard deviation per
    velocity axis (navigation noise and unmodelled forces such as gusts) and
    ``noise_kg`` on the mass. The mass flow separates the thrust factor from
    the drag: in the belly-flop the engine pushes along the same horizontal
    line as a head- or tailwind's drag.
    """

    MEASURED = (3, 4, 6)  # vx, vy, mass

    def __init__(self, problem: Problem, guidance: Guidance, noise_mps: float):
        self.problem, g = problem, guidance
        s = problem.scales
        v_noise = noise_mps / s.velocity_mps
        self.noise = np.array([v_noise, v_noise, g.estimation_noise_kg / s.mass_kg])
        self.drift = np.array([g.estimation_drift, g.estimation_drift, g.estimation_drift * g.estimation_wind_mps])
        self.estimate = np.array([1.0, 1.0, 0.0])
        self.prior_std = np.array([g.estimation_prior, g.estimation_prior, g.estimation_wind_mps])
        self.covariance = np.diag(self.prior_std**2)
        self.measurements = 0

    def _predict(self, estimate: np.ndarray, x: np.ndarray, segments: list) -> np.ndarray:
        params = planner_parameters(self.problem, estimate)
        for dt, u in segments:
            x = rk4_step(lambda xi, ui: dynamics(xi, ui, params, numpy_ops), x, u, dt, self.problem.substeps)
        return x[list(self.MEASURED)]

    def update(self, duration_s: float, x_start: np.ndarray, segments: list, x_end: np.ndarray) -> np.ndarray:
        """Fold in one measured interval (states non-dimensional, ``(dt, u)`` segments); return the estimate."""
        steps = np.array([1e-4, 1e-4, 1e-2])
        base = self._predict(self.estimate, x_start, segments)
        columns = [self._predict(self.estimate + step, x_start, segments) for step in np.diag(steps)]
        H = (np.column_stack(columns) - base[:, None]) / steps
        P = self.covariance + np.diag(self.drift**2) * duration_s
        S = H @ P @ H.T + np.diag(self.noise**2)
        gain = P @ H.T @ np.linalg.inv(S)
        self.estimate = self.estimate + gain @ (x_end[list(self.MEASURED)] - base)
        self.estimate[:2] = np.clip(self.estimate[:2], *FACTOR_RANGE)
        self.covariance = (np.eye(3) - gain @ H) @ P
        self.measurements += 1
        return self.estimate

    def alternative(self, x: np.ndarray, sigmas: float) -> np.ndarray | None:
        """The estimate moved ``sigmas`` standard deviations along its least-certain direction, to the side
        where the wind opposes the horizontal velocity of ``x``: the same drag now, more as the vehicle slows.
        Its factors are kept in :data:`FACTOR_RANGE`, as the estimate's are.
        None before the first measurement (every direction is as uncertain as the prior)."""
        if not self.measurements:
            return None
        prior = self.prior_std  # directions compared in prior standard deviations, not units
        variances, directions = np.linalg.eigh(self.covariance / np.outer(prior, prior))
        step = sigmas * math.sqrt(variances[-1]) * directions[:, -1] * prior
        moved = self.estimate + (step if step[2] * x[3] < 0 else -step)
        moved[:2] = np.clip(moved[:2], *FACTOR_RANGE)
        return moved


@dataclass(frozen=True)
class Attempt:
    """One re-solve's question to the :class:`Planner`: land at ``landing_s`` [s] from ``x`` (non-dimensional)
    measured at ``t_s`` [s], with the :data:`ESTIMATED` ``factors``, warm from the ``previous`` plan; ``cap`` a
    throttle reserve, ``free_time`` a free landing time, ``max_iter`` Ipopt's limit (None: the guidance's)."""

    x: np.ndarray
    t_s: float
    landing_s: float
    factors: np.ndarray
    previous: Plan
    cap: float | None = None
    free_time: bool = False
    max_iter: int | None = None


class Planner:
    """Re-solves the parametric NLP from a measured state for the time left.

    ``nlp`` fixes the landing time; ``free_nlp`` lets it move within
    ``time.final_time_max_s``, the last resort when the fixed-time problem has
    become infeasible. Both are built before the flight, so that no re-solve's
    time includes building (or compiling) one.
    """

    def __init__(self, nlp: FlipNlp, problem: Problem, guidance: Guidance, free_nlp: FlipNlp):
        self.nlp, self.problem, self.guidance, self.free_nlp = nlp, problem, guidance, free_nlp

    @property
    def nominal_final_time_s(self) -> float:
        return self.problem.final_time * self.problem.scales.time_s

    def problem_at(self, x: np.ndarray, t_s: float, final_time_s: float, estimate: np.ndarray) -> Problem:
        """The nominal problem from ``x`` at ``t_s`` to ``final_time_s``, with an :data:`ESTIMATED` vector applied."""
        p, ts = self.problem, self.problem.scales.time_s
        m_dry, m_wet = p.mass_bounds
        latest = p.final_time_bounds[1] - t_s / ts
        return dataclasses.replace(
            p,
            x0=x,
            final_time=(final_time_s - t_s) / ts,
            final_time_bounds=(min(self.guidance.flyout_s / ts, latest), latest),
            params=planner_parameters(p, estimate),
            mass_bounds=(m_dry, max(m_wet, float(x[6]))),
        )

    def guess(self, plan: Plan, x: np.ndarray, t_s: float, final_time_s: float) -> Guess:
        """``plan`` resampled on the grid from ``t_s`` to ``final_time_s``, starting at ``x``; multipliers kept."""
        K = self.problem.nodes
        new_t = t_s + (final_time_s - t_s) * np.linspace(0.0, 1.0, K + 1)
        states = np.array([np.interp(new_t, plan.node_times_s, row) for row in plan.states])
        states[:, 0] = x
        controls = plan.command(0.5 * (new_t[1:] + new_t[:-1]))
        return Guess(states, controls, (final_time_s - t_s) / self.problem.scales.time_s, plan.multipliers)

    def solve(self, attempt: Attempt) -> tuple[Plan | None, str, int]:
        """One re-solve: ``(plan or None, Ipopt status, iterations)``."""
        a = attempt
        problem = self.problem_at(a.x, a.t_s, a.landing_s, a.factors)
        guess = self.guess(a.previous, a.x, a.t_s, a.landing_s)
        nlp = self.free_nlp if a.free_time else self.nlp
        guess.multipliers = nlp.fitted_multipliers(guess.multipliers)
        max_iter = self.guidance.max_iterations if a.max_iter is None else a.max_iter
        result = nlp.solve(guess, max_iter=max_iter, problem=problem, throttle_cap=a.cap)
        if not result.converged:
            return None, result.status, result.iterations
        duration_s = result.final_time * self.problem.scales.time_s
        plan = Plan(a.t_s, duration_s, result.states, result.controls, result.multipliers, a.free_time)
        return plan, result.status, result.iterations


ORACLE_ITERATIONS = 500  # generous: the question is whether a solution exists, not how fast
ORACLE_LATER_GUESSES_S = (0.0, 5.0, 10.0)  # free-time starts: the nominal landing, and these much later [s]


def oracle_verdict(
    planner: Planner, x0: np.ndarray, landing_s: float, factors: np.ndarray, nominal: Plan
) -> bool | None:
    """Does the planner's NLP from ``x0`` at t = 0 with the :data:`ESTIMATED` ``factors`` have a solution?
    Tried with the fixed landing ``landing_s`` [s], then with a free one started from each of
    :data:`ORACLE_LATER_GUESSES_S` after it, :data:`ORACLE_ITERATIONS` each.

    Returns ``None`` when no start converged, else whether the first that did needed a free landing time.
    """
    starts = [(False, 0.0)] + [(True, later) for later in ORACLE_LATER_GUESSES_S]
    for free_time, later in starts:
        attempt = Attempt(x0, 0.0, landing_s + later, factors, nominal, free_time=free_time, max_iter=ORACLE_ITERATIONS)
        plan, _, _ = planner.solve(attempt)
        if plan is not None:
            return free_time
    return None


def landable(truth: Truth, planner: Planner, nominal: Plan) -> bool | None:
    """Could any guidance land this run? The planner's NLP from the truth's initial state at t = 0,
    given the truth's constant thrust and aerodynamic factors and steady wind (not its drift, gusts,
    I_sp, lag or misalignment), has a solution from one of :func:`oracle_verdict`'s starts (the
    nominal landing time fixed, or free from it and from later landings).

    ``False`` means that no start converged: a local solver's verdict, very likely but not provably
    beyond the vehicle. ``None`` when the truth flies another aerodynamic model: the planner's
    cannot represent it.
    """
    if truth.case.disturbance.truth_aero:
        return None
    d = truth.draw
    factors = np.array([1.0 + d.thrust_bias, 1.0 + d.aero_factor, d.wind_mps])
    return oracle_verdict(planner, truth.problem.x0, nominal.end_s, factors, nominal) is not None


def measure(x: np.ndarray, noise_nd: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The navigation's estimate of ``x``: Gaussian noise of ``noise_nd`` (8,) standard deviations added."""
    return x + noise_nd * rng.standard_normal(x.size) if np.any(noise_nd) else x.copy()


def navigation_noise(truth: Truth) -> np.ndarray:
    """Standard deviations of the measured state (8,), non-dimensional; mass and gimbal are exact."""
    d, scale = truth.case.disturbance, truth.problem.scales.state_si
    pos, vel = d.nav_position_m, d.nav_velocity_mps
    si = np.array([pos, pos, np.radians(d.nav_pitch_deg), vel, vel, np.radians(d.nav_pitch_rate_degps), 0.0, 0.0])
    return si / scale


def fly_closed_loop(
    truth: Truth,
    planner: Planner,
    nominal: Plan,
    *,
    estimate: bool,
    reserve: float,
    method: str = "closed_loop",
    record_plans: bool = False,
    estimator: FactorEstimator | None = None,
) -> Flight:
    """Fly one run with re-planning (see the module docstring); the first plan starts from ``nominal``.

    ``estimator`` (default: a :class:`FactorEstimator` for this run) is anything with its
    ``estimate``, ``update`` and ``alternative``, used when ``estimate`` is true.
    """
    g, p = planner.guidance, planner.problem
    rng = np.random.default_rng(truth.draw.nav_seed)
    noise = navigation_noise(truth)
    if estimator is None:
        estimator = FactorEstimator(p, g, max(g.estimation_noise_mps, truth.case.disturbance.nav_velocity_mps))
    cap = p.throttle_bounds[1] - reserve if reserve > 0 else None
    use_alternative = estimate and g.alternative_sigmas > 0
    flight = Flight(method)
    x = truth.problem.x0.copy()
    flight.states.append(x * truth.problem.scales.state_si)
    plan, t, arrival = nominal, 0.0, None  # arrival: (time [s], plan or None) of the re-solve still computing
    measured = measure(x, noise, rng)
    while t < plan.end_s - EPS_S:
        if arrival is not None and t > arrival[0] - EPS_S:
            plan, arrival = arrival[1] or plan, None
        if arrival is None and (plan.end_s - t > g.flyout_s + EPS_S or t == 0.0):
            alternative = estimator.alternative(measured, g.alternative_sigmas) if use_alternative else None
            hypotheses = estimator.estimate, alternative
            new, cap, latency_s = _replan(planner, flight, plan, measured, t, hypotheses, cap, record_plans)
            if latency_s > 0:
                arrival = t + latency_s, new
            else:
                plan = new or plan
        tf = plan.end_s
        t_next = t + g.replan_every_s if tf - t - g.replan_every_s > g.flyout_s + EPS_S else tf
        x, flown = fly(truth, flight, x, t, t_next, plan)
        previous, measured = measured, measure(x, noise, rng)
        if estimate:
            factors = estimator.update(t_next - t, previous, flown, measured)
            flight.estimates.append((t_next, *factors.tolist()))
        t = t_next
    return flight


def _replan(planner: Planner, flight: Flight, plan: Plan, measured, t, hypotheses, cap, record_plans) -> tuple:
    """One re-plan: ``(the new plan or None, the throttle cap from now on, its latency [s])``.

    ``hypotheses`` are the estimate and its alternative (:meth:`FactorEstimator.alternative`,
    or None). Fixed landing time: the estimate with the reserve, while it is
    kept; without the reserve (released for good by the first attempt with it
    that fails) the alternative, then the estimate; then a free landing time
    (the next re-plan aims at the time it chose). Once a free landing time
    has been needed, the next re-plan tries it first and the fixed time
    second: the problem that just failed would most likely fail again. Each
    attempt may spend ``guidance.max_iterations`` Ipopt
    iterations, the one with the reserve at most one re-plan interval's
    (``guidance.solver_iterations_per_s``). Every attempt starts from the
    previous plan and its multipliers; after a re-plan that
    failed every attempt, the free-time attempt starts from a landing
    ``guidance.retime_guess_s`` later than the plan's. The latency is the
    whole re-plan intervals beyond the first that its iterations need at
    ``guidance.solver_iterations_per_s`` (0: none, as if the solver took no time).
    """
    start, g = time.perf_counter(), planner.guidance
    tf = plan.end_s
    stuck = bool(flight.resolves) and not flight.resolves[-1]["accepted"]
    later_s = g.retime_guess_s if stuck else 0.0
    estimate, alternative = hypotheses
    fixed, free, other = (None, False, False), (None, True, False), (None, False, True)  # (cap, free time, alternative)
    others, frees = [other] * (alternative is not None), [free] * g.free_time_fallback
    if plan.free_time:
        attempts = [free, fixed]
    else:
        attempts = [(cap, False, False)] * (cap is not None) + [*others, fixed, *frees]
    per_interval = g.solver_iterations_per_s * g.replan_every_s
    reserve_limit = min(g.max_iterations, max(int(per_interval), 1)) if per_interval else g.max_iterations
    iterations, released, retimed = 0, False, False
    for attempt_cap, free_time, on_alternative in attempts:
        landing_s = tf + later_s if free_time else tf
        limit = reserve_limit if attempt_cap is not None else g.max_iterations
        factors = alternative if on_alternative else estimate
        asked = Attempt(measured, t, landing_s, factors, plan, cap=attempt_cap, free_time=free_time, max_iter=limit)
        new, status, more = planner.solve(asked)
        iterations, retimed = iterations + more, retimed or free_time
        if new is not None:
            break
        released = released or attempt_cap is not None
    if released:
        cap = None
    wall = time.perf_counter() - start
    latency_s = g.replan_every_s * max(math.ceil(iterations / per_interval) - 1, 0) if per_interval else 0.0
    flight.resolves.append(
        {
            "t_s": t,
            "wall_s": wall,
            "status": status,
            "iterations": iterations,
            "latency_s": latency_s,
            "accepted": new is not None,
            "released": released,
            "retimed": retimed,
            "alternative": new is not None and on_alternative,
        }
    )
    if new is not None and record_plans:
        flight.plans.append(new)
    return new, cap, latency_s
