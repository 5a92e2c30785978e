"""Successive convexification (PTR): its subproblem is the NLP's linearisation, it reaches Ipopt's optimum,
stops at once from it, and never calls a failure converged."""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.methods import Method
from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics, rk4_step
from flipnlp.problem import interval_params, parameter_vector, simple_initial_guess
from flipnlp.solution import Solution
from flipnlp.solvers.nlp import Guess
from flipnlp.solvers.ptr import SOLVED, _Assembly, convex_subproblem, restart_qp_solvers, solve_ptr

from helpers import case1_table, case3_table, run_cli, small_case_file, small_problem, write_case


def perturbed_point(nlp: FlipNlp, problem, seed: int = 0) -> np.ndarray:
    """The cold guess as a decision vector, moved by a few per cent so every term of the map is exercised."""
    z = nlp.initial_point(Guess(*simple_initial_guess(problem), problem.final_time), problem)
    rng = np.random.default_rng(seed)
    return z * (1.0 + 0.03 * rng.standard_normal(z.size)) + 1e-3 * rng.standard_normal(z.size)


def test_assembled_matrix_equals_the_dense_sum_of_its_entries():
    rng = np.random.default_rng(1)
    rows, cols = rng.integers(0, 7, 40), rng.integers(0, 5, 40)  # repeated positions are summed
    sources, coefficients = rng.integers(0, 9, 40), rng.choice([-1.0, 1.0, 2.5], 40)
    source = rng.standard_normal(9)
    dense = np.zeros((7, 5))
    np.add.at(dense, (rows, cols), coefficients * source[sources])
    assembly = _Assembly(rows, cols, sources, coefficients, (7, 5), 9)
    np.testing.assert_allclose(assembly.matrix(source).toarray(), dense, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(assembly.values(source), assembly.matrix(source).data)


def rk4_defects(problem, states, controls, durations) -> np.ndarray:
    """``x_{k+1} − RK4(x_k, u_k, Δt_k)`` by numpy, interval by interval (each interval's own I_sp)."""
    out = []
    for k in range(controls.shape[1]):
        params = interval_params(problem, k)
        step = rk4_step(lambda x, u, p=params: dynamics(x, u, p, numpy_ops), states[:, k], controls[:, k],
                        durations[k], problem.substeps)  # fmt: skip
        out.append(states[:, k + 1] - step)
    return np.concatenate(out)


@pytest.mark.parametrize("case", [1, 2, 3], ids=["case 1, t_f free", "case 2, t_f free", "case 3, two free phases"])
def test_the_subproblem_linearises_the_nlps_own_rk4_map(tmp_path, case):
    """Its defect rows are the RK4 interval map (numpy, to 1e-12); its Jacobian equals central differences
    of them, columns of t_f or the phases' durations included."""
    phased = case == 3
    if phased:  # RK4 substeps of ~0.1 s, well inside its stability limit for the gimbal lag
        table = case3_table(4)
        table["time"]["rk4_substeps"] = 64
        problem = build_problem(load_case(write_case(tmp_path, table)))
        nlp = FlipNlp(problem)
    elif case == 2:  # the surrogate: 12 substeps of 0.1 s as well
        problem = dataclasses.replace(build_problem(with_overrides(load_case(2), nodes=12)), substeps=12)
        nlp = FlipNlp(problem, free_time=True)
    else:
        problem = small_problem(nodes=12, substeps=15)
        nlp = FlipNlp(problem, free_time=True)
    lbx, ubx = nlp.bounds(problem)
    sub = convex_subproblem(nlp, lbx, ubx)
    z, p = perturbed_point(nlp, problem), parameter_vector(problem)
    lin = sub.linearise(z, p)
    parts = nlp.unflatten(z)
    if phased:
        index = np.repeat(np.arange(len(problem.phases)), [ph.intervals for ph in problem.phases])
        durations = parts["tf"][index, 0] / np.array([ph.intervals for ph in problem.phases])[index]
    else:
        durations = parts["tf"][0, 0] * problem.grid
    by_hand = rk4_defects(problem, parts["X"], parts["U"], durations)
    np.testing.assert_allclose(lin["g"][: sub.nd], by_hand, rtol=0, atol=1e-12 * np.abs(parts["X"]).max())
    # the QP's ∇²J is Ipopt's Lagrangian Hessian (the per-interval blocks) at zero multipliers, to rounding
    lagrangian = nlp.oracle("nlp_hess_l")(z, p, 1.0, np.zeros(lin["g"].size)).full()
    objective = np.zeros((z.size, z.size))
    rows, cols = (np.asarray(a) for a in nlp.objective_hessian.sparsity_out(0).get_triplet())
    objective[rows, cols] = lin["hess"]
    np.testing.assert_allclose(objective, np.triu(lagrangian), rtol=0, atol=1e-14 * np.abs(lagrangian).max())

    jacobian = np.zeros((lin["g"].size, z.size))
    rows, cols = (np.asarray(a) for a in sub._jac.sparsity_out(1).get_triplet())
    jacobian[rows, cols] = lin["jac"]
    h = 1e-6 * np.maximum(np.abs(z), 1.0)
    durations = nlp.shapes["tf"][0]  # t_f or each phase's duration: the last entries of z
    columns = np.r_[
        np.random.default_rng(2).choice(z.size - durations, 40, replace=False), -np.arange(1, durations + 1)
    ]
    for j in columns:
        up, down = z.copy(), z.copy()
        up[j] += h[j]
        down[j] -= h[j]
        column = (sub.linearise(up, p)["g"] - sub.linearise(down, p)["g"]) / (2.0 * h[j])
        # central differences: truncation ~h² f''' and rounding ~1e-16 |g| / h, both below 1e-7 here
        np.testing.assert_allclose(jacobian[:, j], column, rtol=0, atol=1e-7 * max(1.0, np.abs(column).max()))


@pytest.fixture(scope="module")
def small_optima():
    """Case 1 at K = 30: Ipopt's optimum and PTR's from the cold start (``(problem, nlp, ipopt, ptr)``)."""
    problem = small_problem()
    nlp = FlipNlp(problem)
    return problem, nlp, nlp.solve(), solve_ptr(nlp)


def test_ptr_reaches_ipopts_optimum_from_the_cold_start(small_optima):
    problem, _, ipopt, ptr = small_optima
    assert ipopt.converged and ptr.converged, (ipopt.status, ptr.status)
    assert ptr.iterations <= 30
    # both stop at their own tolerances (Ipopt's KKT 1e-8, PTR's step 0.1 % of each range): the objectives
    # agree to 1e-6 relative here (2e-7 at K = 90, docs/results.md)
    assert abs(ptr.objective - ipopt.objective) <= 1e-5 * ipopt.objective
    span = problem.control_range[:, None]
    assert np.max(np.abs(ptr.controls - ipopt.controls) / span) < 0.01  # within 1 % of each control's range
    history = ptr.history
    assert history["virtual_control"][-1] <= problem.case.ptr.virtual_control_tolerance
    assert history["step"][-1] <= problem.case.ptr.step_tolerance
    assert set(history["status"]) <= set(SOLVED)  # the QP solver solved every subproblem
    assert Solution.from_result(problem, ptr, "ptr").success


@pytest.mark.parametrize("solver", ["piqp", "clarabel"])
def test_after_a_restart_a_ptr_answer_depends_on_its_inputs_not_on_what_the_process_solved_before(small_optima, solver):
    """The same PTR call, cold, then again after another call on the same built subproblem (another start) and
    ``restart_qp_solvers``: the two iterate histories are identical to the last bit. A QP solver updated across
    calls keeps state (PIQP its regularisation); without the restart a closed-loop flight depended on the flights
    its process flew before it."""
    problem, nlp, ipopt, _ = small_optima
    settings = dataclasses.replace(problem.case.ptr, subproblem_solver=solver, max_iterations=4)
    other = Guess(ipopt.states, ipopt.controls, ipopt.final_time)
    restart_qp_solvers()
    first = solve_ptr(nlp, settings=settings)
    solve_ptr(nlp, other, settings=settings)
    restart_qp_solvers()
    again = solve_ptr(nlp, settings=settings)
    for key in ("cost", "defect", "virtual_control", "step"):
        assert again.history[key] == first.history[key], key
    np.testing.assert_array_equal(again.decision, first.decision)


def test_ptr_stops_at_once_from_ipopts_optimum(small_optima):
    _, nlp, ipopt, _ = small_optima
    again = solve_ptr(nlp, Guess(ipopt.states, ipopt.controls, ipopt.final_time))
    assert again.converged and again.iterations <= 2
    assert again.history["virtual_control"][-1] < 1e-9
    # one step inside the step tolerance (0.1 % of each range) moves J by ~7e-8 relative here: 1e-6 leaves room
    assert abs(again.objective - ipopt.objective) <= 1e-6 * ipopt.objective


def test_an_iterate_is_feasible_by_its_own_defect_not_by_its_last_steps_virtual_control(small_optima):
    """The closed loop flies an unconverged iterate that meets the dynamics. Whether it does is its RK4 defect
    (numpy, here), not the virtual control of the step that reached it (that step's linear model's)."""
    problem, nlp, ipopt, _ = small_optima
    # no step's virtual control is below 1e-30 (rounding leaves ~1e-12), so PTR never converges here
    settings = dataclasses.replace(problem.case.ptr, virtual_control_tolerance=1e-30, max_iterations=2)
    result = solve_ptr(nlp, Guess(ipopt.states, ipopt.controls, ipopt.final_time), settings=settings)
    assert not result.converged and result.history["virtual_control"][-1] > settings.virtual_control_tolerance
    defects = rk4_defects(problem, result.states, result.controls, problem.final_time * problem.grid)
    assert np.abs(defects).max() <= settings.feasibility_tolerance and result.feasible
    tight = dataclasses.replace(settings, feasibility_tolerance=np.abs(defects).max() / 2)
    assert not solve_ptr(nlp, Guess(ipopt.states, ipopt.controls, ipopt.final_time), settings=tight).feasible


def test_a_real_time_iteration_stops_at_its_first_iterate_that_meets_the_dynamics(small_optima):
    """``feasible_after``: from that many iterations on, PTR stops at the first iterate whose defect is within
    the feasibility tolerance, and only then (the cold start's first iterates are not)."""
    problem, nlp, ipopt, ptr = small_optima
    never = dataclasses.replace(problem.case.ptr, virtual_control_tolerance=1e-30, max_iterations=6)
    optimum = Guess(ipopt.states, ipopt.controls, ipopt.final_time)
    stopped = solve_ptr(nlp, optimum, settings=never, feasible_after=2)
    assert stopped.status == "Feasible" and stopped.iterations == 2 and stopped.feasible and not stopped.converged
    assert solve_ptr(nlp, optimum, settings=never).iterations == 6  # without it: every iteration allowed
    cold = solve_ptr(nlp, settings=never, feasible_after=1)
    tolerance, defects = never.feasibility_tolerance, cold.history["defect"]
    assert cold.status == "Feasible" and cold.iterations > 1, cold.history["defect"]
    assert defects[-1] <= tolerance < min(defects[:-1])
    assert cold.history["defect"][-1] == pytest.approx(ptr.history["defect"][cold.iterations - 1], rel=1e-6)


def test_the_virtual_control_penalty_is_exact_at_the_optimum(small_optima):
    """An l1 penalty reproduces the constrained optimum when its weight exceeds every defect multiplier."""
    problem, nlp, ipopt, _ = small_optima
    multipliers = np.abs(ipopt.multipliers["lam_g"][: nlp.defect_rows])
    assert multipliers.max() < problem.case.ptr.virtual_control_weight / 100


def test_an_unreachable_landing_is_not_converged_and_not_verified(tmp_path):
    """100 kg of propellant cannot stop a 1.2 km fall: the virtual control stays, PTR says so."""
    table = case1_table()
    table["time"].update(nodes=20, rk4_substeps=4)
    table["vehicle"]["mass_dry_kg"] = table["vehicle"]["mass_wet_kg"] - 100.0
    table["ptr"]["max_iterations"] = 8
    problem = build_problem(load_case(write_case(tmp_path, table)))
    result = solve_ptr(FlipNlp(problem))
    assert result.status == "Max_Iterations" and not result.converged
    assert result.history["virtual_control"][-1] > 1e-3  # the dynamics it could not meet, in the history
    assert not Solution.from_result(problem, result, "ptr").success


@pytest.mark.parametrize(
    "solver, statuses",
    [("clarabel", {"PrimalInfeasible"}), ("piqp", {"PIQP_PRIMAL_INFEASIBLE", "PIQP_MAX_ITER_REACHED"})],
    ids=["clarabel", "piqp"],
)
def test_a_failed_subproblem_is_reported_with_the_solvers_status(solver, statuses):
    """Clarabel certifies the infeasibility; so does PIQP 0.7, while PIQP 0.6 runs out of iterations (its
    detection did not see crossed bounds). Either way PTR stops and says which."""
    problem = small_problem(nodes=10, substeps=2)
    cap = problem.throttle_bounds[0] / 2  # a throttle cap below the minimum: no point satisfies the bounds
    settings = dataclasses.replace(problem.case.ptr, subproblem_solver=solver)
    result = solve_ptr(FlipNlp(problem), throttle_cap=cap, settings=settings)
    assert result.status in {f"Subproblem_Failed ({status})" for status in statuses}, result.status
    assert not result.converged and not result.feasible and result.iterations == 1


@pytest.mark.parametrize("case", [1, 3], ids=["case 1", "case 3, phase rows as inequalities"])
def test_clarabel_and_piqp_take_the_same_step(tmp_path, case):
    """One subproblem, two interior-point QP solvers, two forms (every bound a row for Clarabel; bounds as
    bounds for PIQP): the same step. Both stop at 1e-8 residuals; the QP's smallest curvature is the trust
    region's (~1e-2 here), so the steps agree to ~1e-6 of each variable's range, and 1e-5 leaves room for BLAS."""
    from flipnlp.solvers.ptr import trust_diagonal, trust_scales

    if case == 3:
        problem = build_problem(load_case(write_case(tmp_path, case3_table(4))))
    else:
        problem = small_problem(nodes=12, substeps=4)
    nlp = FlipNlp(problem)
    lbx, ubx = nlp.bounds(problem)
    z = np.clip(perturbed_point(nlp, problem), lbx, ubx)
    scale, trust = trust_scales(nlp, problem), trust_diagonal(nlp, problem)
    steps = {}
    for solver in ("clarabel", "piqp"):
        sub = convex_subproblem(nlp, lbx, ubx, solver)
        lin = sub.linearise(z, parameter_vector(problem))
        step, virtual, status, _ = sub.solve(z, lin, trust, problem.case.ptr.virtual_control_weight)
        assert status in SOLVED, (solver, status)
        steps[solver] = step, virtual
    (step_c, virtual_c), (step_p, virtual_p) = steps.values()
    assert np.max(np.abs(step_c) / scale) > 1e-2  # a real step, not a fixed point
    assert np.max(np.abs(step_c - step_p) / scale) < 1e-5
    assert np.abs(virtual_c - virtual_p).sum() < 1e-5 * max(1.0, np.abs(virtual_c).sum())


def test_ptr_reaches_the_same_optimum_with_clarabel(small_optima):
    problem, nlp, _, ptr = small_optima
    assert problem.case.ptr.subproblem_solver == "piqp"  # the case file's
    settings = dataclasses.replace(problem.case.ptr, subproblem_solver="clarabel")
    other = solve_ptr(nlp, settings=settings)
    assert other.converged and ptr.converged
    # both PTR runs stop at the same step tolerance (0.1 % of each range): J within 1e-6, controls within 0.1 %
    assert abs(other.objective - ptr.objective) <= 1e-6 * ptr.objective
    assert np.max(np.abs(other.controls - ptr.controls) / problem.control_range[:, None]) < 1e-3


def test_ptr_weights_come_from_the_case_and_are_validated(tmp_path):
    table = case1_table()
    table["ptr"]["trust_region_weight"] = 0.0
    with pytest.raises(Exception, match=r"ptr.trust_region_weight: must be > 0, got 0.0"):
        load_case(write_case(tmp_path, table))
    table["ptr"].update(trust_region_weight=1e-2, subproblem_solver="osqp")
    with pytest.raises(Exception, match=r"ptr.subproblem_solver: expected one of clarabel, piqp, got 'osqp'"):
        load_case(write_case(tmp_path, table))
    problem = small_problem(nodes=10, substeps=2)
    settings = dataclasses.replace(problem.case.ptr, max_iterations=1)
    assert solve_ptr(FlipNlp(problem), settings=settings).iterations == 1
    assert copy.deepcopy(problem.case.ptr) == load_case(1).ptr


def test_three_methods_side_by_side_in_the_files_the_table_and_the_figure(tmp_path):
    from flipnlp.plots.run_figures import figure_history, load_run

    out = tmp_path / "run"
    args = ["--case", str(small_case_file(tmp_path)), "--methods", "adam,ipopt,ptr", "--adam-iterations", "300"]
    result = run_cli("solve", *args, "--no-compile", "--no-plots", "--no-progress", "--out", str(out))
    assert result.returncode == 0, result.stderr
    ptr, ipopt = (json.loads((out / f"solution_{m}.json").read_text()) for m in ("ptr", "ipopt"))
    assert ptr["method"] == "ptr (cold start, piqp)" and ptr["status"] == "Converged" and ptr["success"]
    assert abs(ptr["verification"]["fuel_kg"] - ipopt["verification"]["fuel_kg"]) < 0.1  # kg, one optimum
    assert len(ptr["history"]["step"]) == ptr["iterations"] and set(ptr["history"]) >= {"defect", "subproblem_s"}
    report = json.loads((out / "report.json").read_text())
    assert list(report["solutions"]) == ["adam", "ipopt (warm)", "ipopt (cold)", "ptr"]
    row = report["solutions"]["ptr"]
    assert row["fuel_kg"] == ptr["verification"]["fuel_kg"] and row["iterations"] == ptr["iterations"]
    assert row["throttle_mae_pct"] < 0.1  # % of the range: the same control profile as Ipopt's
    assert "solution_ptr.json" in json.loads((out / "run.json").read_text())["files"]
    header = next(line for line in result.stdout.splitlines() if "ipopt (cold)" in line)
    assert header.rstrip(" ┃|").endswith("ptr")  # PTR is the table's last column
    assert f"{row['fuel_kg']:.2f}" in result.stdout
    figure = figure_history(load_run(out))
    drawn = {line.get_gid() for ax in figure.axes for line in ax.lines}
    assert {"ptr-defect", "ptr-step", "ptr-virtual-control", "ipopt-inf_pr", "adam-loss"} <= drawn


def test_the_python_api_runs_ptr_from_ipopts_optimum():
    from flipnlp.studies.crosscheck import run_crosscheck

    problem = small_problem(nodes=20, substeps=8)
    check = run_crosscheck(problem, ptr="ipopt")
    ptr = check.solutions[Method.PTR]
    assert ptr.success and ptr.iterations <= 2 and ptr.method == "ptr (ipopt start, piqp)"
    assert check.comparison[Method.PTR]["throttle_mae_pct"] < 0.1  # % of range: within its step tolerance (0.1 %)
    with pytest.raises(ValueError, match="ptr: a warm start needs Adam's solution or a warm-start file"):
        run_crosscheck(problem, ptr="warm")
