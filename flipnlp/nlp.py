"""The CasADi NLP with hard constraints, solved by Ipopt.

Hard constraints: throttle and gimbal bounds, ``m >= m_dry``, the initial state
and the terminal position, velocity, pitch and pitch rate. They are variable
bounds, so Ipopt keeps every iterate inside the actuator limits.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from flipnlp.model import N_CONTROLS, N_STATES
from flipnlp.problem import TERMINAL_STATES, Problem, objective, simple_initial_guess
from flipnlp.transcription import TRANSCRIPTIONS

CONVERGED_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass
class Guess:
    """A primal (and optionally dual) starting point, non-dimensional."""

    states: np.ndarray
    controls: np.ndarray
    final_time: float
    multipliers: dict | None = None


@dataclass
class NlpResult:
    """Raw Ipopt output on the NLP grid (non-dimensional)."""

    states: np.ndarray
    controls: np.ndarray
    final_time: float
    objective: float
    status: str
    iterations: int
    solve_time_s: float
    build_time_s: float
    transcription: str
    multipliers: dict = field(repr=False, default_factory=dict)
    history: dict = field(repr=False, default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status in CONVERGED_STATUSES


class FlipNlp:
    """Build once, solve many times (different guesses).

    Parameters
    ----------
    problem : the scaled problem (its ``nodes`` sets K).
    transcription : ``"multiple-shooting"`` or ``"collocation"``.
    free_time : optimise ``t_f`` within the case's bounds instead of fixing it.
    expand : expand the whole NLP to one SX graph. Faster Ipopt iterations,
        but building it grows to tens of seconds at K = 1440; the default
        keeps the MX graph of mapped SX interval functions (see
        ``docs/benchmarks.md``).
    ipopt_options : extra Ipopt options (e.g. ``{"mu_strategy": "adaptive"}``),
        applied over flipnlp's defaults.
    """

    def __init__(
        self,
        problem: Problem,
        transcription: str = "multiple-shooting",
        free_time: bool = False,
        expand: bool = False,
        ipopt_options: dict | None = None,
    ):
        if transcription not in TRANSCRIPTIONS:
            raise ValueError(f"transcription: expected one of {sorted(TRANSCRIPTIONS)}, got {transcription!r}")
        t0 = time.perf_counter()
        self.problem, self.free_time, self.expand = problem, free_time, expand
        self.ipopt_options = dict(ipopt_options or {})
        self.method = TRANSCRIPTIONS[transcription](problem)
        K = problem.nodes
        shapes = {"X": (N_STATES, K + 1), "U": (N_CONTROLS, K), **self.method.extra_shapes()}
        if free_time:
            shapes["tf"] = (1, 1)
        self._shapes = shapes
        sym = {name: ca.MX.sym(name, *shape) for name, shape in shapes.items()}
        tf = sym["tf"] if free_time else problem.final_time
        dt = tf / K
        X, U = sym["X"], sym["U"]
        g = ca.veccat(*self.method.defects(X, U, dt, sym))
        J = objective(X[6, 0], X[6, K], U, dt, problem)
        nlp = {"x": ca.veccat(*sym.values()), "f": J, "g": g}
        self._solvers: dict = {}
        self._nlp = nlp
        self.build_time_s = time.perf_counter() - t0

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
            opts = {"expand": self.expand, "print_time": False, "ipopt": ipopt}
            self._solvers[key] = ca.nlpsol("flipnlp", "ipopt", self._nlp, opts)
        return self._solvers[key]

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p, K = self.problem, self.problem.nodes
        lo = {n: np.full(s, -np.inf) for n, s in self._shapes.items()}
        hi = {n: np.full(s, np.inf) for n, s in self._shapes.items()}
        for row, lower, upper in ((6, *p.mass_bounds), (1, p.height_min, np.inf)):
            for name in ("X", "Xc"):
                if name in lo:
                    lo[name][row, :], hi[name][row, :] = lower, upper
        for b in (lo, hi):
            b["X"][:, 0] = p.x0
            b["X"][TERMINAL_STATES, K] = p.target
        lo["U"][:] = p.control_lower[:, None]
        hi["U"][:] = p.control_upper[:, None]
        if self.free_time:
            lo["tf"][:], hi["tf"][:] = p.final_time_bounds
        return self._flatten(lo), self._flatten(hi)

    def _flatten(self, parts: dict) -> np.ndarray:
        return np.concatenate([np.asarray(parts[n], float).reshape(-1, order="F") for n in self._shapes])

    def _unflatten(self, w: np.ndarray) -> dict:
        out, i = {}, 0
        for name, shape in self._shapes.items():
            n = shape[0] * shape[1]
            out[name] = w[i : i + n].reshape(shape, order="F")
            i += n
        return out

    def initial_guess(self) -> Guess:
        """The documented cold start of :func:`simple_initial_guess`."""
        states, controls = simple_initial_guess(self.problem)
        return Guess(states, controls, self.problem.final_time)

    def solve(self, guess: Guess | None = None, verbose: bool = False, max_iter: int = 3000) -> NlpResult:
        """Run Ipopt from ``guess`` (the simple cold start when ``None``)."""
        guess = guess or self.initial_guess()
        dt = guess.final_time / self.problem.nodes
        parts = {"X": guess.states, "U": guess.controls}
        parts.update(self.method.extra_guess(guess.states, guess.controls, dt))
        if self.free_time:
            parts["tf"] = np.array([[guess.final_time]])
        lbx, ubx = self._bounds()
        x0 = np.clip(self._flatten(parts), lbx, ubx)
        args = dict(x0=x0, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        warm = guess.multipliers is not None
        if warm:
            args.update(lam_x0=guess.multipliers["lam_x"], lam_g0=guess.multipliers["lam_g"])
        solver = self._solver(verbose, warm, max_iter)
        t0 = time.perf_counter()
        sol = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        w = self._unflatten(np.asarray(sol["x"]).ravel())
        history = {k: list(stats.get("iterations", {}).get(k, [])) for k in ("obj", "inf_pr", "inf_du")}
        return NlpResult(
            states=w["X"],
            controls=w["U"],
            final_time=float(w["tf"][0, 0]) if self.free_time else self.problem.final_time,
            objective=float(sol["f"]),
            status=stats["return_status"],
            iterations=int(stats["iter_count"]),
            solve_time_s=elapsed,
            build_time_s=self.build_time_s,
            transcription=self.method.name,
            multipliers={"lam_x": np.asarray(sol["lam_x"]).ravel(), "lam_g": np.asarray(sol["lam_g"]).ravel()},
            history=history,
        )
