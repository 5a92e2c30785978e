"""The CasADi NLP with hard constraints, solved by Ipopt.

Hard constraints: throttle and gimbal bounds, ``m >= m_dry`` and "never below
the pad" as variable bounds (so Ipopt keeps every iterate inside the actuator
limits), the initial state and the terminal position, velocity, pitch and
pitch rate as equality constraints on the NLP's parameters.

The NLP is parametric (:data:`~flipnlp.problem.PARAMETER_BLOCKS`): the initial
state, the target, a fixed t_f and the vehicle's model parameters are inputs,
so one built solver serves every C_D of a sweep, every dispersed sample and
every re-plan. :func:`shared_nlp` keeps one solver per structure in a process;
``evaluation=Evaluation(compile=True)`` evaluates it from generated C (:mod:`flipnlp.solvers.codegen`).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import N_CONTROLS, N_STATES
from flipnlp.problem import (
    N_PARAMETERS,
    TERMINAL_STATES,
    Problem,
    approach_floor,
    hover_throttle,
    objective,
    parameter_vector,
    simple_initial_guess,
    solved_grid,
    split_parameters,
    structure_key,
    switch_node,
    upright_nodes,
)
from flipnlp.solvers.codegen import COMPILED, IN_VM, VM, BuildInfo, CompileError, Evaluation, cached_library, generate
from flipnlp.transcription.hessian import lagrangian_hessian
from flipnlp.transcription.jacobian import constraint_jacobian
from flipnlp.transcription.phase_constraints import durations_row, path_constraints, phase_bounds
from flipnlp.transcription.schemes import TRANSCRIPTIONS, interval_durations, phase_parameters
from flipnlp.transcription.throttle_rate import first_throttle_bounds, throttle_rate_rows

CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
DERIVATIVES = ("blocks", "generic")
NLP_FUNCTIONS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l", "nlp_grad")


@dataclass
class Guess:
    """A primal (and optionally dual) starting point, non-dimensional."""

    states: np.ndarray
    controls: np.ndarray
    final_time: float
    multipliers: dict | None = None
    durations: np.ndarray | None = None  # with phases: each phase's duration (else the case's, stretched)


@dataclass
class SolverResult:
    """What a solver of the NLP returns on its grid (non-dimensional): the fields
    :meth:`~flipnlp.solution.Solution.from_result` reads, the primal vector and the solver's history."""

    states: np.ndarray
    controls: np.ndarray
    final_time: float
    objective: float
    status: str
    iterations: int
    solve_time_s: float
    build: BuildInfo
    transcription: str
    history: dict = field(repr=False, default_factory=dict)
    decision: np.ndarray | None = field(repr=False, default=None)  # the NLP's whole primal vector
    grid: np.ndarray | None = None  # with phases: the solved intervals' shares of final_time (else the problem's)


@dataclass
class NlpResult(SolverResult):
    """Raw Ipopt output on the NLP grid (non-dimensional)."""

    multipliers: dict = field(repr=False, default_factory=dict)
    active_bounds: dict = field(repr=False, default_factory=dict)  # see active_set

    @property
    def converged(self) -> bool:
        return self.status in CONVERGED_STATUSES


class FlipNlp:
    """Build once, solve many times (other guesses, other parameter values).

    Parameters
    ----------
    problem : the scaled problem; its structure (K, substeps, aero model,
        bounds...) is fixed, its parameters are only defaults for :meth:`solve`.
    transcription : ``"multiple-shooting"`` or ``"collocation"``.
    free_time : optimise ``t_f`` within the case's bounds instead of fixing it.
    expand : expand the whole NLP to one SX graph (VM only; slow to build at large K).
    ipopt_options : extra Ipopt options (e.g. ``{"mu_strategy": "adaptive"}``),
        applied over flipnlp's defaults.
    evaluation : generated C, compiled once and cached on disk, or CasADi's VM
        (:class:`~flipnlp.solvers.codegen.Evaluation`); a compiled one falls back to the VM,
        with :attr:`build` ``.notice``, when there is no C compiler.
    derivatives : ``"blocks"`` (multiple shooting: the Lagrangian Hessian and the
        constraint Jacobian assembled from one block per interval, :mod:`flipnlp.transcription.hessian`
        and :mod:`flipnlp.transcription.jacobian`) or ``"generic"`` (CasADi's derivatives of the whole
        graph; collocation always uses them). The same numbers.
    """

    def __init__(
        self,
        problem: Problem,
        transcription: str = "multiple-shooting",
        free_time: bool = False,
        expand: bool = False,
        ipopt_options: dict | None = None,
        evaluation: Evaluation = IN_VM,
        derivatives: str = "blocks",
    ):
        if transcription not in TRANSCRIPTIONS:
            raise ValueError(f"transcription: expected one of {sorted(TRANSCRIPTIONS)}, got {transcription!r}")
        if derivatives not in DERIVATIVES:
            raise ValueError(f"derivatives: expected one of {list(DERIVATIVES)}, got {derivatives!r}")
        t0 = time.perf_counter()
        self.phased = bool(problem.phases)  # every phase's duration is a decision variable
        self.problem, self.free_time, self.expand = problem, free_time or self.phased, expand
        self.structure = structure_key(problem)
        self.ipopt_options = dict(ipopt_options or {})
        self.method = TRANSCRIPTIONS[transcription](problem)
        K = problem.nodes
        shapes = {"X": (N_STATES, K + 1), "U": (N_CONTROLS, K), **self.method.extra_shapes()}
        if self.free_time:
            shapes["tf"] = (max(len(problem.phases), 1), 1)
        self.shapes = shapes  # the decision vector's blocks in order: name -> (rows, columns), column-major
        sym = {name: ca.MX.sym(name, *shape) for name, shape in shapes.items()}
        p = ca.MX.sym("p", N_PARAMETERS)
        J, g, self.constraint_bounds = self._graph(sym, split_parameters(p))
        self._nlp = {"x": ca.veccat(*sym.values()), "p": p, "f": J, "g": g}
        self.constraint_rows = int(g.numel())
        self._derivatives = {}  # Ipopt's Hessian and Jacobian from per-interval blocks
        if transcription == "multiple-shooting" and derivatives == "blocks":
            self._derivatives["hess_lag"] = lagrangian_hessian(problem, self._nlp, self.free_time)
            self._derivatives["jac_g"] = constraint_jacobian(problem, self._nlp, self.free_time)
        self._solvers: dict = {}
        self._library = None
        self.build = BuildInfo(VM)
        if evaluation.compile:
            self._compile(evaluation.cache_dir)
        self.build.build_time_s = time.perf_counter() - t0

    def _graph(self, sym: dict, P: dict) -> tuple:
        """The objective, the constraints and the constraints' bounds (``(0, 0)`` with none but equalities)."""
        problem, K = self.problem, self.problem.nodes
        X, U = sym["X"], sym["U"]
        boundary = [X[:, 0] - P["x0"], X[TERMINAL_STATES, K] - P["target"]]
        if not self.phased:
            tf = sym["tf"] if self.free_time else P["final_time"]
            durations = interval_durations(problem, tf)
            defects = self.method.defects(X, U, durations, P["model"], sym)
            self.defect_rows = sum(int(np.prod(d.shape)) for d in defects)
            J = objective(X[6, 0], X[6, K], U, tf, problem, durations=None if problem.uniform else durations)
            rows, lower, upper = [], np.zeros(0), np.zeros(0)
        else:
            durations = durations_row(problem, sym["tf"])
            defects = self.method.defects(X, U, durations, phase_parameters(problem, P["model"]), sym)
            self.defect_rows = sum(int(np.prod(d.shape)) for d in defects)
            J = objective(X[6, 0], X[6, K], U, ca.sum1(sym["tf"]), problem, durations=durations)
            if problem.switch_weight:  # reward the height above the pad where the first phase ends
                J = J - problem.switch_weight * (X[1, switch_node(problem)] - P["target"][1])
            rows, lower, upper = path_constraints(problem, X, U, sym["tf"], P["target"])
        slew, slew_lower, slew_upper = throttle_rate_rows(problem, U, durations)
        rows, lower, upper = rows + slew, np.r_[lower, slew_lower], np.r_[upper, slew_upper]
        if not rows:
            return J, ca.veccat(*defects, *boundary), (0.0, 0.0)
        zeros = np.zeros(sum(int(np.prod(d.shape)) for d in (*defects, *boundary)))
        g = ca.veccat(*defects, *boundary, *rows)
        return J, g, (np.concatenate([zeros, lower]), np.concatenate([zeros, upper]))

    def oracle(self, name: str) -> ca.Function:
        """One of Ipopt's NLP functions (:data:`NLP_FUNCTIONS`, e.g. ``"nlp_jac_g"``: ``(x, p) -> (g, jac_g_x)``),
        from the compiled library when there is one, else in CasADi's VM (with the same derivatives)."""
        if self._library is not None:
            return ca.external(name, self._library)
        return self._oracle_base.get_function(name)

    @functools.cached_property
    def objective_hessian(self) -> ca.Function:
        """``(x, p) -> ∇²J`` (upper triangle), the objective's own Hessian in CasADi's SX VM: the Lagrangian's
        at zero multipliers without the dynamics' second derivatives (PTR's QP needs only this).

        With a free t_f and a throttle effort (``e t_f Σ g u²``, not convex in (u, t_f)) the terms between t_f and
        the rest are left out: the two diagonal blocks that remain are principal blocks of ∇²J, each positive
        semidefinite, so PTR's QP stays convex (a model of J, as its linearised dynamics are of the truth's).
        """
        x, p = self._nlp["x"], self._nlp["p"]
        hessian = ca.hessian(self._nlp["f"], x)[0]
        if self.free_time and self.problem.throttle_effort:
            rest = x.numel() - self.shapes["tf"][0]  # t_f last in the decision vector
            hessian = ca.diagcat(hessian[:rest, :rest], hessian[rest:, rest:])
        return ca.Function("objective_hessian", [x, p], [ca.triu(hessian)]).expand()

    @functools.cached_property
    def _oracle_base(self):
        return ca.nlpsol("oracle", "ipopt", self._nlp, dict(self._derivatives))

    def _compile(self, cache_dir: Path | None) -> None:
        def source() -> str:
            options = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}, **self._derivatives}
            base = ca.nlpsol("nlp", "ipopt", self._nlp, options)
            return generate([base.oracle()] + [base.get_function(n) for n in NLP_FUNCTIONS if base.has_function(n)])

        try:
            library, hit, seconds = cached_library(source, "flipnlp_nlp", self.provenance, cache_dir)
        except CompileError as exc:
            self.build.notice = f"{exc}; Ipopt evaluates the NLP in CasADi's VM"
            return
        self._library = str(library)
        self.build = BuildInfo(COMPILED, "hit" if hit else "miss", 0.0, seconds, self._library)

    @property
    def provenance(self) -> str:
        """What this NLP's generated code depends on besides flipnlp's sources (the compiled cache's key):
        the structure (:func:`~flipnlp.problem.structure_key`), the transcription, free t_f, the derivatives."""
        method = (type(self.method).__name__, getattr(self.method, "degree", None))
        return repr((self.structure, method, self.free_time, sorted(self._derivatives)))

    def _solver(self, verbose: bool, warm: bool, max_iter: int):
        key = (verbose, warm, max_iter)
        if key not in self._solvers:
            ipopt = {"print_level": 5 if verbose else 0, "max_iter": max_iter, "sb": "yes", "mumps_pivot_order": 0}
            if warm:
                ipopt.update(
                    warm_start_init_point="yes",
                    warm_start_bound_push=1e-9,
                    warm_start_mult_bound_push=1e-9,
                    mu_init=1e-9,
                )
            ipopt.update(self.ipopt_options)
            opts = {"print_time": False, "ipopt": ipopt}
            if self._library is not None:
                self._solvers[key] = ca.nlpsol("flipnlp", "ipopt", self._library, opts)
            else:
                opts.update(self._derivatives, expand=self.expand)
                self._solvers[key] = ca.nlpsol("flipnlp", "ipopt", self._nlp, opts)
        return self._solvers[key]

    def fitted_multipliers(self, multipliers: dict | None) -> dict | None:
        """Multipliers of this structure's fixed- or free-t_f NLP, fitted to this one.

        The decision vectors differ only by t_f, the last entry of the free-time
        one: its bound multiplier is dropped, or added as zero.
        """
        if multipliers is None:
            return None
        size = sum(rows * cols for rows, cols in self.shapes.values())
        lam_x = np.asarray(multipliers["lam_x"])
        return {**multipliers, "lam_x": np.concatenate([lam_x, np.zeros(max(size - lam_x.size, 0))])[:size]}

    def bounds(
        self,
        p: Problem,
        throttle_cap: float | None = None,
        pitch_bounds: tuple | None = None,
        throttle_now: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of the decision vector for ``p``'s mass, height, control and t_f limits.

        ``throttle_cap`` lowers the throttle's upper bound (a guidance reserve) and ``pitch_bounds``
        (two (K+1,) arrays [rad]) bound the pitch at the nodes (:mod:`flipnlp.transcription.flip_window`),
        without a rebuild. ``throttle_now``: the engine's throttle at the start [-], from which the first
        interval's may differ by the plans' slew limit (:mod:`flipnlp.transcription.throttle_rate`). With
        ``p.steady_end`` the throttle over the upright stretch stays within its band of the weight's.
        """
        lo = {n: np.full(s, -np.inf) for n, s in self.shapes.items()}
        hi = {n: np.full(s, np.inf) for n, s in self.shapes.items()}
        for row, lower, upper in ((6, *p.mass_bounds), (1, p.height_min, np.inf)):
            for name in ("X", "Xc"):
                if name in lo:
                    lo[name][row, :], hi[name][row, :] = lower, upper
        hi["X"][4, 1:] = p.vertical_speed_max  # always sinking after the start: at the pad only at t_f
        if not self.free_time:  # above the approach's floor (off: -inf), drawn back from a known landing time
            lo["X"][1, :] = np.maximum(lo["X"][1, :], approach_floor(p))
        if "Xc" in hi:
            hi["Xc"][4, :] = p.vertical_speed_max
        lo["U"][:] = p.control_lower[:, None]
        hi["U"][:] = p.control_upper[:, None]
        if pitch_bounds is not None:
            lo["X"][2, :], hi["X"][2, :] = pitch_bounds
        first, (_, pitch_tol, rate_tol) = upright_nodes(p), p.upright  # upright over the last stretch before t_f
        lo["X"][2, first:] = np.maximum(lo["X"][2, first:], p.target[2] - pitch_tol)
        hi["X"][2, first:] = np.minimum(hi["X"][2, first:], p.target[2] + pitch_tol)
        lo["X"][5, first:], hi["X"][5, first:] = -rate_tol, rate_tol
        if self.phased:
            phase_bounds(p, lo, hi)
        elif self.free_time:
            lo["tf"][:], hi["tf"][:] = p.final_time_bounds
        if throttle_cap is not None:
            hi["U"][0, :] = np.minimum(throttle_cap, hi["U"][0, :])
        mass, band = p.steady_end
        if band > 0.0:  # over the upright stretch at the weight's throttle (a band outside the bounds: their end)
            lower, upper = lo["U"][0, first:], hi["U"][0, first:]
            hover = hover_throttle(p, mass)
            lo["U"][0, first:], hi["U"][0, first:] = (
                np.clip(hover - band, lower, upper),
                np.clip(hover + band, lower, upper),
            )
        if throttle_now is not None and math.isfinite(p.throttle_rate_max):
            lo["U"][0, 0], hi["U"][0, 0] = first_throttle_bounds(p, lo["U"][0, 0], hi["U"][0, 0], throttle_now)
        return self.flatten(lo), self.flatten(hi)

    def initial_point(self, guess: Guess, problem: Problem) -> np.ndarray:
        """``guess`` as a decision vector (collocation points interpolated; with phases, the guess's durations,
        else ``problem``'s guessed ones stretched to the guess's total time)."""
        parts = {"X": guess.states, "U": guess.controls}
        parts.update(self.method.extra_guess(guess.states, guess.controls))
        if self.phased and guess.durations is not None:
            parts["tf"] = np.asarray(guess.durations, float)[:, None]
        elif self.phased:
            durations = np.array([ph.duration for ph in problem.phases])
            parts["tf"] = (durations * guess.final_time / durations.sum())[:, None]
        elif self.free_time:
            parts["tf"] = np.array([[guess.final_time]])
        return self.flatten(parts)

    def flatten(self, parts: dict) -> np.ndarray:
        """The decision vector from its blocks by name (:attr:`shapes`: ``X``, ``U``, then ``Xc``, ``tf``)."""
        return np.concatenate([np.asarray(parts[n], float).reshape(-1, order="F") for n in self.shapes])

    def unflatten(self, w: np.ndarray) -> dict:
        """The blocks of a decision vector by name (the inverse of :meth:`flatten`)."""
        out, i = {}, 0
        for name, shape in self.shapes.items():
            n = shape[0] * shape[1]
            out[name] = w[i : i + n].reshape(shape, order="F")
            i += n
        return out

    def solve(
        self,
        guess: Guess | None = None,
        verbose: bool = False,
        max_iter: int = 3000,
        problem: Problem | None = None,
        throttle_cap: float | None = None,
        terminal_box: np.ndarray | None = None,
        throttle_now: float | None = None,
    ) -> NlpResult:
        """Run Ipopt from ``guess`` (the simple cold start of ``problem`` when ``None``).

        ``problem`` supplies the parameter values (initial state, target, t_f,
        vehicle numbers) and the mass, height and t_f bounds; it defaults to the
        problem the NLP was built for and must share its structure
        (:func:`~flipnlp.problem.structure_key`). ``throttle_cap`` and ``throttle_now`` as in :meth:`bounds`.
        ``terminal_box``: the terminal states (x, y, θ, v_x, v_y, ω) may end within these half-widths
        of the target (non-dimensional) instead of on it.
        With ``problem.flip_limit`` set, the flip's start node is searched
        (:func:`flipnlp.transcription.flip_window.search`): the result is the best converged solve,
        its iterations and time summed over all of them.
        """
        problem = problem or self.problem
        if problem is not self.problem and structure_key(problem) != self.structure:
            raise ValueError("problem: its structure differs from the one this NLP was built for; build another")
        if problem.flip_limit is None:
            return self._solve(guess, verbose, max_iter, problem, throttle_cap, None, terminal_box, throttle_now)
        if terminal_box is not None:
            raise ValueError("terminal_box: not with a flip limit (its window search keeps the exact target)")
        if self.free_time:
            raise ValueError("flip limit: needs a fixed t_f (the window is counted in nodes)")
        from flipnlp.transcription.flip_window import outlasts_horizon, pitch_bounds, search, start_nodes

        if outlasts_horizon(problem):
            return self._solve(guess, verbose, max_iter, problem, throttle_cap, throttle_now=throttle_now)
        if not start_nodes(problem):
            raise ValueError("flip limit: shorter than one control interval (refine the grid: more nodes)")
        best, tried = search(
            lambda start: self._solve(
                guess, verbose, max_iter, problem, throttle_cap, pitch_bounds(problem, start), throttle_now=throttle_now
            ),
            problem,
        )
        if best is None:  # no start node admits a solution: report the last attempt (not converged)
            best = tried[max(tried)]
        best.iterations = sum(r.iterations for r in tried.values())
        best.solve_time_s = sum(r.solve_time_s for r in tried.values())
        return best

    def _solve(
        self,
        guess: Guess | None,
        verbose: bool,
        max_iter: int,
        problem: Problem,
        throttle_cap: float | None,
        pitch_bounds: tuple | None = None,
        terminal_box: np.ndarray | None = None,
        throttle_now: float | None = None,
    ) -> NlpResult:
        if guess is None:
            states, controls = simple_initial_guess(problem)
            guess = Guess(states, controls, problem.final_time)
        lbx, ubx = self.bounds(problem, throttle_cap, pitch_bounds, throttle_now)
        x0 = np.clip(self.initial_point(guess, problem), lbx, ubx)
        lbg, ubg = self.constraint_bounds
        if terminal_box is not None:  # the boundary rows follow the defects: x_0 (all states), then the terminal ones
            rows = self.defect_rows + N_STATES + np.arange(np.size(terminal_box))
            lbg, ubg = (np.broadcast_to(b, (self.constraint_rows,)).astype(float) for b in (lbg, ubg))
            lbg[rows], ubg[rows] = -np.asarray(terminal_box), np.asarray(terminal_box)
        args = dict(x0=x0, p=parameter_vector(problem), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        warm = guess.multipliers is not None
        if warm:
            args.update(lam_x0=guess.multipliers["lam_x"], lam_g0=guess.multipliers["lam_g"])
        solver = self._solver(verbose, warm, max_iter)
        t0 = time.perf_counter()
        sol = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        decision = np.asarray(sol["x"]).ravel()
        w = self.unflatten(decision)
        lam_x = np.asarray(sol["lam_x"]).ravel()
        on, upper = active_mask(decision, lam_x, lbx, ubx)
        active = active_set(self.unflatten(on), self.unflatten(upper))
        history = {k: list(stats.get("iterations", {}).get(k, [])) for k in ("obj", "inf_pr", "inf_du")}
        grid = solved_grid(problem, w["tf"][:, 0]) if self.phased else None
        return NlpResult(
            states=w["X"],
            controls=w["U"],
            final_time=float(np.sum(w["tf"])) if self.free_time else problem.final_time,
            objective=float(sol["f"]),
            status=stats["return_status"],
            iterations=int(stats["iter_count"]),
            solve_time_s=elapsed,
            build=self.build,
            transcription=self.method.name,
            multipliers={k: np.asarray(sol[k]).ravel() for k in ("lam_x", "lam_g", "lam_p")},
            history=history,
            decision=decision,
            active_bounds=active,
            grid=grid,
        )


def active_mask(decision: np.ndarray, lam_x: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> tuple:
    """Which variables sit on a bound at an Ipopt optimum, and whether on the upper one.

    Active where the bound's multiplier outweighs the distance to it: at Ipopt's optimum active bounds
    have multipliers ≥ 1e-3 within 1e-4 of the bound, inactive ones barrier-sized multipliers
    (μ/distance ≤ 1e-5), so the test needs no tolerance of its own.
    """
    distance = np.minimum(decision - lbx, ubx - decision)
    return np.abs(lam_x) > distance, (ubx - decision) < (decision - lbx)


def active_set(parts_active: dict, parts_upper: dict) -> dict:
    """The active set by name, from per-block masks: control bounds per interval, pad and dry mass per node."""
    U, up = parts_active["U"], parts_upper["U"]
    X, xup = parts_active["X"], parts_upper["X"]
    return {
        "throttle_min": (U[0] & ~up[0]).tolist(),
        "throttle_max": (U[0] & up[0]).tolist(),
        "gimbal_min": (U[1] & ~up[1]).tolist(),
        "gimbal_max": (U[1] & up[1]).tolist(),
        "pad": (X[1] & ~xup[1]).tolist(),
        "dry_mass": (X[6] & ~xup[6]).tolist(),
    }


_SHARED: dict = {}


def shared_nlp(
    problem: Problem,
    transcription: str = "multiple-shooting",
    *,
    free_time: bool = False,
    evaluation: Evaluation = IN_VM,
) -> FlipNlp:
    """The process's one :class:`FlipNlp` for this structure (built on first use).

    Problems that differ only in their parameters (C_D, initial state, target,
    t_f, thrust, I_sp, J_z) get the same object: nothing is rebuilt.
    """
    key = (structure_key(problem), transcription, free_time, evaluation)
    if key not in _SHARED:
        _SHARED[key] = FlipNlp(problem, transcription, free_time=free_time, evaluation=evaluation)
    return _SHARED[key]
