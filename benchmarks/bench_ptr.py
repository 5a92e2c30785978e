"""PTR (successive convexification) beside Ipopt, and its convex subproblem through Clarabel's and PIQP's own APIs
beside CVXPY.

Usage: python benchmarks/bench_ptr.py [--repeats 5] [--subproblems 20] [--no-cvxpy]

Part 1, per case (case 1 at C_D 0.5 / 1.0 / 1.5, case 2, case 3; compiled C, warm cache): Ipopt cold, and PTR
cold on the same NLP with each QP solver (median solve time over the repeats, iterations, verified fuel, their
difference), PTR from Ipopt's optimum (iterations), PTR's median subproblem time, and one linearisation at
Ipopt's optimum (median of 20) with the objective's own Hessian beside the same with the Lagrangian's at zero
multipliers.

Part 2, case 1 C_D 1.0, K = 90: one PTR subproblem at a fixed linearisation (PTR's fifth iterate from the cold
start), solved repeatedly (a) by Clarabel and (b) by PIQP through their Python APIs with the values updated in
place, and (c) by CVXPY with DPP parameters (per-interval Jacobian blocks, right-hand sides, gradient) handing
the same QP to Clarabel with the same settings; medians of the whole call (update + solve), and the largest
difference of each step from Clarabel's. (c) needs ``pip install cvxpy`` (not a flipnlp dependency)."""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.case import QP_SOLVERS
from flipnlp.problem import parameter_vector
from flipnlp.solution import Solution
from flipnlp.solvers.codegen import Evaluation
from flipnlp.solvers.ptr import convex_subproblem, solve_ptr, trust_diagonal, trust_scales
from flipnlp.studies.crosscheck import optimum_guess

CASES = (("1", 0.5), ("1", 1.0), ("1", 1.5), ("2", None), ("3", None))


def compare_methods(repeats: int) -> Table:
    table = Table(title=f"PTR and Ipopt on the same NLP (compiled C; medians of {repeats})", title_justify="left")
    columns = ("case", "Ipopt [s]", "it", "QP solver", "PTR [s]", "it", "PTR / Ipopt", "fuel Ipopt [kg]",
               "fuel PTR [kg]", "Δ fuel [%]", "PTR from Ipopt: it", "subproblem [ms]", "linearise [ms]",
               "… Lagrangian's ∇² [ms]", "verified")  # fmt: skip
    for col in columns:
        table.add_column(escape(col), justify="right")
    for name, cd in CASES:
        case = load_case(name) if cd is None else with_overrides(load_case(name), drag_coefficient=cd)
        problem = build_problem(case)
        nlp = FlipNlp(problem, evaluation=Evaluation(compile=True))
        ipopt = [nlp.solve() for _ in range(repeats)]
        best = ipopt[-1]
        fuel_i = Solution.from_result(problem, best, "ipopt").verification
        t_i = statistics.median(r.solve_time_s for r in ipopt)
        own, lagrangian = linearise_ms(nlp, problem, best.decision)
        label = f"case {name}" + (f", C_D {cd:g}" if cd is not None else "")
        for solver in QP_SOLVERS:
            settings = dataclasses.replace(problem.case.ptr, subproblem_solver=solver)
            ptr = [solve_ptr(nlp, settings=settings) for _ in range(repeats)]
            again = solve_ptr(nlp, optimum_guess(problem, best), settings=settings)
            fuel_p = Solution.from_result(problem, ptr[-1], "ptr").verification
            t_p = statistics.median(r.solve_time_s for r in ptr)
            sub_ms = 1e3 * statistics.median(s for r in ptr for s in r.history["subproblem_s"])
            table.add_row(label, f"{t_i:.3f}", str(best.iterations), solver, f"{t_p:.3f}", str(ptr[-1].iterations),
                          f"{t_p / t_i:.1f}", f"{fuel_i.fuel_kg:.1f}", f"{fuel_p.fuel_kg:.1f}",
                          f"{100 * (fuel_p.fuel_kg - fuel_i.fuel_kg) / fuel_i.fuel_kg:+.4f}",
                          str(again.iterations), f"{sub_ms:.1f}", f"{own:.2f}", f"{lagrangian:.2f}",
                          f"{fuel_i.passed and best.converged} / {fuel_p.passed and ptr[-1].converged}")  # fmt: skip
    return table


def linearise_ms(nlp, problem, z, count: int = 20) -> tuple[float, float]:
    """Median [ms] of PTR's linearisation at ``z``, and of the same with the Lagrangian's Hessian at zero
    multipliers (the compiled ``nlp_hess_l``) in place of the objective's own."""
    lbx, ubx = nlp.bounds(problem)
    sub, p = convex_subproblem(nlp, lbx, ubx), parameter_vector(problem)
    jac, grad, hess = (nlp.oracle(n) for n in ("nlp_jac_g", "nlp_grad_f", "nlp_hess_l"))
    zeros = np.zeros(nlp.constraint_rows)

    def lagrangian():
        jac(z, p), grad(z, p), hess(z, p, 1.0, zeros)

    medians = []
    for call in (lambda: sub.linearise(z, p), lagrangian):
        times = []
        for _ in range(count):
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
        medians.append(1e3 * statistics.median(times))
    return medians[0], medians[1]


def one_subproblem(problem, nlp):
    """PTR's fifth iterate from the cold start: the point, its linearisation, the trust diagonal, w_vc."""
    settings = dataclasses.replace(problem.case.ptr, max_iterations=5)
    z = solve_ptr(nlp, settings=settings).decision
    lbx, ubx = nlp.bounds(problem)
    sub = convex_subproblem(nlp, lbx, ubx)
    lin = sub.linearise(z, parameter_vector(problem))
    trust = trust_diagonal(nlp, problem)
    return sub, z, lin, trust, problem.case.ptr.virtual_control_weight, lbx, ubx


def cvxpy_model(problem, nlp, sub, lin, trust, w_vc, lbx, ubx):
    """The same QP in CVXPY with DPP parameters; returns ``(problem, set_values(z, lin), step())``."""
    import cvxpy as cp
    import scipy.sparse as sp

    K, n = problem.nodes, lbx.size
    X, U = cp.Variable((8, K + 1)), cp.Variable((2, K))
    vp, vn = cp.Variable((8, K), nonneg=True), cp.Variable((8, K), nonneg=True)
    dz = cp.hstack([cp.vec(X, order="F"), cp.vec(U, order="F")])
    Ax = [cp.Parameter((8, 8)) for _ in range(K)]
    Bu = [cp.Parameter((8, 2)) for _ in range(K)]
    g = cp.Parameter((8, K))
    boundary = cp.Parameter(14)
    grad = cp.Parameter(n)
    finite_lo, finite_hi = np.flatnonzero(np.isfinite(lbx)), np.flatnonzero(np.isfinite(ubx))
    lo, hi = cp.Parameter(finite_lo.size), cp.Parameter(finite_hi.size)
    rows, cols = (np.asarray(a) for a in sub._jac.sparsity_out(1).get_triplet())
    hess_rows, hess_cols = (np.asarray(a) for a in sub._hess.sparsity_out(0).get_triplet())
    upper = hess_rows <= hess_cols
    H = sp.coo_matrix((lin["hess"], (hess_rows[upper], hess_cols[upper])), shape=(n, n)).toarray()
    Q = sp.csc_matrix(np.triu(H) + np.triu(H, 1).T + np.diag(trust))
    constraints = [X[:, k + 1] + Ax[k] @ X[:, k] + Bu[k] @ U[:, k] + g[:, k] == vp[:, k] - vn[:, k] for k in range(K)]
    constraints += [cp.hstack([X[:, 0], X[:6, K]]) == boundary, dz[finite_lo] >= lo, dz[finite_hi] <= hi]
    objective = grad @ dz + 0.5 * cp.quad_form(dz, cp.psd_wrap(Q)) + w_vc * (cp.sum(vp) + cp.sum(vn))
    model = cp.Problem(cp.Minimize(objective), constraints)
    assert model.is_dpp()

    def set_values(z, lin):
        jac = sp.coo_matrix((lin["jac"], (rows, cols)), shape=(lin["g"].size, n)).tocsr()
        for k in range(K):
            block = jac[8 * k : 8 * k + 8]
            Ax[k].value = block[:, 8 * k : 8 * k + 8].toarray()
            Bu[k].value = block[:, 8 * (K + 1) + 2 * k : 8 * (K + 1) + 2 * k + 2].toarray()
        g.value = lin["g"][: 8 * K].reshape(K, 8).T
        boundary.value = -lin["g"][8 * K : 8 * K + 14]
        grad.value = lin["grad"]
        lo.value, hi.value = lbx[finite_lo] - z[finite_lo], ubx[finite_hi] - z[finite_hi]

    return model, set_values, lambda: dz.value


def compare_solvers(count: int, cvxpy: bool) -> Table:
    problem = build_problem(load_case(1))
    nlp = FlipNlp(problem, evaluation=Evaluation(compile=True))
    sub, z, lin, trust, w_vc, lbx, ubx = one_subproblem(problem, nlp)
    table = Table(title=f"one PTR subproblem, case 1, K = 90 (median of {count} calls)", title_justify="left")
    for col in ("interface", "call [ms]", "of which the QP solver [ms]", "ratio to Clarabel", "largest Δ step"):
        table.add_column(escape(col), justify="right")
    base = None
    for solver in QP_SOLVERS:
        own = convex_subproblem(nlp, lbx, ubx, solver)
        direct, inside = [], []
        for _ in range(count):
            t0 = time.perf_counter()
            solved, _, status, seconds = own.solve(z, lin, trust, w_vc)
            direct.append(time.perf_counter() - t0)
            inside.append(seconds)
        assert status == "Solved", (solver, status)
        median = statistics.median(direct)
        if base is None:
            base, step = median, solved
        difference = float(np.max(np.abs(solved - step) / trust_scales(nlp, problem)))
        table.add_row(f"{solver}'s own API, values updated in place", f"{1e3 * median:.1f}",
                      f"{1e3 * statistics.median(inside):.1f}", f"{median / base:.2f}",
                      "—" if solver == "clarabel" else f"{difference:.1e} of its range")  # fmt: skip
    try:
        import cvxpy as cp
    except ImportError:
        cvxpy = False
    if not cvxpy:
        table.add_row("CVXPY (DPP)", "skipped or not installed", "", "", "")
        return table
    model, set_values, cvx_step = cvxpy_model(problem, nlp, sub, lin, trust, w_vc, lbx, ubx)
    options = {"equilibrate_enable": False, "iterative_refinement_enable": False, "presolve_enable": False}
    times, inside = [], []
    for _ in range(count + 1):  # the first call compiles the DPP problem: not timed
        t0 = time.perf_counter()
        set_values(z, lin)
        model.solve(solver=cp.CLARABEL, **options)
        times.append(time.perf_counter() - t0)
        inside.append(model.solver_stats.solve_time)
    difference = float(np.max(np.abs(cvx_step() - step) / trust_scales(nlp, problem)))
    median = statistics.median(times[1:])
    table.add_row(f"CVXPY {cp.__version__} with DPP parameters, Clarabel", f"{1e3 * median:.1f}",
                  f"{1e3 * statistics.median(inside[1:]):.1f}", f"{median / base:.1f}",
                  f"{difference:.1e} of its range")  # fmt: skip
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--subproblems", type=int, default=20)
    parser.add_argument("--no-cvxpy", action="store_true", help="skip part 2's CVXPY row")
    args = parser.parse_args()
    console = Console(width=200)
    console.print(compare_methods(args.repeats))
    console.print(compare_solvers(args.subproblems, not args.no_cvxpy))


if __name__ == "__main__":
    main()
