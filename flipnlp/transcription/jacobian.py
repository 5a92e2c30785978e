"""The constraint Jacobian of the multiple-shooting NLP, assembled from one block per interval.

The constraints are the defects ``x_{k+1} − F(x_k, u_k)``, column by column,
then ``x_0 − x0``, the terminal conditions and any phases' path limits. Each
defect depends nonlinearly on its interval's ``(x_k, u_k)`` only (and on its t_f
or its phase's duration when free): its block ``−∂F/∂(x, u[, t_f])`` is one SX
function mapped over the K intervals; the rest are constant. CasADi's generic Jacobian of the whole graph
gets the same numbers by forward sweeps through the mapped RK4 map; the
block's own SX graph is smaller (3 400 instructions against the forward
mode's 6 100 for case 1, 33 000 against 57 000 for case 2's surrogate).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import N_STATES
from flipnlp.problem import Problem
from flipnlp.transcription.schemes import (
    decision_index,
    horizon_positions,
    interval_arguments,
    interval_expression,
    interval_step,
    interval_symbols,
    interval_variables,
)

NAMES_IN, NAMES_OUT = ["x", "p"], ["g", "jac_g_x"]  # Ipopt's nlp_jac_g signature


def interval_jacobian(problem: Problem, free_time: bool) -> ca.Function:
    """``(x, u, t_f, share, θ) -> −∂F/∂(x, u[, t_f])`` as one SX function (8 × 10, or 8 × 11)."""
    x, u, _, theta = interval_symbols()
    horizon, share = ca.SX.sym("tf"), ca.SX.sym("share")
    x_next = interval_expression(problem, x, u, interval_step(horizon, share), theta)
    block = -ca.jacobian(x_next, interval_variables(x, u, horizon, free_time))
    return ca.Function("interval_jacobian", [x, u, horizon, share, theta], [block])


def constraint_jacobian(problem: Problem, nlp: dict, free_time: bool) -> ca.Function:
    """Ipopt's ``nlp_jac_g(x, p) -> (g, jac_g_x)`` for the multiple-shooting ``nlp`` (its ``x``, ``p``, ``g``).

    The first ``8 K`` rows, the defects, from the blocks; the rest (boundary conditions and, with phases,
    the path limits) are linear: CasADi's Jacobian of them is constant.
    """
    K = problem.nodes
    w, p, g = nlp["x"], nlp["p"], nlp["g"]
    size, defect_rows = w.numel(), N_STATES * K
    block = interval_jacobian(problem, free_time)
    local = block.sparsity_out(0)
    rows_local, cols_local = np.array(local.row()), np.array(local.get_col())
    horizons = horizon_positions(problem, size)
    rows = [rows_local + N_STATES * k for k in range(K)]
    cols = [decision_index(cols_local, k, K, horizons[k]) for k in range(K)]
    defects = np.arange(defect_rows)  # the constant +x_{k+1} of each defect
    rows, cols = np.concatenate([*rows, defects]), np.concatenate([*cols, defects + N_STATES])
    order = np.argsort(cols * defect_rows + rows)  # column-major, CasADi's order; no entry twice
    counts = np.bincount(cols, minlength=size)
    pattern = ca.Sparsity(defect_rows, size, np.concatenate([[0], np.cumsum(counts)]).tolist(), rows[order].tolist())
    blocks = block.map(K)(*interval_arguments(w, p, problem, free_time))
    values = ca.vertcat(blocks.nz[:], ca.DM.ones(defect_rows))
    jacobian = ca.vertcat(ca.MX(pattern, values[order.tolist()]), ca.jacobian(g[defect_rows:], w))
    return ca.Function("nlp_jac_g", [w, p], [g, jacobian], NAMES_IN, NAMES_OUT)
