"""The Lagrangian Hessian of the multiple-shooting NLP, assembled from one block per interval.

Ipopt needs ``∇²(λ_f J + λ_gᵀ g)``. In multiple shooting the defect of interval
``k``, ``x_{k+1} − F(x_k, u_k)``, is nonlinear only in that interval's
``(x_k, u_k)`` (and in t_f, or with phases its phase's duration, when free), and
the boundary conditions and the phases' path limits are linear, so the
constraints' part is block diagonal: the Hessian of
``−λ_kᵀ F(x, u)`` over ``(x, u[, t_f])``, one small SX function, mapped over
the K intervals and scattered into the NLP's pattern by a constant 0/1 matrix
(which also sums the intervals' shares of the t_f entries). The objective's
part (a quadratic in the controls over Δt) is CasADi's own Hessian of J alone.

The numbers are CasADi's generic Hessian of the whole graph, to rounding
(tests/test_hessian.py). For case 1 the generated C is a fifth of the generic
one's size (0.3 against 1.5 MB) and compiles in about a third of the time;
Ipopt's iterations cost 17-27 % less (docs/benchmarks.md).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import N_STATES
from flipnlp.problem import Problem
from flipnlp.transcription.schemes import (
    decision_index,
    discrete_map,
    horizon_positions,
    interval_arguments,
    interval_expression,
    interval_step,
    interval_symbols,
    interval_variables,
)

NAMES_IN, NAMES_OUT = ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]  # Ipopt's nlp_hess_l signature


EXPANDED_LIMIT = 50_000
"""SX instructions up to which an interval's block is expanded into one graph. Measured at K = 90
(both cores busy): case 1's block (8 400) compiles in 4 s instead of 11 s as calls and Ipopt runs
17 % faster; case 2's (77 000, the MLP) compiles in 50 s expanded against 27 s as calls, and
runs at the same speed. Case 3's (48 600: 8 RK4 substeps through the gimbal servo) solves in
1.4-1.6 s expanded against 1.8-2.2 s as calls, building in 126 s against 84 s (one run each, the
test suite beside it)."""


def _block(interval_map, x, u, horizon, share, theta, lam, free_time: bool):
    """Upper triangle of ``∇²(−λᵀ F(x, u, t_f · share, θ))`` over ``(x, u[, t_f])``."""
    step = interval_step(horizon, share)
    variables = interval_variables(x, u, horizon, free_time)
    return ca.triu(ca.hessian(-ca.dot(lam, interval_map(x, u, step, theta)), variables)[0])


def interval_hessian(problem: Problem, free_time: bool) -> ca.Function:
    """``(x, u, t_f, share, θ, λ) -> `` the upper triangle of ``∇²(−λᵀ F)`` over ``(x, u[, t_f])``.

    Expanded into one SX graph when that is small (:data:`EXPANDED_LIMIT`), else
    CasADi's forward-over-reverse calls of the interval map's SX function.
    """
    x, u, _, theta = interval_symbols()
    symbols = [x, u, ca.SX.sym("tf"), ca.SX.sym("share"), theta, ca.SX.sym("lam", N_STATES)]
    expression = _block(functools.partial(interval_expression, problem), *symbols, free_time)
    expanded = ca.Function("interval_hessian", symbols, [expression])
    if expanded.n_instructions() <= EXPANDED_LIMIT:
        return expanded
    calls = [ca.MX.sym(f"in{i}", s.sparsity()) for i, s in enumerate(symbols)]
    expression = _block(discrete_map(problem), *calls, free_time)
    return ca.Function("interval_hessian", calls, [expression])


def lagrangian_hessian(problem: Problem, nlp: dict, free_time: bool) -> ca.Function:
    """Ipopt's ``nlp_hess_l(x, p, lam_f, lam_g)`` for the multiple-shooting ``nlp`` (its ``x``, ``p``, ``f``, ``g``).

    The decision vector is ``[vec X (8, K+1), vec U (2, K)]`` and, with a free
    t_f, ``t_f`` last; the first ``8 K`` constraints are the defects, column by column.
    """
    K = problem.nodes
    w, p = nlp["x"], nlp["p"]
    size = w.numel()
    block = interval_hessian(problem, free_time)
    local = block.sparsity_out(0)
    rows_local, cols_local = np.array(local.row()), np.array(local.get_col())
    horizons = horizon_positions(problem, size)
    rows = np.concatenate([decision_index(rows_local, k, K, horizons[k]) for k in range(K)])
    cols = np.concatenate([decision_index(cols_local, k, K, horizons[k]) for k in range(K)])
    keys, position = np.unique(cols * size + rows, return_inverse=True)  # column-major order: CasADi's
    counts = np.bincount(keys // size, minlength=size)
    pattern = ca.Sparsity(size, size, np.concatenate([[0], np.cumsum(counts)]).tolist(), (keys % size).tolist())
    scatter = ca.DM(ca.Sparsity.triplet(keys.size, position.size, position.tolist(), list(range(position.size))), 1.0)

    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", nlp["g"].numel())
    lam_defects = ca.reshape(lam_g[: N_STATES * K], N_STATES, K)
    blocks = block.map(K)(*interval_arguments(w, p, problem, free_time), lam_defects)
    constraints = ca.MX(pattern, ca.mtimes(scatter, blocks.nz[:]))
    hessian = ca.triu(ca.hessian(lam_f * nlp["f"], w)[0]) + constraints
    return ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [hessian], NAMES_IN, NAMES_OUT)
