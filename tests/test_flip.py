"""The fuel cost of a fast flip: a hard flip-time limit from the command line, and the Pareto fronts.

The limited NLP itself (the limit holds in the verified flip and costs fuel) is tested in test_nlp.py;
a flip-limited solve searches its start node over some 15 NLPs (20 s at K = 30), so this file runs one, in the front.
"""

import json
import math

import pytest

from flipnlp import build_problem, load_case
from flipnlp.case import with_overrides

from helpers import case1_table, run_cli, write_case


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


def test_pareto_fronts_are_verified_and_a_tighter_flip_costs_fuel(tmp_path):
    case = str(small_case_file(tmp_path))
    result = run_cli("pareto", "--case", case, "--no-compile", "--flip-times", "4", "--final-times", "25",
                     "--out", str(tmp_path / "p"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    front = json.loads((tmp_path / "p" / "pareto.json").read_text())
    fuel = [p["fuel_kg"] for p in front["flip"]]
    assert [p["limit_s"] for p in front["flip"]] == [None, 4.0]
    # the unconstrained optimum flips in 9.3 s; limited to 4 s it cost 49 kg more here (10 kg: far above Ipopt's
    # tolerance, far below the measured cost)
    assert all(p["verified"] for p in front["flip"]) and fuel[0] + 10.0 <= fuel[1]
    assert all(p["flip_time_s"] <= (p["limit_s"] or math.inf) for p in front["flip"])
    assert front["flip"][0]["flip_time_s"] > 4.0
    late, free = front["final_time"], front["free_time_optimum"]
    assert [p["final_time_s"] for p in late] == [25.0] and late[0]["verified"] and free["verified"]
    assert free["fuel_kg"] <= min(fuel[0], late[0]["fuel_kg"]) + 0.5  # the least fuel over every t_f (kg: tolerance)
    assert (tmp_path / "p" / "pareto.png").stat().st_size > 1000
