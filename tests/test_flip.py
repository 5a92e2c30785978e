"""The fuel cost of a fast flip: a hard flip-time limit through the CLI, and the Pareto fronts."""

import json
import math

from helpers import case1_table, run_cli, write_case


def small_case_file(tmp_path):
    table = case1_table()
    table["time"].update(nodes=30, rk4_substeps=6)  # coarse and fast, still verifying
    return write_case(tmp_path, table)


def test_solve_with_a_flip_limit_and_the_pareto_front(tmp_path):
    case = str(small_case_file(tmp_path))
    out = tmp_path / "run"
    result = run_cli("solve", "--case", case, "--no-adam", "--no-plots", "--no-progress", "--no-compile",
                     "--max-flip-time", "4", "--out", str(out))  # fmt: skip
    assert result.returncode == 0, result.stderr
    solution = json.loads((out / "solution_ipopt.json").read_text())
    assert solution["success"] and solution["verification"]["flip_time_s"] <= 4.0
    assert len(solution["active_bounds"]["throttle_max"]) == 30  # the active set from the multipliers
    refused = run_cli("solve", "--case", case, "--no-adam", "--free-time", "--max-flip-time", "4")
    assert refused.returncode == 2 and "--max-flip-time: needs a fixed t_f" in refused.stderr
    result = run_cli("pareto", "--case", case, "--no-compile", "--flip-times", "6,4", "--final-times", "20,25",
                     "--out", str(tmp_path / "p"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    front = json.loads((tmp_path / "p" / "pareto.json").read_text())
    fuel = [p["fuel_kg"] for p in front["flip"]]
    assert [p["limit_s"] for p in front["flip"]] == [None, 6.0, 4.0]
    assert all(p["verified"] for p in front["flip"]) and fuel[0] <= fuel[1] + 0.5 <= fuel[2] + 1.0  # kg: tolerance
    assert all(p["flip_time_s"] <= (p["limit_s"] or math.inf) for p in front["flip"])
    assert front["free_time_optimum"]["verified"] and (tmp_path / "p" / "pareto.png").stat().st_size > 1000
