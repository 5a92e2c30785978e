"""The CLI as a user meets it, run as a subprocess (after pyhf's test_scripts)."""

import json
import math

import pytest

from flipnlp import load_trajectory
from flipnlp.solvers.nlp import CONVERGED_STATUSES

from helpers import case1_table, run_cli, write_case


def _set(table, dotted, value):
    *parents, key = dotted.split(".")
    for p in parents:
        table = table[p]
    table[key] = value


def _delete(table, dotted):
    *parents, key = dotted.split(".")
    for p in parents:
        table = table[p]
    del table[key]


def test_main_job_writes_a_verified_solution(tmp_path):
    out = tmp_path / "run"
    result = run_cli("solve", "--case", "1", "--cd", "1.0", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "verified landing" in result.stdout and "Solve_Succeeded" in result.stdout
    data = json.loads((out / "solution_ipopt.json").read_text())
    K = data["case"]["time"]["nodes"]
    assert K == 90
    for key in ("t", "x", "y", "theta", "vx", "vy", "omega", "mass", "gimbal"):
        assert len(data[key]) == K + 1, key
    for key in ("thrust", "gimbal_cmd"):
        assert len(data[key]) == K, key
    assert data["success"] is True and data["status"] == "Solve_Succeeded"
    assert data["case"]["aero"]["drag_coefficient"] == 1.0
    assert data["t"][-1] == pytest.approx(data["case"]["time"]["final_time_s"])
    assert data["x"][-1] == pytest.approx(-360.0, abs=1e-3) and data["y"][-1] == pytest.approx(-1200.0, abs=1e-3)
    assert min(data["thrust"]) >= 0.25 * 2.3e6 * (1 - 1e-6) and max(data["thrust"]) <= 2.3e6 * (1 + 1e-6)
    assert max(abs(g) for g in data["gimbal_cmd"]) <= math.radians(10) * (1 + 1e-6)
    v = data["verification"]
    assert v["passed"] and v["position_error_m"] < 0.5 and v["velocity_error_mps"] < 0.05
    assert data["iterations"] > 0 and data["solve_time_s"] > 0 and data["objective"] > 0
    assert data["build"]["evaluation"] == "compiled C" and data["build"]["cache"] in ("hit", "miss")
    assert data["build"]["build_time_s"] >= data["build"]["compile_time_s"] >= 0
    back = load_trajectory(out / "solution_ipopt.json")
    assert back["states"].shape == (8, K + 1) and back["controls"].shape == (2, K)
    assert v["fuel_kg"] == pytest.approx(8573.8, abs=0.5)  # docs/results.md; tolerance as in test_nlp.py
    adam = json.loads((out / "solution_adam.json").read_text())
    assert adam["method"] == "adam (casadi gradient)" and adam["status"] == "completed"
    assert adam["iterations"] == 5000 and len(adam["t"]) == K + 1 and len(adam["thrust"]) == K
    assert adam["history"]["best_iteration"] > 4000  # the loss still falls at the end of the schedule
    assert adam["objective"] > data["objective"]  # soft penalties and no KKT point: never below the optimum
    report = json.loads((out / "report.json").read_text())
    assert report["reference"] == "ipopt (warm)" and report["transcription"] == "multiple-shooting"
    assert set(report["solutions"]) == {"adam", "ipopt (warm)", "ipopt (cold)"}
    rows = report["solutions"]
    assert rows["ipopt (warm)"]["fuel_kg"] == v["fuel_kg"]  # the reference is the file's solution
    assert rows["adam"]["fuel_kg"] == adam["verification"]["fuel_kg"] and rows["adam"]["iterations"] == 5000
    assert rows["ipopt (cold)"]["fuel_kg"] == pytest.approx(v["fuel_kg"], abs=0.5)  # warm and cold: one optimum
    assert rows["ipopt (warm)"]["throttle_mae_pct"] == 0.0 and rows["adam"]["throttle_mae_pct"] > 1.0
    assert f"{rows['adam']['fuel_kg']:.2f}" in result.stdout  # the printed table shows the file's numbers


def test_python_m_help_teaches():
    result = run_cli("solve", "--help")
    assert result.returncode == 0
    for flag in ("--case", "--cd", "--transcription", "--nodes", "--free-time", "--out", "--verbose"):
        assert flag in result.stdout
    assert "flipnlp solve --case 1 --cd 1.0" in result.stdout


BAD_CASES = [
    ("missing key", lambda t: _delete(t, "vehicle.mass_dry_kg"), "vehicle.mass_dry_kg: missing key"),
    ("unknown key", lambda t: _set(t, "vehicle.mass_drz_kg", 1.0), "vehicle.mass_drz_kg: unknown key"),
    ("unknown section", lambda t: _set(t, "extra", {"a": 1}), "extra: unknown key"),
    ("nan", lambda t: _set(t, "vehicle.isp_s", float("nan")), "vehicle.isp_s: must be finite"),
    ("inf", lambda t: _set(t, "vehicle.thrust_max_n", float("inf")), "vehicle.thrust_max_n: must be finite"),
    ("wrong type", lambda t: _set(t, "vehicle.isp_s", "350"), "vehicle.isp_s: expected a number"),
    ("bad pair", lambda t: _set(t, "initial.velocity_mps", [1.0]), "initial.velocity_mps: expected a list of 2"),
    ("mass <= 0", lambda t: _set(t, "vehicle.mass_wet_kg", 0.0), "vehicle.mass_wet_kg: must be > 0"),
    ("dry > wet", lambda t: _set(t, "vehicle.mass_dry_kg", 140000.0), "vehicle.mass_dry_kg: must be below"),
    (
        "throttle min > max",
        lambda t: _set(t, "vehicle.throttle_min", 0.9) or _set(t, "vehicle.throttle_max", 0.5),
        "vehicle.throttle_min: must not exceed",
    ),
    ("t_f <= 0", lambda t: _set(t, "time.final_time_s", -1.0), "time.final_time_s: must be > 0"),
    ("K < 2", lambda t: _set(t, "time.nodes", 1), "time.nodes: must be >= 2"),
    ("K not integer", lambda t: _set(t, "time.nodes", 2.5), "time.nodes: expected an integer"),
    ("gimbal <= 0", lambda t: _set(t, "vehicle.gimbal_max_deg", 0.0), "vehicle.gimbal_max_deg: must be > 0"),
    ("aero model", lambda t: _set(t, "aero.model", "magic"), "aero.model: expected one of"),
    ("C_D <= 0", lambda t: _set(t, "aero.drag_coefficient", -0.5), "aero.drag_coefficient: must be > 0"),
]


@pytest.mark.parametrize(("label", "edit", "message"), BAD_CASES, ids=[b[0] for b in BAD_CASES])
def test_bad_case_file_is_refused_in_one_line(tmp_path, label, edit, message):
    table = case1_table()
    edit(table)
    out = tmp_path / "run"
    result = run_cli("solve", "--case", str(write_case(tmp_path, table)), "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--cd", "-1"], "--cd: must be > 0"),
        (["--cd", "nan"], "--cd: must be finite"),
        (["--cd", "abc"], "argument --cd"),
        (["--nodes", "1"], "--nodes: must be >= 2"),
        (["--transcription", "euler"], "argument --transcription"),
        (["--case", "does-not-exist.toml"], "does-not-exist.toml"),
        (["--case", "4"], "--case: 4 is not a shipped case: use 1, 2 or 3, or a TOML path"),
        (["--methods", "adam,lbfgs"], "unknown method 'lbfgs' (choose from adam, ipopt, ptr)"),
        (["--methods", "ipopt,ptr,ptr"], "a method named twice in 'ipopt,ptr,ptr'"),
        (["--methods", "adam,ptr"], "must include ipopt (the optimum the others are compared with)"),
        (["--methods", "ipopt,ptr", "--max-flip-time", "3"], "--methods: ptr does not search the flip window"),
        (["--methods", "ipopt,ptr", "--ptr-start", "warm"], "--ptr-start: warm needs Adam's solution"),
    ],
)
def test_bad_arguments_are_refused_in_one_line(tmp_path, args, message):
    out = tmp_path / "run"
    result = run_cli("solve", *args, "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not out.exists()


def test_truncated_and_empty_files_are_refused(tmp_path):
    for name, text in (("empty.toml", ""), ("cut.toml", 'name = "x"\n[vehicle\n')):
        path = tmp_path / name
        path.write_text(text)
        result = run_cli("solve", "--case", str(path), "--out", str(tmp_path / "run"))
        assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_infeasible_target_exits_1_and_file_says_not_successful(tmp_path):
    table = case1_table()
    _set(table, "time.final_time_s", 4.0)  # 1200 m down in 4 s and stop: impossible
    _set(table, "time.final_time_min_s", 4.0)
    out = tmp_path / "run"
    result = run_cli("solve", "--no-adam", "--case", str(write_case(tmp_path, table)), "--out", str(out))
    assert result.returncode == 1
    data = json.loads((out / "solution_ipopt.json").read_text())
    # Ipopt may end this in Infeasible_Problem_Detected or in a restoration failure, depending on the build:
    # what matters is that no converged status is claimed and the file says so.
    assert data["status"] not in CONVERGED_STATUSES and data["converged"] is False
    assert f"Ipopt status {data['status']}" in result.stderr
    assert data["success"] is False and data["verification"]["passed"] is False
    assert data["verification"]["position_error_m"] > 0.5 or data["verification"]["velocity_error_mps"] > 0.05


def test_non_string_aero_model_is_refused(tmp_path):
    table = case1_table()
    table["aero"]["model"] = []  # found by the property-based test
    result = run_cli("solve", "--case", str(write_case(tmp_path, table)), "--out", str(tmp_path / "run"))
    assert result.returncode == 2 and "aero.model: expected one of" in result.stderr


def test_a_table_piped_to_a_file_keeps_every_digit(capsys):
    from rich.table import Table

    from flipnlp.report import print_table

    table = Table(title="nine wide columns")
    values = [f"{k}.0123456789/{k}.9876543210" for k in range(9)]  # 23 characters each: 200+ columns in all
    for k in range(9):
        table.add_column(f"column {k} p50/p95 [s]", justify="right")
    table.add_row(*values)
    print_table(table)  # pytest's capture is not a terminal
    out = capsys.readouterr().out
    assert all(v in out for v in values) and "…" not in out


@pytest.mark.parametrize(
    ("args", "library", "shown"),
    [
        (["closed-loop", "--methods", "lqr,pid"], "`methods`: expected some of", "--methods: expected some of"),
        (["sweep", "--dispersions", "0"], "`dispersions`: must be >= 1", "--dispersions: must be >= 1"),
        (["sweep", "--cd", "-1"], "`drag_coefficient`: must be > 0", "--cd: must be > 0"),
        (["closed-loop", "--set", "x"], "`settings`: expected SECTION.KEY=VALUE", "--set: expected SECTION.KEY"),
    ],
)
def test_the_library_names_parameters_and_the_cli_shows_them_as_flags(tmp_path, args, library, shown):
    from flipnlp import InputError, load_case
    from flipnlp.case import with_settings
    from flipnlp.studies.closed_loop.study import draw_runs
    from flipnlp.studies.sweep import draw_samples

    calls = {
        "`methods`": lambda: draw_runs(load_case(1), 1, 0, methods=("lqr", "pid")),
        "`dispersions`": lambda: draw_samples(load_case(1), "1", [None], 0, 0),
        "`drag_coefficient`": lambda: draw_samples(load_case(1), "1", [-1.0], 2, 0),
        "`settings`": lambda: with_settings(load_case(1), ["x"]),
    }
    with pytest.raises(InputError, match=library):  # the library's words: its parameter, never a flag
        calls[library.split(":")[0]]()
    result = run_cli(*args, "--out", str(tmp_path / "x"))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith(f"flipnlp: error: {shown}") and "`" not in lines[0], lines[0]
