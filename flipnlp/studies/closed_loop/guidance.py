"""Closed-loop guidance: shrinking-horizon re-planning from the navigation's state.

Every ``guidance.replan_every_s`` the parametric NLP (:class:`~flipnlp.solvers.nlp.FlipNlp`,
one built solver for the whole flight) is re-solved for the time left to the
landing, warm-started from the previous plan resampled on the new grid. The
engine flies the newest accepted plan's commands (zero-order hold on the plan's
own grid). A re-solve that fails is counted and the previous plan flown on.

**Latency.** A flight computer measures, solves, then commands: a plan is applied
``guidance.latency_intervals`` re-plan intervals after its measurement, or later
when its iterations need longer at ``guidance.solver_iterations_per_s`` (the
flight computer's speed, as a count so that runs are reproducible). With
``guidance.predict`` the re-solve starts from the state *predicted* to that
application time: the measured state flown ahead in the planner's model, with the
current estimate, under the commands already committed. A plan that arrives
later still is flown from its arrival, on its own time grid; until then the
previous plan is flown on and no re-solve starts. ``latency_intervals = 0`` is the
zero-latency convention (a plan flown from the instant of its measurement), kept
as an ablation. With less than ``guidance.flyout_s`` left no re-solve starts and the plan flying
is flown out: a plan still computing when the fly-out begins is not flown (docs/model.md says why).

**Tracking.** With ``tracking`` (``guidance.tracking`` for the full guidance) the engine flies the
plan with LQR feedback on the navigation's estimate added at every re-plan instant
(:mod:`~flipnlp.studies.closed_loop.tracking`); the predictor flies those corrected commands.

**The terminal descent.** With ``guidance.descent_hold_s`` a flight that has not reached the pad
when its last plan ends sinks on to ground contact (:func:`~flipnlp.studies.closed_loop.lqr.descend`);
with ``guidance.handover_below_gate`` the descent takes over earlier, at the first interval's end whose
navigation height is at the gate (``guidance.gate_height_m``) or below it.

**The engine's lag.** With ``guidance.engine_time_constant_s`` the filters and the
predictor fly the throttle the engine delivered (:mod:`~flipnlp.studies.closed_loop.engine`)
and the throttle is sent that time constant ahead of the plan (:meth:`Plan.sent`).

Two switchable aids (docs/model.md): the online estimate of the thrust and
aerodynamic factors and the wind (:class:`~flipnlp.studies.closed_loop.estimation.FactorEstimator`),
fed to the planner's model parameters, and a throttle reserve (plans keep the
throttle ``thrust_reserve`` below its maximum; a re-solve that is infeasible with it is repeated without it,
and the re-plans after keep half the reserve, ``guidance.reserve_halvings`` times, before it is released for
good). Without the reserve, a re-plan first tries the estimate's alternative hypothesis
(``guidance.alternative_sigmas``), then the estimate.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from flipnlp.problem import Problem
from flipnlp.sections import Guidance
from flipnlp.solvers.nlp import FlipNlp, Guess
from flipnlp.solvers.ptr import restart_qp_solvers, solve_ptr
from flipnlp.studies.closed_loop.engine import delivered
from flipnlp.studies.closed_loop.estimation import FactorEstimator, planner_parameters, propagate
from flipnlp.studies.closed_loop.flight import EPS_S, Flight, Plan, fly
from flipnlp.studies.closed_loop.lqr import descend
from flipnlp.studies.closed_loop.navigation import Navigation
from flipnlp.studies.closed_loop.tracking import PlanTracker
from flipnlp.studies.closed_loop.truth import Truth


@dataclass(frozen=True)
class Attempt:
    """One re-solve's question to the :class:`Planner`: land at ``landing_s`` [s] from ``x`` (non-dimensional)
    measured at ``t_s`` [s], with the :data:`ESTIMATED` ``factors``, warm from the ``previous`` plan; ``cap`` a
    throttle reserve, ``free_time`` a free landing time, ``max_iter`` the solver's iteration limit (None: the
    guidance's),
    ``solver`` who solves it (None: ``guidance.solver``), ``box`` whether it may end inside
    :attr:`Planner.terminal_box` instead of on the target; ``throttle_now`` the engine's modelled throttle when
    the plan starts [-] (NaN: unknown), from which the plan's first throttle moves at the plans' slew limit."""

    x: np.ndarray
    t_s: float
    landing_s: float
    factors: np.ndarray
    previous: Plan
    cap: float | None = None
    free_time: bool = False
    max_iter: int | None = None
    solver: str | None = None
    box: bool = False
    throttle_now: float = math.nan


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

    @functools.cached_property
    def terminal_box(self) -> np.ndarray:
        """The terminal box of the final re-plans (``guidance.final_box_s``), non-dimensional: half-widths
        ``guidance.final_box_fraction`` of the [touchdown] envelope in x, θ, ω and each velocity component
        (the speed's limit over √2); the height ends on the pad."""
        td, scale = self.problem.case.touchdown, self.problem.scales.state_si[:6]
        each = td.velocity_mps / math.sqrt(2.0)
        si = [td.position_m, 0.0, math.radians(td.pitch_deg), each, each, math.radians(td.pitch_rate_degps)]
        return self.guidance.final_box_fraction * np.array(si) / scale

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
        """One re-solve: ``(plan or None, the solver's status, iterations)``.

        Ipopt's plan is flown when it converged; PTR's (``guidance.solver = "ptr"``: ``guidance.ptr_iterations``
        subproblems from the previous plan with the trust-region weight ``guidance.ptr_trust_region_weight``
        (``guidance.ptr_final_trust_region_weight`` for a landing less than ``guidance.ptr_final_s`` away), and
        more up to the attempt's ``max_iter`` while the iterate does not meet the dynamics) when it
        converged or its last iterate meets the dynamics (``ptr.feasibility_tolerance``): every other
        constraint holds at every PTR iterate.
        """
        a = attempt
        problem = self.problem_at(a.x, a.t_s, a.landing_s, a.factors)
        band = self.guidance.gate_throttle_band
        if band:  # the weight at the previous plan's end
            problem = dataclasses.replace(problem, steady_end=(a.previous.states[6, -1], band))
        guess = self.guess(a.previous, a.x, a.t_s, a.landing_s)
        nlp = self.free_nlp if a.free_time else self.nlp
        guess.multipliers = nlp.fitted_multipliers(guess.multipliers)
        now = None if math.isnan(a.throttle_now) else a.throttle_now
        if (a.solver or self.guidance.solver) == "ptr":
            g = self.guidance
            limit = g.ptr_iterations if a.max_iter is None else a.max_iter
            final = a.landing_s - a.t_s < g.ptr_final_s
            weight = g.ptr_final_trust_region_weight if final else g.ptr_trust_region_weight
            settings = dataclasses.replace(problem.case.ptr, max_iterations=limit, trust_region_weight=weight)
            result = solve_ptr(
                nlp, guess, problem, settings, throttle_cap=a.cap, throttle_now=now, feasible_after=g.ptr_iterations
            )
            flyable = result.converged or result.feasible
        else:
            max_iter = self.guidance.max_iterations if a.max_iter is None else a.max_iter
            box = self.terminal_box if a.box else None
            result = nlp.solve(
                guess, max_iter=max_iter, problem=problem, throttle_cap=a.cap, terminal_box=box, throttle_now=now
            )
            flyable = result.converged
        if not flyable:
            return None, result.status, result.iterations
        duration_s = result.final_time * self.problem.scales.time_s
        multipliers = getattr(result, "multipliers", None)  # Ipopt's, for the next warm start
        plan = Plan(a.t_s, duration_s, result.states, result.controls, multipliers, a.free_time)
        return plan, result.status, result.iterations


class Replanner:
    """The re-plans of one flight: its planner, estimator, throttle cap and the record it keeps in ``flight``.

    ``estimator`` is anything with an ``estimate``, ``update`` and ``alternative``
    (:class:`~flipnlp.studies.closed_loop.estimation.FactorEstimator`); ``reserve`` the throttle kept back [-].
    """

    def __init__(self, planner: Planner, flight: Flight, estimator, *, estimate: bool, reserve: float, record_plans):
        p, g = planner.problem, planner.guidance
        self.planner, self.flight, self.estimator, self.record_plans = planner, flight, estimator, record_plans
        self.guidance, self.throttle_max, self.halvings_left = g, p.throttle_bounds[1], g.reserve_halvings
        self.cap = self.throttle_max - reserve if reserve > 0 else None
        self.use_alternative = estimate and g.alternative_sigmas > 0
        # the solver's iterations the flight computer runs per re-plan interval
        rate = g.ptr_iterations_per_s if g.solver == "ptr" else g.solver_iterations_per_s
        self.iterations_per_s, self.per_interval = rate, rate * g.replan_every_s
        # the iteration limits of a re-plan: the attempt with the reserve's (Ipopt), and all its attempts' together
        counted = self.per_interval > 0
        share = g.reserve_attempt_intervals * self.per_interval
        self.reserve_limit = min(g.max_iterations, max(int(share), 1)) if counted else g.max_iterations
        budget = g.replan_budget_intervals * self.per_interval
        self.budget = max(int(budget), 1) if g.replan_budget_intervals and counted else None
        self.engine_time_constant = g.engine_time_constant_s / p.scales.time_s
        self.throttle_lead_s = g.engine_time_constant_s  # a lag of tau delays a slow command by tau

    @property
    def lead_s(self) -> float:
        """The smallest delay from a measurement to the commands planned from it [s]."""
        return self.guidance.latency_intervals * self.guidance.replan_every_s

    def delivered(self, pieces: list, throttle: float) -> tuple[list, float]:
        """Commanded ``(dt, u)`` pieces as the guidance's engine model delivers them from ``throttle`` [-]."""
        return delivered(pieces, throttle, self.engine_time_constant)

    def replan(
        self, plan: Plan, measured: np.ndarray, t_s: float, throttle: float, flown: Plan | None = None
    ) -> tuple[float, Plan | None]:
        """One re-plan from the state measured at ``t_s`` [s], the engine's modelled throttle then ``throttle``:
        ``(the time its plan is applied [s], plan or None)``; ``flown``: what the engine flies meanwhile
        (``plan`` with the tracking's feedback; default ``plan``)."""
        g, start = self.guidance, time.perf_counter()
        start_s = min(t_s + self.lead_s, plan.end_s)
        predicting = g.predict and start_s > t_s
        time_s = self.planner.problem.scales.time_s
        commanded = (flown or plan).pieces(t_s, start_s, time_s, self.throttle_lead_s) if predicting else []
        pieces, throttle_then = self.delivered(commanded, throttle)
        predicted: dict = {}  # per hypothesis: the attempts with the same factors share one prediction

        def initial(factors: np.ndarray) -> np.ndarray:  # where the plan starts, under these factors
            if not predicting:
                return measured
            key = factors.tobytes()
            if key not in predicted:
                predicted[key] = propagate(self.planner.problem, factors, measured, pieces)
            return predicted[key]

        alternative = self.estimator.alternative(measured, g.alternative_sigmas) if self.use_alternative else None
        new, record = self._attempts(plan, initial, start_s if predicting else t_s, alternative, throttle_then)
        intervals = math.ceil(record["iterations"] / self.per_interval) if self.per_interval else 1
        extra_s = g.replan_every_s * max(intervals - 1, 0)
        latency_s = start_s - t_s + extra_s
        charged_s = record["iterations"] / self.iterations_per_s if self.iterations_per_s else 0.0
        wall_s = time.perf_counter() - start
        record.update(t_s=t_s, wall_s=wall_s, charged_s=charged_s, latency_s=latency_s, late=extra_s > 0)
        self.flight.resolves.append(record)
        if new is not None and self.record_plans:
            self.flight.plans.append(new)
        return t_s + latency_s, new

    def _attempts(self, plan: Plan, initial, t_s: float, alternative, throttle: float) -> tuple[Plan | None, dict]:
        """Ask the planner in turn until one attempt converges: ``(the plan or None, the re-solve's record)``.

        Each attempt plans from ``initial(factors)``, the state at ``t_s`` [s] under its hypothesis, with the
        engine's modelled ``throttle`` then [-].

        Fixed landing time: the estimate with the reserve, while it is kept (an attempt with it that fails
        halves or releases it, :meth:`_shrink_reserve`); without the reserve the alternative, then the estimate;
        then a free landing time (the next re-plan aims at the time it chose). With less than
        ``guidance.final_box_s`` left, one attempt only: the plan's landing time, no reserve, ending inside
        :attr:`Planner.terminal_box`. Once a free landing time has been needed, the next re-plan tries it first
        and the fixed time second: the problem that just failed would most likely fail again. Each attempt may
        spend ``guidance.max_iterations`` Ipopt iterations, the one with the reserve at most
        ``guidance.reserve_attempt_intervals`` re-plan intervals'; with PTR each runs ``guidance.ptr_iterations``
        subproblems, the free landing time after a re-plan that failed up to ``guidance.ptr_max_iterations`` while
        its iterate does not meet the dynamics.
        With ``guidance.replan_budget_intervals`` the attempts together spend at most that many intervals'
        iterations (the last one cut short, the rest not tried). Every attempt starts from the previous plan and its
        multipliers; after a re-plan that failed every attempt, the free-time attempt starts from a landing
        ``guidance.retime_guess_s`` later than the plan's, and then or from a fixed-time plan at least
        ``guidance.retime_guess_fraction`` of the time left later.
        """
        g, flight = self.guidance, self.flight
        stuck = bool(flight.resolves) and not flight.resolves[-1]["accepted"]
        later_s = g.retime_guess_s if stuck else 0.0
        if not plan.free_time:  # a first re-timing: a share of the time left later (not again from its landing)
            later_s = max(later_s, g.retime_guess_fraction * (plan.end_s - t_s))
        # cap, free time, alternative, box
        fixed, free, other = (None, False, False, False), (None, True, False, False), (None, False, True, False)
        boxed = (None, False, False, True)
        others, frees = [other] * (alternative is not None), [free] * g.free_time_fallback
        if plan.end_s - t_s < g.final_box_s - EPS_S:
            attempts = [boxed]
        elif plan.free_time:
            attempts = [free, fixed]
        else:
            attempts = [(self.cap, False, False, False)] * (self.cap is not None) + [*others, fixed, *frees]
        iterations, released, retimed = 0, False, False
        for cap, free_time, on_alternative, box in attempts:
            landing_s = plan.end_s + later_s if free_time else plan.end_s
            if g.solver == "ptr":  # the re-timing after a failed re-plan may go on while it cannot be flown
                limit = g.ptr_max_iterations if free_time and stuck else g.ptr_iterations
            else:
                limit = self.reserve_limit if cap is not None else g.max_iterations
            if self.budget is not None:  # what the attempts before left of the re-plan's iterations
                if iterations >= self.budget:
                    break
                limit = min(limit, self.budget - iterations)
            factors = alternative if on_alternative else self.estimator.estimate
            x = initial(factors)
            asked = Attempt(x, t_s, landing_s, factors, plan, cap, free_time, limit, box=box, throttle_now=throttle)
            new, status, more = self.planner.solve(asked)
            iterations, retimed = iterations + more, retimed or free_time
            if new is not None:
                break
            released = released or cap is not None
        if released:
            self._shrink_reserve()
        record = {
            "status": status,
            "iterations": iterations,
            "accepted": new is not None,
            "released": released,
            "retimed": retimed,
            "alternative": new is not None and on_alternative,
            "boxed": box,
        }
        return new, record

    def _shrink_reserve(self) -> None:
        """After a re-plan the reserve made infeasible: halve it (``guidance.reserve_halvings`` times at most)
        for the re-plans after, then release it for good."""
        if self.halvings_left > 0:
            self.halvings_left -= 1
            self.cap = self.throttle_max - 0.5 * (self.throttle_max - self.cap)
        else:
            self.cap = None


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
    tracking: str = "off",
    trim: bool = False,
) -> Flight:
    """Fly one run with re-planning (see the module docstring); the first plan starts from ``nominal``.

    ``estimate``: fold each interval into ``estimator`` (default: a
    :class:`~flipnlp.studies.closed_loop.estimation.FactorEstimator` for this run) and plan with its estimate;
    ``reserve``: the throttle plans keep back [-]; ``tracking``: the feedback around the plan flown
    (:mod:`~flipnlp.studies.closed_loop.tracking`; ``guidance.tracking`` for the full guidance); ``trim``: send the
    gimbal commands less the servo offset estimated from the encoder (:mod:`~flipnlp.studies.closed_loop.trim`).
    """
    g, p = planner.guidance, planner.problem
    restart_qp_solvers()  # this flight's re-plans depend on it alone
    navigation = Navigation(truth, p, g, trim=trim)
    if estimator is None:
        noise_mps = max(g.estimation_noise_mps, navigation.interval_noise_mps)
        estimator = FactorEstimator(p, g, noise_mps, mass_read=navigation.sensors.perfect)
    flight = Flight(method)
    replanner = Replanner(planner, flight, estimator, estimate=estimate, reserve=reserve, record_plans=record_plans)
    z = flight.start(truth)
    plan, t, arrival = nominal, 0.0, None  # arrival: (time [s], plan or None) of the re-solve still computing
    throttle = math.nan  # the guidance's engine model: the throttle delivered (NaN: at the first command)
    measured = navigation.start(z)
    tracker = PlanTracker(planner, tracking)
    while t < plan.end_s - EPS_S and flight.contact_s is None:
        plan, arrival = _arrived(plan, arrival, t)
        flown_plan = tracker.corrected(plan, measured, t, estimator.estimate)
        if arrival is None and (plan.end_s - t > g.flyout_s + EPS_S or t == 0.0):
            before = plan
            plan, arrival = _arrived(plan, replanner.replan(plan, measured, t, throttle, flown_plan), t)
            if plan is not before:  # zero latency: the new plan flies from now
                flown_plan = tracker.corrected(plan, measured, t, estimator.estimate)
        tf = plan.end_s
        # less than the fly-out left after this interval: to the end on this plan, whatever arrives meanwhile
        # (with the handover below the gate, interval by interval, so that the descent may take over)
        flyout = tf - t - g.replan_every_s <= g.flyout_s + EPS_S
        t_next = tf if flyout and not g.handover_below_gate else min(t + g.replan_every_s, tf)
        arrival = None if flyout else arrival
        z, flown = fly(truth, flight, z, t, t_next, flown_plan, replanner.throttle_lead_s, navigation.trim)
        flown, throttle = replanner.delivered(flown, throttle)
        previous, measured = measured, navigation.step(z, flown, estimator.estimate)
        if estimate and flight.contact_s is None:
            start, end = navigation.interval(previous, measured)
            factors = estimator.update(t_next - t, start, flown, end)
            flight.estimates.append((t_next, *factors.tolist()))
        t = t_next
        if g.handover_below_gate and measured[1] <= p.target[1]:
            break  # at the gate's height or below it: the descent takes over
    if flight.contact_s is None and g.descent_hold_s > 0:
        descend(truth, flight, navigation, p, (z, measured, throttle), estimator.estimate, t)
    return flight


def _arrived(plan: Plan, arrival: tuple | None, t_s: float) -> tuple[Plan, tuple | None]:
    """The plan to fly at ``t_s`` [s] and the re-solve still computing: ``arrival`` = (time, plan or None)."""
    if arrival is not None and t_s > arrival[0] - EPS_S:
        return arrival[1] or plan, None
    return plan, arrival
