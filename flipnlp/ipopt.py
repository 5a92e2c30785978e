"""High-level Ipopt entry point: case in, verified SI solution out."""

from __future__ import annotations

from flipnlp.nlp import FlipNlp, Guess, NlpResult
from flipnlp.problem import Problem
from flipnlp.solution import Solution, make_solution


def solution_from_nlp(problem: Problem, result: NlpResult, label: str = "ipopt") -> Solution:
    """Verify an :class:`NlpResult` and wrap it as an SI :class:`Solution`."""
    return make_solution(
        problem,
        method=f"{label} ({result.transcription})",
        states=result.states,
        controls=result.controls,
        final_time=result.final_time,
        status=result.status,
        converged=result.converged,
        objective=result.objective,
        iterations=result.iterations,
        solve_time_s=result.solve_time_s,
        history=result.history,
    )


def solve_ipopt(
    problem: Problem,
    transcription: str = "multiple-shooting",
    *,
    free_time: bool = False,
    guess: Guess | None = None,
    verbose: bool = False,
) -> tuple[Solution, NlpResult]:
    """Solve the NLP with Ipopt and verify the optimum by re-simulation.

    Returns the SI solution and the raw non-dimensional result (for warm starts).
    """
    result = FlipNlp(problem, transcription, free_time=free_time).solve(guess, verbose=verbose)
    return solution_from_nlp(problem, result), result
