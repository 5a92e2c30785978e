"""Mesh refinement: split the intervals whose one-step error is large, re-solve, until the re-simulation verifies.

The NLP's interval map (RK4 with the case's substeps, or the collocation
polynomial) is exact only in the limit. Its **local error** on interval ``k`` is
the distance from the transcription's node ``x_{k+1}`` to an accurate
integration (DOP853, the verifier's) of the same held control from the same
``x_k``, per state as a fraction of the case's ``[tolerance]`` (position,
pitch, velocity, pitch rate). An interval whose error exceeds
``refine.local_error`` splits into ``⌈(e/ε)^{1/5}⌉`` equal pieces (a one-step
error of RK4 falls as h⁵), at most ``refine.max_split``; the refined NLP starts
from the coarse solution on the new grid (the split nodes' states from the
accurate integration, the controls held) and is solved again. This repeats
until the independent re-simulation verifies or ``refine.max_passes`` refined
solves are spent. When every interval meets ε and the verdict still fails, ε
shrinks 32-fold (what halving every step would buy) for the next pass.

Refined grids are one-off structures: they are solved in CasADi's VM (no C
compilation), and only by Ipopt (Adam keeps the paper's uniform grid).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from flipnlp.problem import Problem, interval_params, split_phases
from flipnlp.solution import solved_problem
from flipnlp.solvers.nlp import FlipNlp, Guess, NlpResult
from flipnlp.verification import integrate_interval, verify

ORDER = 5  # a one-step error of the RK4 map falls as h^5
TIGHTEN = 32.0  # ε shrinks by this when no interval exceeds it but the verdict fails


@dataclass
class RefinementPass:
    """One solve of the refinement: its grid, what it found and what it cost."""

    nodes: int
    largest_error: float  # the largest interval's local error, in units of [tolerance]
    split: int  # intervals split after this solve (0 at the last)
    iterations: int
    time_s: float  # build and Ipopt (the given solve: Ipopt's time)
    status: str
    verified: bool
    failures: list

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _accurate_step(problem: Problem, k: int, x: np.ndarray, u: np.ndarray, dt: float, samples: np.ndarray):
    """The accurate integration of interval ``k`` from ``x`` under held ``u``: states at ``samples`` (times in
    [0, dt]), non-dimensional; NaN when it fails."""
    if samples.size == 0 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        return np.full((x.size, samples.size), np.nan)
    sol = integrate_interval(interval_params(problem, k), x, u.tolist(), dt)
    return np.full((x.size, samples.size), np.nan) if sol is None else sol.sol(samples)


def local_errors(problem: Problem, states: np.ndarray, controls: np.ndarray, final_time: float) -> np.ndarray:
    """Each interval's local error (K,): the largest over x, y, θ, v_x, v_y, ω of
    ``|x_{k+1} − accurate(x_k, u_k)|`` over that state's ``[tolerance]`` (``inf`` when not finite)."""
    t = problem.node_times(final_time)
    errors = np.empty(problem.nodes)
    for k in range(problem.nodes):
        dt = t[k + 1] - t[k]
        accurate = _accurate_step(problem, k, states[:, k], controls[:, k], dt, np.array([dt]))[:, 0]
        miss = np.abs(states[:6, k + 1] - accurate[:6]) / problem.terminal_scale
        errors[k] = float(np.max(miss)) if np.all(np.isfinite(miss)) else math.inf
    return errors


def pieces(errors: np.ndarray, tolerance: float, max_split: int) -> np.ndarray:
    """How many equal pieces each interval becomes: ``⌈(e/ε)^{1/5}⌉``, between 1 and ``max_split``."""
    ratio = np.where(np.isfinite(errors), errors / tolerance, np.inf)
    wanted = np.ceil(np.power(np.maximum(ratio, 1.0), 1.0 / ORDER) - 1e-12)
    return np.clip(np.where(ratio > 1.0, np.maximum(wanted, 2), 1), 1, max_split).astype(int)


def split_guess(problem: Problem, result: NlpResult, counts: np.ndarray) -> tuple[np.ndarray, Guess]:
    """The refined grid (shares of t_f) and the coarse solution on it: each interval ``k`` cut into
    ``counts[k]`` equal pieces, the new nodes' states from the accurate integration, its control held."""
    t = problem.node_times(result.final_time)
    grid, states, controls = [], [result.states[:, :1]], []
    for k, n in enumerate(counts):
        dt = t[k + 1] - t[k]
        grid += [problem.grid[k] / n] * n
        inner = _accurate_step(problem, k, result.states[:, k], result.controls[:, k], dt, dt * np.arange(1, n) / n)
        states += [inner, result.states[:, k + 1 : k + 2]]
        controls.append(np.repeat(result.controls[:, k : k + 1], n, axis=1))
    guess = Guess(np.hstack(states), np.hstack(controls), result.final_time)
    return np.array(grid), guess


@dataclass
class Refined:
    """The last solve of a refinement: its problem (the refined grid), NLP and result, and every pass."""

    problem: Problem
    nlp: FlipNlp
    result: NlpResult
    passes: list[RefinementPass]


def refine(nlp: FlipNlp, result: NlpResult, problem: Problem | None = None, *, max_iter: int = 3000) -> Refined:
    """Refine ``result`` (a solve of ``nlp`` for ``problem``, default its own) until it verifies or
    ``refine.max_passes`` refined solves are spent; the passes start with the given solve."""
    problem = problem or nlp.problem
    transcription, free_time = nlp.method.name, nlp.free_time
    settings = problem.case.refine
    tolerance = settings.local_error
    passes, elapsed = [], result.solve_time_s
    for index in range(settings.max_passes + 1):
        problem = solved_problem(problem, result)  # a phased solve chose its durations
        check = verify(problem, result.controls, result.final_time, result.states)
        errors = local_errors(problem, result.states, result.controls, result.final_time)
        verified = result.converged and check.passed
        row = RefinementPass(problem.nodes, float(np.max(errors)), 0, result.iterations, elapsed, result.status,
                             verified, check.failures)  # fmt: skip
        passes.append(row)
        if verified or index == settings.max_passes:
            break
        if not np.any(errors > tolerance):
            tolerance = float(np.max(errors)) / TIGHTEN
        counts = pieces(errors, tolerance, settings.max_split)
        row.split = int(np.sum(counts > 1))
        grid, guess = split_guess(problem, result, counts)
        problem = dataclasses.replace(problem, grid=grid, phases=split_phases(problem, counts))
        t0 = time.perf_counter()
        nlp = FlipNlp(problem, transcription, free_time=free_time)
        result = nlp.solve(guess, max_iter=max_iter)
        elapsed = time.perf_counter() - t0
    return Refined(problem, nlp, result, passes)
