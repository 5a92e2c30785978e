"""High-level Ipopt entry point: case in, verified SI solution out."""

from __future__ import annotations

from flipnlp.problem import Problem
from flipnlp.solution import Solution
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.solvers.nlp import Guess, NlpResult, shared_nlp


def solution_from_nlp(problem: Problem, result: NlpResult, label: str = "ipopt") -> Solution:
    """Verify an :class:`NlpResult` and wrap it as an SI :class:`Solution` (with its active set)."""
    return Solution.from_result(
        problem, result, f"{label} ({result.transcription})", active_bounds=result.active_bounds
    )


def solve_ipopt(
    problem: Problem,
    transcription: str = "multiple-shooting",
    *,
    free_time: bool = False,
    guess: Guess | None = None,
    verbose: bool = False,
    evaluation: Evaluation = IN_VM,
) -> tuple[Solution, NlpResult]:
    """Solve the NLP with Ipopt and verify the optimum by re-simulation.

    The solver is built once per structure and process (:func:`~flipnlp.solvers.nlp.shared_nlp`);
    ``evaluation`` says whether it runs from cached, compiled C. Returns the SI solution
    and the raw non-dimensional result (for warm starts).
    """
    nlp = shared_nlp(problem, transcription, free_time=free_time, evaluation=evaluation)
    result = nlp.solve(guess, verbose=verbose, problem=problem)
    return solution_from_nlp(problem, result), result
