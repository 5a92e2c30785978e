"""The package as a user installs it: a built wheel, run from another directory, finds its cases and weights."""

import json
import os
import subprocess
import sys

from helpers import ROOT, run_python


def _pip(*args: str) -> None:
    done = subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr


def test_wheel_carries_the_cases_and_the_surrogate(tmp_path):
    wheels, site = tmp_path / "wheels", tmp_path / "site"
    _pip("wheel", "-q", "--no-deps", "-w", str(wheels), str(ROOT))
    (wheel,) = wheels.glob("flipnlp-*.whl")
    # Installed without dependencies into a fresh directory that shadows the editable install: the test's
    # interpreter already has casadi, torch & co., so only flipnlp's own files come from the wheel.
    _pip("install", "-q", "--no-deps", "--target", str(site), str(wheel))
    env = dict(os.environ, PYTHONPATH=str(site))
    where = subprocess.run(
        [
            sys.executable,
            "-c",
            "import flipnlp.case as c, flipnlp.model.surrogate as s; print(c.CASES_DIR, s.SURROGATE_DIR)",
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    cases_dir, surrogate_dir = where.stdout.split()
    assert cases_dir.startswith(str(site)) and surrogate_dir.startswith(str(site))  # not the repository's
    for case, extra in (("1", []), ("2", ["--no-compile"])):
        out = tmp_path / f"run{case}"
        cmd = [sys.executable, "-m", "flipnlp", "solve", "--case", case, "--no-adam", "--no-plots", *extra]
        result = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True, env=env, cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        data = json.loads((out / "solution_ipopt.json").read_text())
        assert data["success"] is True and data["case"]["name"] == f"case{case}"


def test_the_readmes_python_example_runs():
    """The README's Python block, as a user would paste it (a fresh interpreter; the session's code cache)."""
    import re

    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert len(blocks) == 1
    code = blocks[0] + "\nassert solution.success and result.converged and check.reference.success\n"
    result = run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("True "), result.stdout  # its print: success, fuel, position error
