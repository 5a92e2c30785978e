"""The fuel cost of a fast flip: the node window by hand, its search, the limit from the command line, the fronts.

A flip-limited solve searches its start node over some 15 NLPs (10-20 s at K = 30 in the VM), so this file runs
two: ``solve --max-flip-time 4`` end to end, and the Pareto front at another limit (6 s), which must cost less.
"""

import json
import math

import numpy as np
import pytest

from flipnlp import build_problem, load_case
from flipnlp.case import with_overrides
from flipnlp.transcription.flip_window import MARGIN_DEG, arrival_node, pitch_bounds, search, start_nodes

from helpers import case1_table, run_cli, small_problem, write_case


def small_case_file(tmp_path):
    table = case1_table()
    table["time"].update(nodes=30, rk4_substeps=6)  # coarse and fast, still verifying
    return write_case(tmp_path, table)


def test_max_flip_time_enforces_the_limit_and_needs_a_fixed_final_time(tmp_path):
    case = small_case_file(tmp_path)
    limited = build_problem(with_overrides(load_case(case), max_flip_time=4.0))
    assert limited.flip_limit * limited.scales.time_s == pytest.approx(4.0, rel=1e-15)
    refused = run_cli("solve", "--case", str(case), "--no-adam", "--free-time", "--max-flip-time", "4")
    assert refused.returncode == 2 and "--max-flip-time: needs a fixed t_f" in refused.stderr


def test_the_window_counts_nodes_as_worked_out_by_hand(problem1):
    # K = 90 over 20 s: Δt = 2/9 s. A 2.4 s limit is 10.8 intervals: the pitch may leave the start band just after
    # the last node bounded in it, so the arrival node lies ⌊10.8⌋ = 10 nodes later and the continuous flip lasts
    # at most 10 Δt = 2.22 s (11 nodes, the old node-counted window, allowed 2.44 s on the dense path)
    limited = build_problem(with_overrides(problem1.case, max_flip_time=2.4))
    assert [arrival_node(limited, s) - s for s in (0, 7, 79)] == [10, 10, 10]
    assert start_nodes(limited) == list(range(0, 80))  # t_s + 2.4 s <= 20 s: s <= 79.2
    # a limit of exactly 4 intervals (8/9 s) allows exactly 4 of them, not one fewer
    exact = build_problem(with_overrides(problem1.case, max_flip_time=8.0 / 9.0))
    assert arrival_node(exact, 3) == 7
    lo, hi = pitch_bounds(limited, 7)
    band = math.radians(limited.flip_band_deg - MARGIN_DEG)
    theta0, thetaf = limited.x0[2], limited.target[2]
    np.testing.assert_allclose(lo[:8], theta0 - band, rtol=1e-15)
    np.testing.assert_allclose(hi[:8], theta0 + band, rtol=1e-15)
    assert lo[17] == pytest.approx(thetaf - band, rel=1e-15) and hi[17] == pytest.approx(thetaf + band, rel=1e-15)
    free = np.ones(91, bool)
    free[:8] = free[17] = False
    assert np.all(np.isneginf(lo[free])) and np.all(np.isposinf(hi[free]))  # after arrival the pitch is free


def _search_order(limited, best_start, failing=()):
    """The start nodes ``search`` solves, in order, for an objective ``(start - best_start)²``, and its winner."""
    tried = []

    def solve(start):
        tried.append(start)
        converges = start not in failing
        return type("Result", (), {"start": start, "objective": (start - best_start) ** 2, "converged": converges})

    best, results = search(solve, limited)
    assert set(results) == set(tried) and len(tried) == len(set(tried))  # no start node solved twice
    return tried, best


def test_the_search_finds_the_best_start_node_from_a_coarse_grid_and_its_neighbours():
    problem = small_problem()  # K = 30 over 20 s
    limited = build_problem(with_overrides(problem.case, max_flip_time=4.0))
    nodes = start_nodes(limited)
    assert nodes == list(range(0, 25))  # 4 s = 6 intervals: starts up to node 24 (16 s)
    coarse = nodes[::2]  # 25 nodes over 12 candidates: every second node first
    # 12 would win the coarse grid but does not converge: 14 (objective 1) leads, its neighbours 13 and 15 follow
    tried, best = _search_order(limited, 13, failing=(12,))
    assert tried == [*coarse, 13, 15] and best.start == 13
    tried, best = _search_order(limited, 23)  # near the end: 22 and 24 tie, the first wins; 21 and 23 follow
    assert tried == [*coarse, 21, 23] and best.start == 23
    tried, best = _search_order(limited, 1)  # at the start: 0 and 2 tie, the first wins; only 1 follows
    assert tried == [*coarse, 1] and best.start == 1
    # a 10 s limit leaves 16 start nodes, fewer than two per candidate: every one is tried, in order
    wide = build_problem(with_overrides(problem.case, max_flip_time=10.0))
    tried, best = _search_order(wide, 7)
    assert tried == start_nodes(wide) == list(range(16)) and best.start == 7
    failed, _ = _search_order(limited, 13, failing=nodes)
    assert search(lambda start: type("R", (), {"objective": 0.0, "converged": False}), limited)[0] is None
    assert failed == coarse  # nothing converged: no neighbours to refine around


@pytest.fixture(scope="module")
def limited_solve(tmp_path_factory):
    """``flipnlp solve --max-flip-time 4`` on the K = 30 case file: its solution file, and the case file."""
    tmp = tmp_path_factory.mktemp("flip")
    case = small_case_file(tmp)
    args = ["solve", "--case", str(case), "--no-adam", "--no-plots", "--no-compile"]
    result = run_cli(*args, "--max-flip-time", "4", "--out", str(tmp / "run"))
    assert result.returncode == 0, result.stderr
    assert "flip time [s]" in result.stdout
    return json.loads((tmp / "run" / "solution_ipopt.json").read_text()), case


def test_solve_max_flip_time_holds_the_limit_on_the_verified_flip_and_costs_fuel(tmp_path, limited_solve):
    data, case = limited_solve
    assert data["success"] and data["case"]["flip"] == {"max_time_s": 4.0, "pitch_band_deg": 5.0, "enforce": True}
    # Δt = 2/3 s: the limit allows 6 intervals, and the optimum uses them all (a shorter flip costs fuel): the
    # continuous flip, measured on the dense path, leaves the start band just after its last bounded node and
    # arrives at the window's end (3.988 s measured); a window one interval shorter gives 3.33 s, one longer 4.67 s
    assert 3.9 < data["verification"]["flip_time_s"] <= 4.0 + 1e-9
    args = ["solve", "--case", str(case), "--no-adam", "--no-plots", "--no-compile"]
    free = run_cli(*args, "--out", str(tmp_path / "f"))
    unlimited = json.loads((tmp_path / "f" / "solution_ipopt.json").read_text())["verification"]
    assert free.returncode == 0 and unlimited["flip_time_s"] > 4.0
    # the limited optimum costs more (49 kg measured; 10 kg: far above Ipopt's tolerance, far below the cost)
    assert data["verification"]["fuel_kg"] >= unlimited["fuel_kg"] + 10.0


def test_pareto_fronts_are_verified_and_a_tighter_flip_costs_fuel(tmp_path, limited_solve):
    case = str(small_case_file(tmp_path))
    result = run_cli("pareto", "--case", case, "--no-compile", "--flip-times", "6", "--final-times", "25",
                     "--out", str(tmp_path / "p"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    front = json.loads((tmp_path / "p" / "pareto.json").read_text())
    fuel = [p["fuel_kg"] for p in front["flip"]]
    assert [p["limit_s"] for p in front["flip"]] == [None, 6.0]
    assert all(p["verified"] for p in front["flip"])
    assert all(p["nodes"] == 30 and p["refinement_passes"] == 0 for p in front["flip"])  # no --refine
    assert all(p["flip_time_s"] <= (p["limit_s"] or math.inf) for p in front["flip"])
    # the window holds the dense flip within one interval (2/3 s) below the limit: 5.50 s measured at 6 s
    assert front["flip"][0]["flip_time_s"] > 6.0 and 6.0 - 2 / 3 < front["flip"][1]["flip_time_s"] <= 6.0 + 1e-9
    # the limit as a phase (hold, flip, arrival, land) holds it in continuous time, closer to the limit, and
    # costs no more fuel than the window (2 kg: Ipopt's tolerance on this scale)
    phase = front["flip"][1]["phase"]
    assert phase["verified"] and front["flip"][1]["flip_time_s"] < phase["flip_time_s"] <= 6.0 + 1e-9
    assert phase["fuel_kg"] <= front["flip"][1]["fuel_kg"] + 2.0 and len(phase["phase_durations_s"]) == 4
    assert "phase" not in front["flip"][0]  # nothing to limit
    # a tighter flip costs more: unlimited (9.3 s) < 6 s < 4 s (the solve command's), each by far more than
    # Ipopt's tolerance (measured 12 kg and 49 kg above the unlimited optimum; 2 kg each)
    assert fuel[0] + 2.0 <= fuel[1] <= limited_solve[0]["verification"]["fuel_kg"] - 2.0
    late, free = front["final_time"], front["free_time_optimum"]
    assert [p["final_time_s"] for p in late] == [25.0] and late[0]["verified"] and free["verified"]
    assert free["fuel_kg"] <= min(fuel[0], late[0]["fuel_kg"]) + 0.5  # the least fuel over every t_f (kg: tolerance)
    assert (tmp_path / "p" / "pareto.png").stat().st_size > 1000
