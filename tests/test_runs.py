"""Run directories never mix runs; bad --out fails before any work; readers refuse broken files in one line."""

import dataclasses
import json
import time

import pytest

from flipnlp import FlipNlp, InputError
from flipnlp.solvers.adam import run_adam
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.studies.batch import read_rows
from flipnlp.verification import verify

from helpers import run_cli, run_python

FAST = ("--no-plots", "--no-progress")


def _one_line_error(result, *fragments):
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and all(f in lines[0] for f in fragments), result.stderr
    assert "Traceback" not in result.stderr


def test_a_run_directory_holds_one_run(tmp_path):
    out = tmp_path / "Z"
    first = run_cli("solve", "--adam-iterations", "200", *FAST, "--out", str(out))
    assert first.returncode in (0, 1), first.stderr
    manifest = json.loads((out / "run.json").read_text())
    assert set(manifest["files"]) == {"solution_ipopt.json", "solution_adam.json", "report.json"}
    assert manifest["command"][1:] == ["solve", "--adam-iterations", "200", *FAST, "--out", str(out)]
    assert len(manifest["case_sha256"]) == 64 and manifest["versions"]["casadi"]
    (out / "notes.txt").write_text("mine")
    other = run_cli("solve", "--no-adam", "--free-time", *FAST, "--out", str(out))
    _one_line_error(other, "--out", "holds another run", "--overwrite")
    assert json.loads((out / "run.json").read_text()) == manifest  # untouched
    again = run_cli("solve", "--adam-iterations", "200", *FAST, "--out", str(out))  # the same command: replaced
    assert again.returncode == first.returncode, again.stderr
    replaced = run_cli("solve", "--no-adam", "--free-time", "--overwrite", *FAST, "--out", str(out))
    assert replaced.returncode == 0, replaced.stderr
    assert not (out / "solution_adam.json").exists()  # the old run's Adam file is gone ...
    assert (out / "notes.txt").read_text() == "mine"  # ... and nothing that was not the run's
    report = json.loads((out / "report.json").read_text())
    assert set(report["solutions"]) == {"ipopt (cold)"} and report["free_time"] is True
    plotted = run_cli("plot", str(out))
    assert plotted.returncode == 0, plotted.stderr
    assert "controls.svg" in json.loads((out / "run.json").read_text())["files"]


def test_default_directories_encode_the_settings(tmp_path):
    result = run_cli("solve", "--no-adam", "--free-time", "--nodes", "90", *FAST, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "runs" / "case1-cd1-shooting-K90-free-noadam" / "run.json").is_file()


def test_a_warm_started_ptr_run_names_its_start_and_its_file():
    from flipnlp.case import load_case
    from flipnlp.cli.main import build_parser
    from flipnlp.cli.solve import default_out_dir

    args = build_parser().parse_args(
        ["solve", "--methods", "ipopt,ptr", "--ptr-start", "warm", "--warm-start", "ws.json"]
    )
    assert default_out_dir(load_case("1"), args).name == "case1-cd1-shooting-K90-ptr-warm-from-ws"


def test_bad_out_is_refused_before_any_work(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    t0 = time.perf_counter()
    result = run_cli("solve", "--out", str(afile), "--no-progress")  # 5000 Adam iterations would follow
    _one_line_error(result, "--out", "is a file")
    assert result.stdout == "" and time.perf_counter() - t0 < 30  # nothing solved, nothing printed
    warm = run_cli("warmstart", "--out", str(tmp_path), "--no-progress")
    _one_line_error(warm, "--out", "is a directory")


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ('{"t": [0, 1], "x": [0', "invalid JSON"),
        ('{"t": [0, 1, 2]}', "missing key 'x'"),
        ("42", "missing key 't'"),
        ('{"t": [0, 1, 2], "x": ["a"]}', "'x' must be a list of numbers"),
    ],
)
def test_plot_refuses_broken_solution_files_in_one_line(tmp_path, content, fragment):
    (tmp_path / "solution_ipopt.json").write_text(content)
    _one_line_error(run_cli("plot", str(tmp_path)), "solution_ipopt.json", fragment)


def test_sweep_resume_refuses_another_sweep_and_survives_foreign_lines(tmp_path):
    out = tmp_path / "sweep"
    args = ("sweep", "--cd", "1.0", "--adam-iterations", "20", "--dispersions", "1", "--workers", "1", "--no-progress")
    first = run_cli(*args, "--seed", "1", "--out", str(out))
    assert first.returncode == 0, first.stderr
    _one_line_error(run_cli(*args, "--seed", "2", "--resume", "--out", str(out)), "--resume", "another sweep")
    with open(out / "rows.jsonl", "a") as fh:
        fh.write("42\n")  # valid JSON, not a row
    assert [r["id"] for r in read_rows(out / "rows.jsonl")] == ["cd1-0000"]
    resumed = run_cli(*args, "--seed", "1", "--resume", "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr


def test_version_help_defaults_and_one_message_prefix():
    version = run_cli("--version")
    assert version.returncode == 0 and version.stdout.startswith("flipnlp ")
    helped = run_cli("train-surrogate", "--help")
    assert "(default: 3000)" in helped.stdout and "(default: 12 12)" in helped.stdout
    assert "(default: 1)" in run_cli("solve", "--help").stdout  # --case
    for args in (("solve", "--cd", "abc"), ("solve", "--cd", "-1"), ("sweep", "--dispersions", "0", "--out", "x")):
        result = run_cli(*args)
        assert result.returncode == 2 and result.stderr.startswith("flipnlp: error"), result.stderr


def test_the_cli_starts_without_heavy_imports():
    code = "import sys, flipnlp.cli.main; flipnlp.cli.main.build_parser(); "
    code += "print([m for m in ('torch', 'scipy', 'matplotlib') if m in sys.modules])"
    assert run_python(code).stdout.strip() == "[]"  # so --help answers at once (0.26 s measured)


def test_library_validates_adam_settings_and_the_cli_names_the_flag(problem1):
    with pytest.raises(InputError, match=r"`lr_max`: must be a positive number"):
        AdamSettings.from_case(problem1, lr_max=-1.0)
    with pytest.raises(InputError, match=r"`grad`: expected one of"):
        AdamSettings.from_case(problem1, grad="finite-differences")
    _one_line_error(run_cli("solve", "--lr-max", "nan", "--out", "unused"), "--lr-max: must be a positive number")


def test_solvers_and_verdict_need_no_case(problem1):
    # the non-dimensional Problem is the boundary: nothing below it reads the case file's tables
    blind = dataclasses.replace(problem1, case=None)
    result = FlipNlp(blind).solve()
    assert result.converged and verify(blind, result.controls, result.final_time, result.states).passed
    settings = AdamSettings(
        iterations=5, lr_max=1e-3, lr_min=1e-5, betas=(0.9, 0.999), terminal_weight=1e-2, path_weight=1e-2
    )
    assert run_adam(blind, settings).iterations == 5


def test_runs_sweeps_and_closed_loop_studies_share_one_manifest_writer(tmp_path, case1):
    from flipnlp.io.run_dir import write_manifest
    from flipnlp.studies.batch import Batch, open_batch

    provenance = {"flipnlp", "git_commit", "command", "created_utc", "platform", "versions"}
    open_batch(tmp_path / "b", "sweep.json", "abc", 3, "sweep", "its seed", Batch(command=["flipnlp", "sweep"]))
    batch = json.loads((tmp_path / "b" / "sweep.json").read_text())
    assert provenance <= set(batch) and batch["command"] == ["flipnlp", "sweep"]
    assert (batch["sha256"], batch["jobs"]) == ("abc", 3)  # what a resume checks
    run = json.loads(write_manifest(tmp_path / "r", case1, [tmp_path / "r" / "x.json"], None).read_text())
    assert provenance <= set(run) and run["command"] is None and run["files"] == ["x.json"]  # no command given
    assert batch["versions"] == run["versions"] and set(run["versions"]) >= {"python", "casadi", "numpy", "torch"}
