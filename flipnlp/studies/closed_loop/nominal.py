"""The closed loop's planner and its nominal plan, built once per process and case.

:func:`planner_problem` is the case's problem as the guidance plans it; :func:`nominal_plan` its verified optimum
with the :class:`~flipnlp.studies.closed_loop.guidance.Planner` that re-solves it in flight; :func:`lqr_tracking`
the plan LQR tracks and its gains.
"""

from __future__ import annotations

import dataclasses
import math

from flipnlp.case import Case
from flipnlp.solvers.codegen import IN_VM, Evaluation

_NOMINAL, _GAINS = {}, {}  # per process and (case, evaluation): the nominal plan and planner; LQR's plan and gains


def _nominal_key(case: Case, evaluation: Evaluation) -> tuple:
    from flipnlp.io.export import case_toml

    return case_toml(case), evaluation


def planner_problem(case: Case):
    """The closed-loop planner's problem: the case's, with ``[guidance]``'s upright stretch before t_f, its throttle
    slew limit and effort, atmosphere (density falling from the pad's), gimbal servo, aerodynamic shape (parameters
    when estimated), gate (the plans end ``gate_height_m`` above the pad, sinking at ``gate_speed_mps``), approach
    floor (``approach_floor_mps``, ``approach_floor_s``: :func:`flipnlp.problem.approach_floor`) and fuel reserve
    (the lowest mass ``fuel_reserve_kg`` above the dry mass)."""
    from flipnlp.problem import build_problem

    problem, g = build_problem(case), case.guidance
    s = problem.scales
    rate = math.radians(g.upright_pitch_rate_degps) / s.state_si[5]
    upright = (g.upright_final_s / s.time_s, math.radians(g.upright_pitch_deg), rate)
    slew = g.throttle_rate_max_per_s * s.time_s if g.throttle_rate_max_per_s else math.inf
    height = g.density_scale_height_m / s.length_m if g.density_scale_height_m else math.inf
    params = dataclasses.replace(problem.params, density_scale_height=height, density_base_y=problem.target[1])
    params = dataclasses.replace(params, aero_shape_free=g.estimate and g.estimation_shape_prior > 0)  # fitted
    if g.gimbal_rate_max_degps:
        params = dataclasses.replace(params, gimbal_rate_max=math.radians(g.gimbal_rate_max_degps) * s.time_s)
    effort = g.throttle_effort_weight * problem.fuel_weight * params.thrust_max / params.exhaust_velocity
    floor = (g.approach_floor_mps / s.velocity_mps, g.approach_floor_s / s.time_s)
    m_dry, m_wet = problem.mass_bounds
    problem = dataclasses.replace(
        problem, upright=upright, throttle_rate_max=slew, params=params, throttle_effort=effort, approach_floor=floor,
        mass_bounds=(m_dry + g.fuel_reserve_kg / s.mass_kg, m_wet),
    )  # fmt: skip
    if not g.gate_height_m:
        return problem
    target = problem.target.copy()
    target[1] += g.gate_height_m / s.length_m
    target[4] = -g.gate_speed_mps / s.velocity_mps
    return dataclasses.replace(problem, target=target)


def verified_plan(nlp, problem, what: str, throttle_cap: float | None = None):
    """``problem``'s optimum from ``nlp`` (cold, optionally with a ``throttle_cap``) as a plan from t = 0.

    Raises
    ------
    RuntimeError
        It does not converge or does not verify (the message starts with ``what``).
    """
    from flipnlp.studies.closed_loop.flight import Plan
    from flipnlp.verification import verify

    result = nlp.solve(problem=problem, throttle_cap=throttle_cap)
    check = verify(problem, result.controls, result.final_time, result.states)
    if not (result.converged and check.passed):
        raise RuntimeError(f"{what} did not verify ({result.status}; {', '.join(check.failures)})")
    return Plan(0.0, result.final_time * problem.scales.time_s, result.states, result.controls, result.multipliers)


def nominal_plan(case: Case, evaluation: Evaluation = IN_VM):
    """The planner's nominal optimum (verified) and its planner, built once per process and case."""
    key = _nominal_key(case, evaluation)
    if key not in _NOMINAL:
        from flipnlp.solvers.nlp import shared_nlp
        from flipnlp.studies.closed_loop.guidance import Planner

        problem = planner_problem(case)
        nlp = shared_nlp(problem, evaluation=evaluation)
        plan = verified_plan(nlp, problem, "the nominal optimum")
        planner = Planner(nlp, problem, case.guidance, shared_nlp(problem, free_time=True, evaluation=evaluation))
        _NOMINAL[key] = plan, planner
    return _NOMINAL[key]


def lqr_tracking(case: Case, evaluation: Evaluation = IN_VM) -> tuple:
    """The plan LQR tracks and its gains (:func:`flipnlp.studies.closed_loop.lqr.tracking_gains`), once per
    process and case: the planner's optimum with the throttle kept ``lqr.throttle_reserve`` below its maximum
    (verified), so that the feedback can add thrust; the optimum itself with a reserve of 0.

    Raises
    ------
    RuntimeError
        The reserved optimum does not verify.
    """
    key = _nominal_key(case, evaluation)
    if key not in _GAINS:
        from flipnlp.studies.closed_loop.lqr import tracking_gains

        plan, planner = nominal_plan(case, evaluation)
        p, reserve = planner.problem, case.lqr.throttle_reserve
        if reserve > 0:
            plan = verified_plan(planner.nlp, p, "LQR's reserved nominal", p.throttle_bounds[1] - reserve)
        _GAINS[key] = plan, tracking_gains(p, plan, case.lqr)
    return _GAINS[key]
