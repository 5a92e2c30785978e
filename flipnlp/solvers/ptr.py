"""Successive convexification: the penalized trust-region method (PTR) on the shooting NLP's own model.

PTR (Szmuk, Reynolds, Malyuta & Açıkmeşe; Malyuta et al., IEEE CSM 2022) solves the NLP of
:class:`~flipnlp.solvers.nlp.FlipNlp` as a sequence of convex problems. Each iteration linearises the NLP's
constraints at the reference ``z̄`` and solves, with Clarabel or PIQP (``ptr.subproblem_solver``),

    min  ∇J·δ + ½ δᵀ ∇²J δ + (w_tr / K) ‖S⁻¹ δ‖² + w_vc ‖ν‖₁
    s.t. g_D(z̄) + ∇g_D δ = ν                (the dynamics, relaxed by the virtual control ν)
         lbg ≤ g_L(z̄) + ∇g_L δ ≤ ubg         (boundary conditions and phase rows)
         lbx ≤ z̄ + δ ≤ ubx                   (throttle, gimbal, mass, pad, v_y, upright, tilt, durations)

then moves to ``z̄ + δ``. The defect rows ``g_D`` are the NLP's own (the RK4 interval map with the case's
substeps, or collocation), and their Jacobian is the one Ipopt uses, compiled with it
(:meth:`FlipNlp.oracle`). Every other row of the NLP is linear in its variables, so its linearisation is
the row itself: those constraints hold exactly at every iterate. ``∇²J`` is positive semidefinite (fuel is
linear; the smoothness term is a sum of quadratics over linear Δt, each convex; a closed-loop planner's
throttle effort with a free t_f is not, and :attr:`FlipNlp.objective_hessian` models it), so the subproblem is a
convex QP. ``S`` scales each variable by its expected range (:func:`trust_scales`); dividing by the K
intervals makes the trust region a mean over the grid, so one weight serves every K. The iterations stop when
the scaled step and the virtual control are both below their tolerances; then, as for every method,
only the independent re-simulation decides success.
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass

import clarabel
import numpy as np
import piqp
import scipy.sparse as sp

from flipnlp.problem import Problem, parameter_vector, simple_initial_guess, solved_grid, structure_key
from flipnlp.sections import Ptr
from flipnlp.solvers.nlp import FlipNlp, Guess, SolverResult

SOLVED = ("Solved", "AlmostSolved")  # QP statuses whose step PTR takes
ATTITUDE_SCALE_RAD = 0.25  # the trust region's unit of pitch (trust_scales)


@dataclass
class PtrResult(SolverResult):
    """PTR's answer on the NLP grid (non-dimensional)."""

    feasible: bool = False  # the last iterate meets the dynamics (ptr.feasibility_tolerance), converged or not

    @property
    def converged(self) -> bool:
        return self.status == "Converged"


class _Assembly:
    """A sparse matrix of fixed pattern whose nonzeros are a fixed linear map of a source vector.

    Entry ``i`` sits at ``(rows[i], cols[i])`` and holds ``coefficients[i] * source[sources[i]]`` (summed
    where entries share a position), so updating the matrix is one sparse product, its pattern never moves
    and the QP solver can take the new values without a rebuild.
    """

    def __init__(self, rows, cols, sources, coefficients, shape: tuple[int, int], n_sources: int):
        rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
        pattern = sp.csc_matrix((np.ones(rows.size), (rows, cols)), shape=shape)
        pattern.sum_duplicates()
        pattern.sort_indices()
        pattern_keys = np.repeat(np.arange(shape[1]), np.diff(pattern.indptr)) * shape[0] + pattern.indices
        position = np.searchsorted(pattern_keys, cols * shape[0] + rows)
        self.pattern = pattern
        self.map = sp.csr_matrix((coefficients, (position, sources)), shape=(pattern.nnz, n_sources))

    def matrix(self, source: np.ndarray) -> sp.csc_matrix:
        out = self.pattern.copy()
        out.data = self.map @ source
        return out

    def values(self, source: np.ndarray) -> np.ndarray:
        return self.map @ source


class _Entries:
    """Triplets of one matrix ``(row, col, source, coefficient)``, gathered block by block for an :class:`_Assembly`."""

    def __init__(self):
        self.parts: list[tuple] = []

    def add(self, rows, cols, sources, coefficients) -> None:
        rows = np.asarray(rows)
        self.parts.append((rows, np.asarray(cols), np.asarray(sources), np.broadcast_to(coefficients, rows.shape)))

    def assembly(self, shape: tuple[int, int], n_sources: int) -> _Assembly:
        rows, cols, sources, coefficients = (np.concatenate([part[i] for part in self.parts]) for i in range(4))
        return _Assembly(rows, cols, sources, coefficients.astype(float), shape, n_sources)


class ConvexSubproblem:
    """PTR's QP for one :class:`FlipNlp` and one pattern of finite bounds, built once; :meth:`solve` updates
    its values (Jacobian, Hessian, gradient, right-hand sides) in the QP solver it keeps (``solver``: one of
    :data:`flipnlp.case.QP_SOLVERS`)."""

    def __init__(self, nlp: FlipNlp, lbx: np.ndarray, ubx: np.ndarray, solver: str = "clarabel"):
        self._jac, self._grad, self._g, self._f = (nlp.oracle(n) for n in ("nlp_jac_g", "nlp_grad_f", "nlp_g", "nlp_f"))
        self._hess = nlp.objective_hessian
        lbg, ubg = (np.broadcast_to(b, self._jac.sparsity_out(0).shape[0]).astype(float) for b in nlp.constraint_bounds)
        n, nd = lbx.size, nlp.defect_rows
        self.n, self.nd, self.size = n, nd, n + 2 * nd
        self.jrows, self.jcols = (np.asarray(a) for a in self._jac.sparsity_out(1).get_triplet())
        self.one = self.jrows.size  # the sources of the constraint matrices: the Jacobian's nonzeros, then 1
        hrows, hcols = (np.asarray(a) for a in self._hess.sparsity_out(0).get_triplet())
        self.lbg, self.ubg, self.lbx, self.ubx = lbg, ubg, lbx, ubx
        g_eq, x_eq = lbg == ubg, lbx == ubx
        self.rows = {
            "g_eq": np.flatnonzero(g_eq),
            "x_eq": np.flatnonzero(x_eq),
            "g_up": np.flatnonzero(~g_eq & np.isfinite(ubg)),
            "g_lo": np.flatnonzero(~g_eq & np.isfinite(lbg)),
            "x_up": np.flatnonzero(~x_eq & np.isfinite(ubx)),
            "x_lo": np.flatnonzero(~x_eq & np.isfinite(lbx)),
        }
        assert np.all(self.rows["g_eq"][:nd] == np.arange(nd)), "the defects lead the NLP's equality rows"
        # the objective's matrix: ∇²J's upper triangle, then the trust region's diagonal
        h = hrows.size
        self._P = _Assembly(
            np.concatenate([hrows, np.arange(n)]),
            np.concatenate([hcols, np.arange(n)]),
            np.arange(h + n),
            np.ones(h + n),
            (self.size, self.size),
            h + n,
        )
        self._qp = {"clarabel": _ClarabelQp, "piqp": _PiqpQp}[solver](self)

    def jacobian_rows(self, entries: _Entries, index: np.ndarray, start: int, sign: float) -> None:
        """The Jacobian's rows ``index`` (times ``sign``) as rows ``start, start + 1, …`` of ``entries``."""
        where = np.full(self.lbg.size, -1)
        where[index] = np.arange(index.size)
        keep = where[self.jrows] >= 0
        entries.add(start + where[self.jrows[keep]], self.jcols[keep], np.flatnonzero(keep), sign)

    def identity_rows(self, entries: _Entries, index: np.ndarray, start: int, sign: float) -> None:
        """``sign`` times the variables ``index``, one per row from ``start``."""
        entries.add(start + np.arange(index.size), index, np.full(index.size, self.one), sign)

    def virtual_control(self, entries: _Entries) -> None:
        """``− ν⁺ + ν⁻`` in the defect rows (the first ``nd``): ``g_D + ∇g_D δ − ν⁺ + ν⁻ = 0``."""
        nd, n, one = self.nd, self.n, np.full(self.nd, self.one)
        entries.add(np.arange(nd), n + np.arange(nd), one, -1.0)
        entries.add(np.arange(nd), n + nd + np.arange(nd), one, 1.0)

    def bind(self, lbx: np.ndarray, ubx: np.ndarray) -> None:
        """Use these bounds' values (their pattern must be the one this subproblem was built for)."""
        self.lbx, self.ubx = lbx, ubx

    def restart(self) -> None:
        """Set the QP solver up afresh at the next solve (:func:`restart_qp_solvers`)."""
        self._qp.solver = None

    def values(self, z: np.ndarray, p: np.ndarray) -> dict:
        """The NLP's constraints and objective at ``z``, without derivatives (all that deciding to stop needs)."""
        return {"g": np.asarray(self._g(z, p)).ravel(), "f": float(self._f(z, p))}

    def linearise(self, z: np.ndarray, p: np.ndarray) -> dict:
        """The NLP's values and derivatives at ``z``: constraints, Jacobian, objective, gradient, Hessian."""
        g, jac = self._jac(z, p)
        f, grad = self._grad(z, p)
        hess = self._hess(z, p)
        return {
            "g": np.asarray(g).ravel(),
            "jac": np.asarray(jac.nonzeros()),
            "f": float(f),
            "grad": np.asarray(grad).ravel(),
            "hess": np.asarray(hess.nonzeros()),
        }

    def solve(self, z: np.ndarray, lin: dict, trust: np.ndarray, weight: float) -> tuple:
        """The step ``δ`` (n,), the virtual control ``ν`` (nd,), the QP solver's status and its time [s].

        ``trust`` (n,): the trust region's diagonal ``2 w_tr / S²``; ``weight``: ``w_vc``. The status is
        Clarabel's string, or PIQP's status name with "Solved" for a solved QP.
        """
        q = np.concatenate([lin["grad"], np.full(2 * self.nd, weight)])
        P_source = np.concatenate([lin["hess"], trust])
        y, status, elapsed = self._qp.solve(z, lin["g"], P_source, q, np.append(lin["jac"], 1.0))
        n, nd = self.n, self.nd
        return y[:n], y[n : n + nd] - y[n + nd :], status, elapsed


class _ClarabelQp:
    """The QP in Clarabel's form ``Ay + s = b``, ``s ∈ {0}ᵐ × R₊ᵏ``: every finite bound is a row."""

    BLOCKS = (("g_eq", 1.0), ("x_eq", 1.0), ("g_up", 1.0), ("g_lo", -1.0), ("x_up", 1.0), ("x_lo", -1.0))

    def __init__(self, sub: ConvexSubproblem):
        self.sub, entries, start = sub, _Entries(), 0
        for name, sign in self.BLOCKS:
            index = sub.rows[name]
            (sub.jacobian_rows if name.startswith("g") else sub.identity_rows)(entries, index, start, sign)
            if name == "g_eq":
                sub.virtual_control(entries)
            start += index.size
        self.equalities = sub.rows["g_eq"].size + sub.rows["x_eq"].size
        entries.add(start + np.arange(2 * sub.nd), sub.n + np.arange(2 * sub.nd), np.full(2 * sub.nd, sub.one), -1.0)
        self.A = entries.assembly((start + 2 * sub.nd, sub.size), sub.one + 1)  # ν± ≥ 0: the last rows
        self.solver = None

    def solve(self, z, g, P_source, q, A_source) -> tuple[np.ndarray, str, float]:
        """The solution ``y``, Clarabel's status and the time its solve took [s]."""
        s, r = self.sub, self.sub.rows
        b = np.concatenate(
            [
                s.lbg[r["g_eq"]] - g[r["g_eq"]],
                s.lbx[r["x_eq"]] - z[r["x_eq"]],
                s.ubg[r["g_up"]] - g[r["g_up"]],
                g[r["g_lo"]] - s.lbg[r["g_lo"]],
                s.ubx[r["x_up"]] - z[r["x_up"]],
                z[r["x_lo"]] - s.lbx[r["x_lo"]],
                np.zeros(2 * s.nd),
            ]
        )
        if self.solver is None:
            settings = clarabel.DefaultSettings()
            settings.verbose, settings.presolve_enable = False, False
            settings.equilibrate_enable, settings.iterative_refinement_enable = False, False
            cones = [clarabel.ZeroConeT(self.equalities), clarabel.NonnegativeConeT(b.size - self.equalities)]
            P, A = s._P.matrix(P_source), self.A.matrix(A_source)
            self.solver = clarabel.DefaultSolver(P, q, A, b, cones, settings)
        else:
            self.solver.update(P=s._P.values(P_source), q=q, A=self.A.values(A_source), b=b)
        t0 = time.perf_counter()
        solution = self.solver.solve()
        return np.asarray(solution.x), str(solution.status), time.perf_counter() - t0


class _PiqpQp:
    """The QP in PIQP's form ``Ay = b``, ``h_l ≤ Gy ≤ h_u``, ``y_l ≤ y ≤ y_u``: bounds stay bounds, so its KKT
    system is the smaller (ν± ≥ 0 and the variables' limits add no rows)."""

    def __init__(self, sub: ConvexSubproblem):
        self.sub, r = sub, sub.rows
        entries = _Entries()
        sub.jacobian_rows(entries, r["g_eq"], 0, 1.0)
        sub.virtual_control(entries)
        sub.identity_rows(entries, r["x_eq"], r["g_eq"].size, 1.0)
        self.A = entries.assembly((r["g_eq"].size + r["x_eq"].size, sub.size), sub.one + 1)
        self.inequalities = np.union1d(r["g_up"], r["g_lo"])
        entries = _Entries()
        sub.jacobian_rows(entries, self.inequalities, 0, 1.0)
        self.G = entries.assembly((self.inequalities.size, sub.size), sub.one + 1)
        self.solver = None

    def solve(self, z, g, P_source, q, A_source) -> tuple[np.ndarray, str, float]:
        """The solution ``y``, PIQP's status ("Solved" or its name) and the time its solve took [s]."""
        s, r, i = self.sub, self.sub.rows, self.inequalities
        b = np.concatenate([s.lbg[r["g_eq"]] - g[r["g_eq"]], s.lbx[r["x_eq"]] - z[r["x_eq"]]])
        lower = np.concatenate([s.lbx - z, np.zeros(2 * s.nd)])
        upper = np.concatenate([s.ubx - z, np.full(2 * s.nd, np.inf)])
        lower[r["x_eq"]], upper[r["x_eq"]] = -np.inf, np.inf  # fixed variables: rows of A
        data = dict(P=s._P.matrix(P_source), c=q, A=self.A.matrix(A_source), b=b, G=self.G.matrix(A_source),
                    h_l=s.lbg[i] - g[i], h_u=s.ubg[i] - g[i], x_l=lower, x_u=upper)  # fmt: skip
        if self.solver is None:
            self.solver = piqp.SparseSolver()
            self.solver.settings.verbose = False
            self.solver.setup(**data)
        else:
            self.solver.update(**data)
        t0 = time.perf_counter()
        status = self.solver.solve()
        elapsed = time.perf_counter() - t0
        return np.array(self.solver.result.x), "Solved" if status == piqp.PIQP_SOLVED else status.name, elapsed


_SUBPROBLEMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def convex_subproblem(nlp: FlipNlp, lbx: np.ndarray, ubx: np.ndarray, solver: str = "clarabel") -> ConvexSubproblem:
    """The process's one :class:`ConvexSubproblem` for ``nlp``, ``solver`` and the pattern of finite and equal
    bounds in ``lbx``/``ubx`` (values may differ: they are updated per solve)."""
    key = (solver, np.isfinite(lbx).tobytes(), np.isfinite(ubx).tobytes(), (lbx == ubx).tobytes())
    built = _SUBPROBLEMS.setdefault(nlp, {})
    if key not in built:
        built[key] = ConvexSubproblem(nlp, lbx, ubx, solver)
    sub = built[key]
    sub.bind(lbx, ubx)
    return sub


def restart_qp_solvers() -> None:
    """Set every QP solver this process keeps up afresh at its next solve. A solver updated from one PTR call to
    the next keeps state from the calls before (PIQP its regularisation), so a closed-loop flight restarts them
    at its start: its re-plans then depend on that flight alone, not on what the process flew before it."""
    for built in _SUBPROBLEMS.values():
        for sub in built.values():
            sub.restart()


def trust_scales(nlp: FlipNlp, problem: Problem, settings: Ptr | None = None) -> np.ndarray:
    """Each decision variable's expected range ``S`` (n,): the trust region's units (docs/model.md).

    Positions: the larger distance from the start to the pad; velocities: the larger of the initial speed
    and the free-fall speed over the drop; mass: the propellant; throttle: its range; durations: t_f. The
    attitude, on which thrust and drag directions depend through sin and cos, gets a tighter region: pitch
    0.25 rad, pitch rate 0.25 rad per tenth of t_f (tuned on case 1, docs/benchmarks.md); the gimbal, state
    and command, ``settings.gimbal_trust_scale`` of its limit (``settings`` default to the case's ``[ptr]``).
    """
    settings = settings or problem.case.ptr
    x0, target, p = problem.x0, problem.target, problem.params
    distance = max(abs(x0[0] - target[0]), abs(x0[1] - target[1]))
    speed = max(math.hypot(x0[3], x0[4]), math.sqrt(2.0 * p.gravity * abs(x0[1] - target[1])))
    m_dry, m_wet = problem.mass_bounds
    pitch, fraction = ATTITUDE_SCALE_RAD, settings.gimbal_trust_scale
    gimbal = fraction * problem.gimbal_max
    state = np.array(
        [distance, distance, pitch, speed, speed, 10.0 * pitch / problem.final_time, m_wet - m_dry, gimbal]
    )
    controls = problem.control_range * np.array([1.0, fraction])
    blocks = {"X": state[:, None], "Xc": state[:, None], "U": controls[:, None], "tf": problem.final_time}
    return nlp.flatten({name: np.broadcast_to(blocks[name], shape) for name, shape in nlp.shapes.items()})


def trust_diagonal(nlp: FlipNlp, problem: Problem, settings: Ptr | None = None) -> np.ndarray:
    """The trust region's diagonal ``2 w_tr / (K S²)`` (n,): a mean over the K intervals (:func:`trust_scales`)."""
    settings = settings or problem.case.ptr
    return 2.0 * settings.trust_region_weight / (problem.nodes * trust_scales(nlp, problem, settings) ** 2)


def solve_ptr(
    nlp: FlipNlp,
    guess: Guess | None = None,
    problem: Problem | None = None,
    settings: Ptr | None = None,
    throttle_cap: float | None = None,
    throttle_now: float | None = None,
    feasible_after: int | None = None,
) -> PtrResult:
    """PTR from ``guess`` (the simple cold start when ``None``) on ``nlp``'s model and constraints.

    ``problem`` supplies parameter values and bounds, as in :meth:`FlipNlp.solve`; ``settings`` default to
    its case's ``[ptr]`` table, ``throttle_cap`` and ``throttle_now`` as in :meth:`FlipNlp.bounds`. With
    ``feasible_after``, PTR also stops (status ``"Feasible"``) at the first iterate from that many iterations on
    that meets the dynamics (``settings.feasibility_tolerance``): a real-time iteration that goes on only while
    its iterate cannot be flown. Each iteration's cost, defect, virtual control, step, subproblem time and QP
    solver status are in the result's ``history``.
    """
    problem = problem or nlp.problem
    settings = settings or problem.case.ptr
    if problem is not nlp.problem and structure_key(problem) != nlp.structure:
        raise ValueError("problem: its structure differs from the one this NLP was built for; build another")
    if problem.flip_limit is not None:
        raise ValueError("flip limit: PTR does not search the flip window; solve it with Ipopt")
    if guess is None:
        guess = Guess(*simple_initial_guess(problem), problem.final_time)
    lbx, ubx = nlp.bounds(problem, throttle_cap, throttle_now=throttle_now)
    z = np.clip(nlp.initial_point(guess, problem), lbx, ubx)
    p = parameter_vector(problem)
    sub = convex_subproblem(nlp, lbx, ubx, settings.subproblem_solver)
    scale, trust = trust_scales(nlp, problem, settings), trust_diagonal(nlp, problem, settings)
    history = {k: [] for k in ("cost", "defect", "virtual_control", "step", "subproblem_s", "status")}
    status, t0 = "Max_Iterations", time.perf_counter()
    lin = sub.linearise(z, p)
    for i in range(1, settings.max_iterations + 1):
        step, virtual, solver_status, seconds = sub.solve(z, lin, trust, settings.virtual_control_weight)
        history["subproblem_s"].append(seconds)
        history["status"].append(solver_status)
        if solver_status not in SOLVED:
            status = f"Subproblem_Failed ({solver_status})"
            break
        z = z + step
        history["virtual_control"].append(float(np.sum(np.abs(virtual))))
        history["step"].append(float(np.max(np.abs(step) / scale)))
        converged = (
            history["step"][-1] <= settings.step_tolerance
            and history["virtual_control"][-1] <= settings.virtual_control_tolerance
        )
        may_stop = converged or i == settings.max_iterations or (feasible_after is not None and i >= feasible_after)
        lin = sub.values(z, p) if may_stop else sub.linearise(z, p)  # no derivatives where PTR may stop
        history["cost"].append(lin["f"])
        history["defect"].append(float(np.max(np.abs(lin["g"][: sub.nd]))))
        if converged:
            status = "Converged"
            break
        if feasible_after is not None and i >= feasible_after and _meets_dynamics(history, settings):
            status = "Feasible"
            break
        if may_stop and i < settings.max_iterations:
            lin = sub.linearise(z, p)
    elapsed = time.perf_counter() - t0
    w = nlp.unflatten(z)
    grid = solved_grid(problem, w["tf"][:, 0]) if nlp.phased else None
    return PtrResult(
        states=w["X"],
        controls=w["U"],
        final_time=float(np.sum(w["tf"])) if nlp.free_time else problem.final_time,
        objective=lin["f"],
        status=status,
        iterations=len(history["status"]),
        solve_time_s=elapsed,
        build=nlp.build,
        transcription=nlp.method.name,
        decision=z,
        history=history,
        grid=grid,
        feasible=not status.startswith("Subproblem_Failed") and _meets_dynamics(history, settings),
    )


def _meets_dynamics(history: dict, settings: Ptr) -> bool:
    """Whether the last iterate's largest defect is within ``settings.feasibility_tolerance``.

    The virtual control is the last *step's* (its linear model's), not the iterate's: a step that needed some
    still lands on an iterate whose nonlinear defect says how well it meets the dynamics.
    """
    return bool(history["defect"]) and history["defect"][-1] <= settings.feasibility_tolerance
