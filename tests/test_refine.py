"""Non-uniform time grids and mesh refinement: the grid's arithmetic by hand, an NLP on a refined grid against
the re-simulation, and ``--refine`` turning a solve that fails to verify into one that verifies."""

import dataclasses
import json
import math

import numpy as np
import pytest

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.problem import control_spacing, node_times, objective
from flipnlp.solvers.refine import local_errors, pieces, refine, split_guess
from flipnlp.transcription.flip_window import arrival_node, start_nodes
from flipnlp.verification import verify

from helpers import run_cli, small_problem


def on_grid(problem, grid):
    return dataclasses.replace(problem, grid=np.asarray(grid, float))


def test_node_times_and_the_smoothness_spacing_by_hand():
    grid = np.array([0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(node_times(grid, 2.0), [0.0, 0.2, 0.6, 1.2, 2.0], rtol=1e-15)
    np.testing.assert_allclose(control_spacing(grid), [0.15, 0.25, 0.35], rtol=1e-15)
    problem = on_grid(small_problem(nodes=4), grid)
    controls = np.array([[0.25, 0.5, 0.5, 1.0], [0.0, 0.0, 0.0, 0.0]])  # throttle steps 0.25, 0, 0.5
    # J = fuel + w Σ (Δu / range)² / h_k with h = t_f × spacing: 0.25² / 0.3 + 0.5² / 0.7 over t_f = 2
    span = problem.control_range[0]
    rough = ((0.25 / span) ** 2 / (2 * 0.15) + (0.5 / span) ** 2 / (2 * 0.35)) * problem.smoothness_weight
    assert objective(1.0, 0.75, controls, 2.0, problem) == pytest.approx(0.25 + rough, rel=1e-14)
    uniform = small_problem(nodes=4)  # on equal intervals the same sum over Δt = t_f / K
    expected = 0.25 + ((0.25 / span) ** 2 + (0.5 / span) ** 2) / 0.5 * uniform.smoothness_weight
    assert objective(1.0, 0.75, controls, 2.0, uniform) == pytest.approx(expected, rel=1e-14)


def test_the_flip_window_counts_node_times_on_a_non_uniform_grid():
    # shares 0.1, 0.1, 0.3, 0.3, 0.2 of 10 s: nodes at 0, 1, 2, 5, 8, 10 s; a 4 s limit
    problem = on_grid(small_problem(nodes=5), [0.1, 0.1, 0.3, 0.3, 0.2])
    problem = dataclasses.replace(problem, final_time=10.0 / problem.scales.time_s,
                                  flip_limit=4.0 / problem.scales.time_s)  # fmt: skip
    assert [arrival_node(problem, s) for s in range(4)] == [2, 3, 3, 4]  # the last node within 4 s of the start
    assert start_nodes(problem) == [0, 1, 2, 3]  # from 8 s the window would outlast t_f


def test_pieces_split_by_the_fifth_root_of_the_error_ratio():
    errors = np.array([0.0, 0.01, 0.011, 0.3, 1e6, math.inf])
    # ratio 1.1 → 2 (any interval over ε splits), 30 → ⌈30^0.2⌉ = 2, 1e8 → 40, capped at 4; inf → the cap
    assert pieces(errors, 0.01, 4).tolist() == [1, 1, 2, 2, 4, 4]
    assert pieces(np.array([0.01 * 33.0]), 0.01, 8).tolist() == [3]  # 33^0.2 = 2.01


def test_a_split_guess_keeps_the_coarse_nodes_and_holds_the_controls(problem_k30_result):
    problem, result = problem_k30_result
    counts = np.ones(problem.nodes, int)
    counts[[0, 7]] = [3, 2]
    grid, guess = split_guess(problem, result, counts)
    assert grid.size == 33 and grid.sum() == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(grid[:3], problem.grid[0] / 3, rtol=1e-15)
    old_nodes = np.concatenate([[0], np.cumsum(counts)])
    np.testing.assert_array_equal(guess.states[:, old_nodes], result.states)  # the coarse nodes, unchanged
    np.testing.assert_array_equal(guess.controls[:, :3], np.repeat(result.controls[:, :1], 3, axis=1))
    # the inserted nodes lie on the accurate path from the coarse node: its re-simulation on the refined grid
    refined = on_grid(problem, grid)
    check = verify(refined, guess.controls, result.final_time, guess.states)
    assert check.max_state_gap["y"] < 0.5  # m: the coarse solve's own gap to the accurate path


@pytest.fixture(scope="module")
def problem_k30_result():
    problem = small_problem(nodes=30)
    result = FlipNlp(problem).solve()
    assert result.converged
    return problem, result


@pytest.mark.parametrize("transcription", ["multiple-shooting", "collocation"])
def test_an_nlp_on_a_non_uniform_grid_matches_its_re_simulation(transcription):
    # K = 60 (six RK4 substeps) verifies on the uniform grid, by either transcription; on intervals of alternately
    # 0.7 and 1.3 times the uniform one it must too, with the solver's states on the re-simulated path
    base = small_problem(nodes=60)
    problem = on_grid(base, np.tile([0.7 / 60, 1.3 / 60], 30))
    result = FlipNlp(problem, transcription).solve()
    check = verify(problem, result.controls, result.final_time, result.states)
    assert result.converged and check.passed, check.failures
    assert check.max_state_gap["y"] < 0.5 and check.max_state_gap["vy"] < 0.05  # m, m/s: the tolerances
    uniform = FlipNlp(base, transcription).solve()
    # the same problem on another grid of the same size: the fuel within 0.5 % (discretisation)
    assert check.fuel_kg == pytest.approx(verify(base, uniform.controls, uniform.final_time).fuel_kg, rel=5e-3)


@pytest.fixture(scope="module")
def late_landing():
    """Case 1 at t_f = 30 s on K = 90: Ipopt converges, the re-simulation misses (0.1 m/s), refinement mends it."""
    problem = build_problem(with_overrides(load_case(1), final_time=30.0))
    nlp = FlipNlp(problem)
    result = nlp.solve()
    return problem, nlp, result


def test_refinement_verifies_a_solve_the_coarse_grid_does_not(late_landing):
    problem, nlp, result = late_landing
    refined = refine(nlp, result)
    first, last = refined.passes[0], refined.passes[-1]
    assert result.converged and not first.verified and first.nodes == 90
    assert last.verified and 2 <= len(refined.passes) <= 5 and refined.result.converged  # within 4 passes
    assert last.largest_error < first.largest_error
    # refined where the dynamics are fast (the 108 m/s start, the flip, the landing burn), not in the coast
    dt_s = np.diff(refined.problem.node_times()) * problem.scales.time_s
    t_s = refined.problem.node_times()[:-1] * problem.scales.time_s
    assert dt_s[0] == pytest.approx(30 / 90 / 2, rel=1e-9) and np.all(dt_s[(t_s > 2.5) & (t_s < 5.5)] > 0.33)
    assert refined.problem.nodes == last.nodes > 90 and not refined.problem.uniform
    errors = local_errors(refined.problem, refined.result.states, refined.result.controls, refined.result.final_time)
    assert float(errors.max()) == pytest.approx(last.largest_error, rel=1e-12)


def test_solve_refine_writes_the_refined_optimum_and_its_passes(tmp_path):
    out = tmp_path / "run"
    args = ("solve", "--case", "1", "--no-adam", "--no-compile", "--no-plots", "--final-time", "30")
    result = run_cli(*args, "--refine", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "mesh refinement" in result.stdout and "ipopt (refined)" in result.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["reference"] == "ipopt (refined)" and report["refinement"][-1]["verified"]
    assert not report["refinement"][0]["verified"] and report["refinement"][0]["nodes"] == 90
    solution = json.loads((out / "solution_ipopt.json").read_text())
    t = np.array(solution["t"])
    assert solution["success"] and t.size == report["refinement"][-1]["nodes"] + 1 and t[-1] == 30.0
    assert np.ptp(np.diff(t)) > 0.1  # a non-uniform grid in the file
    refused = run_cli(*args[:-1], "50", "--out", str(tmp_path / "bad"))
    message = "--final-time: must lie in the case's bounds [12, 40] s, got 50"
    assert refused.returncode == 2 and message in refused.stderr


def test_adam_keeps_the_papers_uniform_grid_and_a_flip_limit_needs_an_interval(tmp_path):
    from flipnlp import AdamSettings, run_adam

    problem = on_grid(small_problem(nodes=4), [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="Adam: the paper's method needs a uniform time grid"):
        run_adam(problem, AdamSettings.from_case(problem, iterations=1))
    refused = run_cli("solve", "--case", "1", "--no-adam", "--max-flip-time", "0.2", "--out", str(tmp_path / "r"))
    message = "--max-flip-time: must be >= one control interval (0.222 s), got 0.2"  # K = 90 over 20 s
    assert refused.returncode == 2 and message in refused.stderr
