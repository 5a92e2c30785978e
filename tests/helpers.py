"""Helpers for the tests: coarse problems, case-file editing and running the CLI."""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
import tomllib
from pathlib import Path

import tomli_w

from flipnlp import build_problem, load_case, with_overrides

ROOT = Path(__file__).resolve().parent.parent
CASE1 = ROOT / "cases" / "case1.toml"


def small_problem(cd: float = 1.0, nodes: int = 30, substeps: int = 6):
    """Case 1 on a coarse grid (K = 30, six RK4 substeps keep h near 0.11 s), for fast tests."""
    case = with_overrides(load_case(1), drag_coefficient=cd, nodes=nodes)
    case = dataclasses.replace(case, time=dataclasses.replace(case.time, rk4_substeps=substeps))
    return build_problem(case)


def shape_free(problem):
    """``problem`` with the aerodynamics' crossflow blend and axial ratio as solver parameters."""
    return dataclasses.replace(problem, params=dataclasses.replace(problem.params, aero_shape_free=True))


REFINED_GRID = (0.1, 0.25, 0.1, 0.3, 0.15, 0.1)
"""Shares of t_f of a K = 6 grid as refinement makes them: short intervals beside long ones."""


def block_and_generic(case_number: int, free_time: bool, name: str, option: str, grid=None, **changes) -> tuple:
    """A K = 6 NLP of the case (on ``grid``, shares of t_f; default uniform; case 3: two phases of 3 intervals;
    ``changes`` to the problem's fields), its block-assembled ``option`` function and CasADi's generic ``name``
    one: ``(problem, nlp, blocks, generic)``."""
    import casadi as ca
    import numpy as np

    from flipnlp import FlipNlp

    case = load_case(case_number)
    if case.phase:  # two phases of 3 intervals each, the second's I_sp 10 % higher (its own exhaust velocity)
        phases = tuple(
            dataclasses.replace(ph, intervals=3, isp_s=ph.isp_s * (1 + 0.1 * i)) for i, ph in enumerate(case.phase)
        )
        case = dataclasses.replace(case, phase=phases, time=dataclasses.replace(case.time, nodes=6))
    else:
        case = with_overrides(case, nodes=6)
    problem = build_problem(case)
    if grid is not None:
        problem = dataclasses.replace(problem, grid=np.array(grid))
    problem = dataclasses.replace(problem, **changes)
    nlp = FlipNlp(problem, free_time=free_time)
    options = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}}
    generic = ca.nlpsol("generic", "ipopt", nlp._nlp, options).get_function(name)
    return problem, nlp, nlp._derivatives[option], generic


def case1_table() -> dict:
    return copy.deepcopy(tomllib.loads(CASE1.read_text()))


def case3_table(intervals: int = 6) -> dict:
    """Case 3 with ``intervals`` per phase (fewer RK4 substeps for speed)."""
    table = copy.deepcopy(tomllib.loads((ROOT / "cases" / "case3.toml").read_text()))
    for phase in table["phase"]:
        phase["intervals"] = intervals
    table["time"].update(nodes=2 * intervals, rk4_substeps=4)
    return table


def write_case(tmp_path: Path, table: dict, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_bytes(tomli_w.dumps(table).encode())
    return path


def small_case_file(tmp_path: Path) -> Path:
    """Case 1 as a file with the closed-loop tests' small settings: K = 30 with six RK4 substeps, a re-plan
    every second, the last 1.5 s flown out, and the re-planning alone: plans end on the pad, no terminal
    descent (nor its handover below the gate), no tracking feedback, perfect navigation and the planner's
    physics in the truth (the ``perfect-navigation`` and ``planner-truth`` ablations; the tests of each switch
    its part on, as ``test_descent.py`` and ``test_tracking.py`` do theirs; the one definition of
    ``conftest.small_case``)."""
    from flipnlp.studies.closed_loop.ablations import GUIDANCE_MODEL_KEYS, NAVIGATION_KEYS, TRUTH_PHYSICS_KEYS

    table = case1_table()
    table["time"].update(nodes=30, rk4_substeps=6)
    table["guidance"].update(
        replan_every_s=1.0,
        flyout_s=1.5,
        gate_height_m=0.0,
        descent_hold_s=0.0,
        tracking="off",
        handover_below_gate=False,
    )
    table["disturbance"].update(dict.fromkeys(NAVIGATION_KEYS, 0.0))
    table["truth"].update(dict.fromkeys(TRUTH_PHYSICS_KEYS, 0.0))
    table["guidance"].update(dict.fromkeys(GUIDANCE_MODEL_KEYS, 0.0))
    return write_case(tmp_path, table)


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m flipnlp`` as a subprocess and capture its output (``env``: the whole environment)."""
    return subprocess.run(
        [sys.executable, "-m", "flipnlp", *args], capture_output=True, text=True, cwd=cwd, env=env, timeout=600
    )


def run_python(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run a Python snippet in a fresh interpreter (a second process, as a user or a sweep worker would)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
