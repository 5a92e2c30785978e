"""What a fast flip and a given landing time cost in fuel: Ipopt optima along a limit, each verified.

``flip_front`` solves case after case with the flip limited to each value
(:mod:`flipnlp.transcription.flip_window`), from the unconstrained optimum down to infeasibility;
``time_front`` solves over fixed landing times, and the free-time optimum.
All solves share one built solver (the limits are bounds, t_f a parameter); with ``refine`` a point that
converges but does not verify is refined (a new grid, solved in the VM) until it does.
"""

from __future__ import annotations

import dataclasses

from flipnlp.problem import Problem
from flipnlp.solution import solved_problem
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.solvers.nlp import FlipNlp, NlpResult, shared_nlp
from flipnlp.solvers.refine import refine as refine_mesh
from flipnlp.studies.flip_phases import solve_flip_phases
from flipnlp.verification import verify


def _point(problem: Problem, nlp: FlipNlp, result: NlpResult, refine: bool) -> dict:
    """One verified point; with ``refine`` a converged solve that does not verify is refined first
    (:mod:`flipnlp.solvers.refine`)."""
    problem = solved_problem(problem, result)  # a phased solve chose its durations
    v = verify(problem, result.controls, result.final_time, result.states)
    passes = 0
    if refine and result.converged and not v.passed:
        refined = refine_mesh(nlp, result, problem)
        problem, result, passes = refined.problem, refined.result, len(refined.passes) - 1
        v = verify(problem, result.controls, result.final_time, result.states)
    phases = (
        {"phase_durations_s": [ph.duration * problem.scales.time_s for ph in problem.phases]} if problem.phases else {}
    )
    return phases | {
        "status": result.status,
        "verified": bool(result.converged and v.passed),
        "fuel_kg": v.fuel_kg,
        "flip_time_s": v.flip_time_s,
        "final_time_s": result.final_time * problem.scales.time_s,
        "nodes": problem.nodes,
        "refinement_passes": passes,
        "iterations": result.iterations,
        "solve_time_s": result.solve_time_s,
        "failures": v.failures,
    }


def flip_front(
    problem: Problem,
    limits_s: list[float],
    *,
    evaluation: Evaluation = IN_VM,
    refine: bool = False,
    flip_phase: bool = True,
) -> list[dict]:
    """One verified point per flip limit [s] (``limit_s`` None: unconstrained), fixed t_f; ``refine`` refines
    the points that converge but do not verify; with ``flip_phase`` each limited point also carries the limit
    as a phase (``"phase"``: :mod:`flipnlp.studies.flip_phases`, from the window's solve when it converged)."""
    nlp = shared_nlp(problem, evaluation=evaluation)
    points = []
    for limit in [None, *limits_s]:
        limited = dataclasses.replace(problem, flip_limit=None if limit is None else limit / problem.scales.time_s)
        result = nlp.solve(problem=limited)
        point = {"limit_s": limit, **_point(limited, nlp, result, refine)}
        if flip_phase and limit is not None and result.converged:
            phased, phase_nlp, phase_result = solve_flip_phases(limited, result, limit)
            point["phase"] = _phase_point(phased, phase_nlp, phase_result, limit, refine)
        points.append(point)
    return points


def _phase_point(problem: Problem, nlp: FlipNlp, result: NlpResult, limit_s: float, refine: bool) -> dict:
    """A flip-phase solve as a point (refined as :func:`_point`; ``phase_durations_s``: hold, flip, arrival,
    land), verified only if its dense flip meets the limit."""
    point = _point(problem, nlp, result, refine)
    within = point["flip_time_s"] <= limit_s + 1e-9
    failures = point["failures"] + ([] if within else [f"flip time {point['flip_time_s']:.3g} s > {limit_s:g} s"])
    return point | {"verified": point["verified"] and within, "failures": failures}


def time_front(
    problem: Problem, final_times_s: list[float], *, evaluation: Evaluation = IN_VM, refine: bool = False
) -> tuple[list[dict], dict]:
    """Verified points over fixed landing times [s], and the free-time optimum (flip free); ``refine`` as in
    :func:`flip_front`."""
    free = dataclasses.replace(problem, flip_limit=None)
    nlp = shared_nlp(free, evaluation=evaluation)
    points = []
    for tf in final_times_s:
        fixed = dataclasses.replace(free, final_time=tf / problem.scales.time_s)
        points.append(_point(fixed, nlp, nlp.solve(problem=fixed), refine))
    optimum = shared_nlp(free, free_time=True, evaluation=evaluation)
    return points, _point(free, optimum, optimum.solve(problem=free), refine)
