"""What a fast flip and a given landing time cost in fuel: Ipopt optima along a limit, each verified.

``flip_front`` solves case after case with the flip limited to each value
(:mod:`flipnlp.transcription.flip_window`), from the unconstrained optimum down to infeasibility;
``time_front`` solves over fixed landing times, and the free-time optimum.
All solves share one built solver (the limits are bounds, t_f a parameter).
"""

from __future__ import annotations

import dataclasses

from flipnlp.problem import Problem
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.solvers.nlp import NlpResult, shared_nlp
from flipnlp.verification import verify


def _point(problem: Problem, result: NlpResult) -> dict:
    v = verify(problem, result.controls, result.final_time, result.states)
    return {
        "status": result.status,
        "verified": bool(result.converged and v.passed),
        "fuel_kg": v.fuel_kg,
        "flip_time_s": v.flip_time_s,
        "final_time_s": result.final_time * problem.scales.time_s,
        "iterations": result.iterations,
        "solve_time_s": result.solve_time_s,
        "failures": v.failures,
    }


def flip_front(problem: Problem, limits_s: list[float], *, evaluation: Evaluation = IN_VM) -> list[dict]:
    """One verified point per flip limit [s] (``limit_s`` None: unconstrained), fixed t_f."""
    nlp = shared_nlp(problem, evaluation=evaluation)
    points = []
    for limit in [None, *limits_s]:
        limited = dataclasses.replace(problem, flip_limit=None if limit is None else limit / problem.scales.time_s)
        points.append({"limit_s": limit, **_point(limited, nlp.solve(problem=limited))})
    return points


def time_front(
    problem: Problem, final_times_s: list[float], *, evaluation: Evaluation = IN_VM
) -> tuple[list[dict], dict]:
    """Verified points over fixed landing times [s], and the free-time optimum (flip free)."""
    free = dataclasses.replace(problem, flip_limit=None)
    nlp = shared_nlp(free, evaluation=evaluation)
    points = []
    for tf in final_times_s:
        fixed = dataclasses.replace(free, final_time=tf / problem.scales.time_s)
        points.append(_point(fixed, nlp.solve(problem=fixed)))
    optimum = shared_nlp(free, free_time=True, evaluation=evaluation)
    return points, _point(free, optimum.solve(problem=free))
