"""The tools a user reaches for: case show, export (CSV, .mat), compare."""

import csv
import json

import numpy as np
import pytest
from scipy.io import loadmat

from flipnlp import build_problem, load_case, load_trajectory
from flipnlp.model.backends import numpy_ops
from flipnlp.model.dynamics import dynamics

from helpers import run_cli


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("runs")
    runs = []
    for cd in ("1.0", "1.5"):
        out = base / f"cd{cd}"
        result = run_cli("solve", "--cd", cd, "--no-adam", "--no-plots", "--out", str(out))
        assert result.returncode == 0, result.stderr
        runs.append(out)
    return runs


def test_case_show_prints_a_case_file_that_loads_back(tmp_path):
    for case, extra, check in (("1", ["--cd", "1.5", "--nodes", "45"], "drag"), ("2", [], "weights")):
        shown = run_cli("case", "show", "--case", case, *extra)
        assert shown.returncode == 0, shown.stderr
        path = tmp_path / f"case{case}.toml"
        path.write_text(shown.stdout)
        again, original = load_case(path), load_case(case)
        if check == "drag":
            assert again.aero.drag_coefficient == 1.5 and again.time.nodes == 45
            assert again.vehicle == original.vehicle and again.target == original.target
        else:  # the surrogate's weights are found from the new place too: the same dynamics, to every digit
            moved, shipped = build_problem(again), build_problem(original)
            u = np.array([0.6, 0.05])
            np.testing.assert_array_equal(
                dynamics(moved.x0, u, moved.params, numpy_ops), dynamics(shipped.x0, u, shipped.params, numpy_ops)
            )


def test_export_csv_and_mat_hold_the_solution(two_runs):
    run = two_runs[0]
    assert run_cli("export", str(run)).returncode == 0
    assert run_cli("export", str(run), "--format", "mat").returncode == 0
    original = load_trajectory(run / "solution_ipopt.json")
    with open(run / "solution_ipopt.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][:3] == ["t [s]", "x [m]", "y [m]"] and rows[0][-2:] == ["thrust [N]", "gimbal_cmd [rad]"]
    body = rows[1:]
    assert len(body) == original["t"].size and body[-1][-2:] == ["", ""]  # no control acts after t_f
    np.testing.assert_array_equal([float(r[0]) for r in body], original["t"])  # repr(): every digit kept
    np.testing.assert_array_equal([float(r[2]) for r in body], original["states"][1])
    np.testing.assert_array_equal([float(r[-2]) for r in body[:-1]], original["controls"][0])
    mat = loadmat(run / "solution_ipopt.mat")
    np.testing.assert_array_equal(mat["vy"].ravel(), original["states"][4])
    np.testing.assert_array_equal(mat["gimbal_cmd"].ravel(), original["controls"][1])
    files = json.loads((run / "run.json").read_text())["files"]
    assert "solution_ipopt.csv" in files and "solution_ipopt.mat" in files


def test_compare_tabulates_and_overlays_runs(two_runs, tmp_path):
    figure = tmp_path / "compare.png"
    result = run_cli("compare", *map(str, two_runs), "--out", str(figure))
    assert result.returncode == 0, result.stderr
    fuel = [json.loads((r / "solution_ipopt.json").read_text())["verification"]["fuel_kg"] for r in two_runs]
    assert f"{fuel[0]:.1f}" in result.stdout and f"{fuel[1]:.1f}" in result.stdout
    assert f"{100 * (fuel[1] / fuel[0] - 1):+.3f}" in result.stdout  # the difference to the first run
    assert figure.stat().st_size > 10_000
    bad = run_cli("compare", str(two_runs[0]), str(tmp_path))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_animate_writes_a_gif_with_one_frame_per_node(two_runs, tmp_path):
    from PIL import Image

    out = tmp_path / "flip.gif"
    result = run_cli("animate", str(two_runs[0]), "--out", str(out), "--fps", "20")
    assert result.returncode == 0, result.stderr
    nodes = len(json.loads((two_runs[0] / "solution_ipopt.json").read_text())["t"])
    with Image.open(out) as gif:
        assert gif.n_frames == nodes
    bad = run_cli("animate", str(two_runs[0]), "--out", str(tmp_path / "flip.avi"))
    assert bad.returncode == 2 and "--out" in bad.stderr
