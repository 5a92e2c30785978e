"""The constraint Jacobian of the multiple-shooting NLP, assembled from one block per interval.

The constraints are the defects ``x_{k+1} − F(x_k, u_k)``, column by column,
then ``x_0 − x0`` and the terminal conditions. Each defect depends nonlinearly
on its interval's ``(x_k, u_k)`` only (and on t_f when it is free): its block
``−∂F/∂(x, u[, t_f])`` is one SX function mapped over the K intervals, the
rest are constant ±1 entries. CasADi's generic Jacobian of the whole graph
gets the same numbers by forward sweeps through the mapped RK4 map; the
block's own SX graph is smaller (3 400 instructions against the forward
mode's 6 100 for case 1, 33 000 against 57 000 for case 2's surrogate).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import N_STATES
from flipnlp.problem import TERMINAL_STATES, Problem
from flipnlp.transcription.schemes import (
    decision_index,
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
    """Ipopt's ``nlp_jac_g(x, p) -> (g, jac_g_x)`` for the multiple-shooting ``nlp`` (its ``x``, ``p``, ``g``)."""
    K = problem.nodes
    w, p, g = nlp["x"], nlp["p"], nlp["g"]
    size, rows_total = w.numel(), g.numel()
    block = interval_jacobian(problem, free_time)
    local = block.sparsity_out(0)
    rows_local, cols_local = np.array(local.row()), np.array(local.get_col())
    rows = [rows_local + N_STATES * k for k in range(K)]
    cols = [decision_index(cols_local, k, K, size) for k in range(K)]
    # the constant entries: +x_{k+1} in each defect, x_0 and the terminal states in the boundary rows
    defects = np.arange(N_STATES * K)
    terminal = N_STATES * K + np.arange(N_STATES)[TERMINAL_STATES]  # the last node's terminal states
    rows += [defects, N_STATES * K + np.arange(N_STATES), N_STATES * (K + 1) + np.arange(terminal.size)]
    cols += [defects + N_STATES, np.arange(N_STATES), terminal]
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    order = np.argsort(cols * rows_total + rows)  # column-major, CasADi's order; no entry twice
    counts = np.bincount(cols, minlength=size)
    pattern = ca.Sparsity(rows_total, size, np.concatenate([[0], np.cumsum(counts)]).tolist(), rows[order].tolist())
    blocks = block.map(K)(*interval_arguments(w, p, problem, free_time))
    values = ca.vertcat(blocks.nz[:], ca.DM.ones(rows.size - K * local.nnz()))
    jacobian = ca.MX(pattern, values[order.tolist()])
    return ca.Function("nlp_jac_g", [w, p], [g, jacobian], NAMES_IN, NAMES_OUT)
