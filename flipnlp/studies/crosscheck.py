"""The cross-check: Adam (the paper's method), the Ipopt optimum and successive convexification (PTR), all
verified.

``run_crosscheck`` runs Adam, warm-starts Ipopt from Adam's controls and
rolled-out states, solves the NLP cold as well (so the warm start's value is
measured), optionally runs PTR on the same NLP, and compares every method's controls with the Ipopt optimum.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flipnlp.methods import PTR_STARTS, Method
from flipnlp.problem import Problem, phase_durations
from flipnlp.solution import Solution, controls_from_si, held_controls
from flipnlp.solvers.adam import AdamResult, run_adam
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.codegen import IN_VM, Evaluation
from flipnlp.solvers.ipopt import solution_from_nlp
from flipnlp.solvers.nlp import FlipNlp, Guess, NlpResult, shared_nlp
from flipnlp.solvers.ptr import PtrResult, solve_ptr
from flipnlp.solvers.refine import Refined
from flipnlp.solvers.refine import refine as refine_mesh


def adam_solution(problem: Problem, result: AdamResult, settings: AdamSettings) -> Solution:
    """Verify Adam's best iterate and wrap it as an SI :class:`Solution`."""
    history = dict(result.history, best_iteration=result.best_iteration, best_loss=result.loss)
    method = f"adam ({settings.grad} gradient)"
    return Solution.from_result(problem, result, method, converged=result.completed, history=history)


def optimum_guess(problem: Problem, result: NlpResult) -> Guess:
    """An NLP result of ``problem`` as a guess for the same NLP (a phased one with its solved durations)."""
    durations = None if result.grid is None else phase_durations(problem, result.grid, result.final_time)
    return Guess(result.states, result.controls, result.final_time, durations=durations)


def run_ptr(nlp: FlipNlp, problem: Problem, start: str, warm_start: Guess | None, ipopt: NlpResult) -> PtrResult:
    """PTR from ``start`` (:data:`PTR_STARTS`): cold, Ipopt's warm start, or the Ipopt result ``ipopt``."""
    if start == "warm" and warm_start is None:
        raise ValueError("ptr: a warm start needs Adam's solution or a warm-start file")
    guesses = {"cold": None, "warm": warm_start, "ipopt": optimum_guess(problem, ipopt)}
    return solve_ptr(nlp, guesses[start], problem)


def control_mae_percent(problem: Problem, solution: Solution, reference: Solution) -> dict:
    """Mean absolute control difference to ``reference`` in % of each control's range, per interval of
    ``solution`` (the reference's control held at each interval's midpoint: the grids may differ)."""
    held = held_controls(reference.t, controls_from_si(problem, reference.controls), solution.t)
    diff = np.abs(controls_from_si(problem, solution.controls) - held)
    mae = 100.0 * diff.mean(axis=1) / problem.control_range
    return {"throttle_mae_pct": float(mae[0]), "gimbal_mae_pct": float(mae[1])}


@dataclass
class CrossCheck:
    """Verified solutions by label and their control differences to the Ipopt optimum."""

    solutions: dict[Method, Solution]
    comparison: dict[str, dict] = field(default_factory=dict)
    results: dict[Method, NlpResult | PtrResult] = field(default_factory=dict, repr=False)  # raw NLP results
    nlp: FlipNlp | None = field(default=None, repr=False)  # the built solver they came from
    refined: Refined | None = field(default=None, repr=False)  # the refinement, when asked for

    @property
    def reference_label(self) -> Method:
        """Which Ipopt optimum the others are compared with: the refined one if it verified, else the warm one
        if it verified, else the cold one."""
        refined, warm = self.solutions.get(Method.IPOPT_REFINED), self.solutions.get(Method.IPOPT_WARM)
        if refined is not None and refined.success:
            return Method.IPOPT_REFINED
        return Method.IPOPT_WARM if warm is not None and warm.success else Method.IPOPT_COLD

    @property
    def reference(self) -> Solution:
        return self.solutions[self.reference_label]


def run_crosscheck(
    problem: Problem,
    transcription: str = "multiple-shooting",
    *,
    free_time: bool = False,
    adam: AdamSettings | None = None,
    warm_start: Guess | None = None,
    verbose: bool = False,
    progress: bool = False,
    evaluation: Evaluation = IN_VM,
    sensitivities: bool = False,
    refine: bool = False,
    ptr: str | None = None,
) -> CrossCheck:
    """Adam (unless ``adam`` is None), Ipopt warm and cold, PTR (unless ``ptr`` is None), all verified.

    ``evaluation`` says whether Adam's gradient and the NLP run from cached, compiled C; with
    ``sensitivities`` the reference optimum carries its KKT sensitivities (:mod:`flipnlp.solvers.sensitivity`)
    when it converged; with ``refine`` the warm optimum (the cold one without Adam, or when the warm did not
    converge) is refined until it verifies (:mod:`flipnlp.solvers.refine`), as one more solution. ``ptr``
    (:data:`PTR_STARTS`) says where PTR (:mod:`flipnlp.solvers.ptr`) starts on the same NLP.
    """
    if ptr is not None and ptr not in PTR_STARTS:
        raise ValueError(f"ptr: expected one of {list(PTR_STARTS)} or None, got {ptr!r}")
    nlp = shared_nlp(problem, transcription, free_time=free_time, evaluation=evaluation)
    solutions: dict[Method, Solution] = {}
    if adam is not None and warm_start is None:
        result = run_adam(problem, adam, progress=progress, evaluation=evaluation)
        solutions[Method.ADAM] = adam_solution(problem, result, adam)
        warm_start = Guess(result.states, result.controls, result.final_time)
    results = {}
    if warm_start is not None:
        results[Method.IPOPT_WARM] = nlp.solve(warm_start, verbose=verbose, problem=problem)
    results[Method.IPOPT_COLD] = nlp.solve(verbose=verbose, problem=problem)
    solutions.update({method: solution_from_nlp(problem, result) for method, result in results.items()})
    check = CrossCheck(solutions=solutions, results=results, nlp=nlp)
    warm = results.get(Method.IPOPT_WARM)
    optimum = warm if warm is not None and warm.converged else results[Method.IPOPT_COLD]  # on the case's grid
    if refine:
        check.refined = refine_mesh(nlp, optimum, problem)
        results[Method.IPOPT_REFINED] = check.refined.result
        solutions[Method.IPOPT_REFINED] = solution_from_nlp(check.refined.problem, check.refined.result)
    if ptr is not None:
        results[Method.PTR] = run_ptr(nlp, problem, ptr, warm_start, optimum)
        label = f"ptr ({ptr} start, {problem.case.ptr.subproblem_solver})"
        solutions[Method.PTR] = Solution.from_result(problem, results[Method.PTR], label)
    reference = check.reference
    check.comparison = {label: control_mae_percent(problem, s, reference) for label, s in solutions.items()}
    if sensitivities and results[check.reference_label].converged:
        from flipnlp.solvers.sensitivity import sensitivities as kkt_sensitivities

        refined = check.reference_label is Method.IPOPT_REFINED
        source, on = (check.refined.nlp, check.refined.problem) if refined else (nlp, problem)
        found = kkt_sensitivities(source, results[check.reference_label], on)
        reference.sensitivities = {name: s.to_dict() for name, s in found.items()}
    return check
