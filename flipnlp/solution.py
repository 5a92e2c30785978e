"""Solutions in SI units and their JSON file format (see ``docs/solution-format.md``)."""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flipnlp.model import STATE_NAMES
from flipnlp.problem import Problem
from flipnlp.verify import Verification, verify

UNITS = {
    "t": "s",
    "x": "m",
    "y": "m",
    "theta": "rad",
    "vx": "m/s",
    "vy": "m/s",
    "omega": "rad/s",
    "mass": "kg",
    "gimbal": "rad",
    "thrust": "N",
    "gimbal_cmd": "rad",
}


@dataclass
class Solution:
    """One trajectory in SI units with its provenance and verification.

    ``states`` is (8, K+1) in the order of :data:`flipnlp.model.STATE_NAMES`
    [m, m, rad, m/s, m/s, rad/s, kg, rad]; ``controls`` is (2, K): thrust [N]
    and gimbal command [rad], held constant over each interval of ``t``.
    """

    method: str
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    status: str
    converged: bool
    objective: float
    iterations: int
    solve_time_s: float
    verification: Verification
    history: dict = field(default_factory=dict)
    build: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Converged *and* passed the independent re-simulation."""
        return bool(self.converged and self.verification.passed)

    @property
    def final_time_s(self) -> float:
        return float(self.t[-1])

    def to_dict(self, problem: Problem) -> dict:
        out = {"t": self.t.tolist()}
        out.update({name: self.states[i].tolist() for i, name in enumerate(STATE_NAMES)})
        out["thrust"] = self.controls[0].tolist()
        out["gimbal_cmd"] = self.controls[1].tolist()
        out.update(
            units=UNITS,
            method=self.method,
            status=self.status,
            success=self.success,
            converged=self.converged,
            objective=self.objective,
            iterations=self.iterations,
            solve_time_s=self.solve_time_s,
            final_time_s=self.final_time_s,
            verification=self.verification.to_dict(),
            history=self.history,
            build=self.build,
            case=problem.case.to_dict(),
        )
        return out


def controls_to_si(problem: Problem, controls: np.ndarray) -> np.ndarray:
    """Throttle [-] and gimbal [rad] (2, K) to thrust [N] and gimbal [rad]."""
    return np.vstack([controls[0] * problem.case.vehicle.thrust_max_n, controls[1]])


def controls_from_si(problem: Problem, controls_si: np.ndarray) -> np.ndarray:
    """Inverse of :func:`controls_to_si`."""
    return np.vstack([controls_si[0] / problem.case.vehicle.thrust_max_n, controls_si[1]])


def make_solution(
    problem: Problem,
    *,
    method: str,
    states: np.ndarray,
    controls: np.ndarray,
    final_time: float,
    status: str,
    converged: bool,
    objective: float,
    iterations: int,
    solve_time_s: float,
    history: dict | None = None,
    build: dict | None = None,
) -> Solution:
    """Convert a non-dimensional result to SI and verify it by re-simulation."""
    K = controls.shape[1]
    return Solution(
        method=method,
        t=np.linspace(0.0, final_time * problem.scales.time_s, K + 1),
        states=states * problem.scales.state_si[:, None],
        controls=controls_to_si(problem, controls),
        status=status,
        converged=converged,
        objective=float(objective),
        iterations=int(iterations),
        solve_time_s=float(solve_time_s),
        verification=verify(problem, controls, final_time, states),
        history=history or {},
        build=build or {},
    )


def json_safe(value):
    """``value`` with non-finite floats replaced by ``None`` (nested dicts and lists too)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path``, fsync, then rename over it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` as strict JSON, atomically: a killed run never leaves a truncated file.

    Non-finite floats become ``null``.
    """
    return write_text_atomic(path, json.dumps(json_safe(data), indent=1, allow_nan=False))


def save_solution(solution: Solution, problem: Problem, path: Path) -> Path:
    """Write ``solution`` as JSON (SI units) to ``path``."""
    return write_json(path, solution.to_dict(problem))


def load_trajectory(path: Path) -> dict:
    """Read a solution file back as arrays: ``t``, ``states`` (8, K+1), ``controls`` (2, K)."""
    data = json.loads(Path(path).read_text())
    return {
        "t": np.asarray(data["t"], float),
        "states": np.asarray([data[name] for name in STATE_NAMES], float),
        "controls": np.asarray([data[name] for name in ("thrust", "gimbal_cmd")], float),
        "data": data,
    }
