"""Solutions in SI units and their JSON file format (see ``docs/solution-format.md``)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flipnlp.errors import InputError
from flipnlp.files import write_json
from flipnlp.model.dynamics import STATE_NAMES
from flipnlp.problem import Problem, node_times, phase_nodes, solved_durations
from flipnlp.verification import Verification, control_grid, verify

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

    ``states`` is (8, K+1) in the order of :data:`flipnlp.model.dynamics.STATE_NAMES`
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
    sensitivities: dict = field(default_factory=dict)  # {parameter: {"d_fuel_kg", "per", "d_objective"}}
    active_bounds: dict = field(default_factory=dict)  # Ipopt's active set from its multipliers (nlp.active_set)
    phases: list = field(default_factory=list)  # with [[phase]] tables: each phase's name, nodes and times

    @classmethod
    def from_result(
        cls,
        problem: Problem,
        result,
        method: str,
        *,
        converged: bool | None = None,
        history: dict | None = None,
        active_bounds: dict | None = None,
    ) -> Solution:
        """A solver's non-dimensional ``result`` in SI, verified by re-simulation.

        ``result`` has ``states`` (8, K+1), ``controls`` (2, K), ``final_time``, ``status``, ``objective``,
        ``iterations``, ``solve_time_s`` and ``build`` (a :class:`~flipnlp.solvers.codegen.BuildInfo`), and
        ``converged`` and ``history`` unless they are given; a phased ``result`` carries its solved ``grid``.
        """
        problem = solved_problem(problem, result)
        K = result.controls.shape[1]
        return cls(
            method=method,
            t=node_times(control_grid(problem, K), result.final_time * problem.scales.time_s),
            states=result.states * problem.scales.state_si[:, None],
            controls=controls_to_si(problem, result.controls),
            status=result.status,
            converged=result.converged if converged is None else converged,
            objective=float(result.objective),
            iterations=int(result.iterations),
            solve_time_s=float(result.solve_time_s),
            verification=verify(problem, result.controls, result.final_time, result.states),
            history=(result.history if history is None else history) or {},
            build=result.build.to_dict(),
            active_bounds=active_bounds or {},
            phases=phase_records(problem, result.final_time),
        )

    @property
    def success(self) -> bool:
        """Converged *and* passed the independent re-simulation."""
        return bool(self.converged and self.verification.passed)

    @property
    def final_time_s(self) -> float:
        return float(self.t[-1])

    def to_dict(self, problem: Problem) -> dict:
        out = trajectory_dict(self.t, self.states, self.controls)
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
        if self.sensitivities:
            out["sensitivities"] = self.sensitivities
        if self.active_bounds:
            out["active_bounds"] = self.active_bounds
        if self.phases:
            out["phases"] = self.phases
        return out


def solved_problem(problem: Problem, result) -> Problem:
    """``problem`` on the grid ``result`` was solved on: a phased solve sets its own durations."""
    grid = getattr(result, "grid", None)
    if grid is None:
        return problem
    phases = solved_durations(problem, grid, result.final_time)
    return dataclasses.replace(problem, grid=grid, final_time=result.final_time, phases=phases)


def phase_records(problem: Problem, final_time: float) -> list[dict]:
    """Each phase's name, first and last node and their times [s] (``[]`` without phases)."""
    t = problem.node_times(final_time) * problem.scales.time_s
    records = []
    for ph, nodes in zip(problem.phases, phase_nodes(problem), strict=True):
        first, last = int(nodes[0]), int(nodes[-1])
        records.append({"name": ph.name, "first_node": first, "last_node": last, "start_s": float(t[first]),
                        "end_s": float(t[last]), "duration_s": float(t[last] - t[first])})  # fmt: skip
    return records


def held_controls(t_old: np.ndarray, controls: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """``controls`` (2, K) held on the intervals of node times ``t_old``, read for the intervals of ``t_new``:
    each new interval takes the control held at its midpoint (the same time unit for both grids)."""
    midpoints = 0.5 * (t_new[:-1] + t_new[1:])
    index = np.clip(np.searchsorted(t_old, midpoints, side="right") - 1, 0, controls.shape[1] - 1)
    return controls[:, index]


def resample(t_old: np.ndarray, states: np.ndarray, controls: np.ndarray, t_new: np.ndarray) -> tuple:
    """A trajectory on node times ``t_old`` moved onto ``t_new``: states linear in time, controls
    :func:`held_controls`."""
    return np.stack([np.interp(t_new, t_old, row) for row in states]), held_controls(t_old, controls, t_new)


def controls_to_si(problem: Problem, controls: np.ndarray) -> np.ndarray:
    """Throttle [-] and gimbal [rad] (2, K) to thrust [N] and gimbal [rad]."""
    return np.vstack([controls[0] * thrust_max_n(problem), controls[1]])


def controls_from_si(problem: Problem, controls_si: np.ndarray) -> np.ndarray:
    """Inverse of :func:`controls_to_si`."""
    return np.vstack([controls_si[0] / thrust_max_n(problem), controls_si[1]])


def thrust_max_n(problem: Problem) -> float:
    """The problem's full thrust [N] (a parameter of the NLP: it may differ from the case file's)."""
    return float(problem.params.thrust_max * problem.scales.force_n)


def save_solution(solution: Solution, problem: Problem, path: Path) -> Path:
    """Write ``solution`` as JSON (SI units) to ``path``."""
    return write_json(path, solution.to_dict(problem))


TRAJECTORY_FORMAT = 2
"""The trajectory files' ``format_version``: 2 may have unequal steps in ``t`` (a refined or phased grid) and
``phases``; files without the key are version 1 (equal steps, the same keys) and are read as they are."""


def trajectory_dict(t: np.ndarray, states: np.ndarray, controls: np.ndarray) -> dict:
    """The trajectory keys of every flipnlp file (SI): ``t``, the eight states, ``thrust``, ``gimbal_cmd``."""
    out = {"format_version": TRAJECTORY_FORMAT, "t": np.asarray(t).tolist()}
    out.update({name: np.asarray(states[i]).tolist() for i, name in enumerate(STATE_NAMES)})
    out.update(thrust=np.asarray(controls[0]).tolist(), gimbal_cmd=np.asarray(controls[1]).tolist(), units=UNITS)
    return out


def read_trajectory(path: Path, what: str = "solution", finite: bool = False) -> dict:
    """Read any flipnlp trajectory file (solution or warm start), checked: the one reader.

    Returns ``t`` (K+1,) [s], ``states`` (8, K+1) and ``controls`` (2, K) in SI,
    and the parsed ``data``. ``finite=True`` also refuses NaN and infinite values
    (written as ``null``), as a warm start must; a failed solution may hold them.

    Raises
    ------
    InputError
        Unreadable or invalid JSON, a missing key, a wrong length, a non-number,
        a time grid that does not start at 0 and increase (one line, naming ``what``
        and the file).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{what} {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{what} {path}: invalid JSON (truncated?): {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("t"), list):
        raise InputError(f"{what} {path}: missing key 't' (a list of times)")
    version = data.get("format_version", 1)
    if version not in range(1, TRAJECTORY_FORMAT + 1):
        raise InputError(f"{what} {path}: format_version {version!r}: this flipnlp reads 1 to {TRAJECTORY_FORMAT}")
    n = len(data["t"])
    if n < 3:
        raise InputError(f"{what} {path}: 't' needs at least 3 samples, got {n}")

    def series(key: str, length: int) -> np.ndarray:
        if key not in data:
            raise InputError(f"{what} {path}: missing key '{key}'")
        raw = data[key]
        if not isinstance(raw, list) or not all(v is None or isinstance(v, (int, float)) for v in raw):
            raise InputError(f"{what} {path}: '{key}' must be a list of numbers")
        values = np.array([np.nan if v is None else v for v in raw], dtype=float)
        if values.shape != (length,):
            raise InputError(f"{what} {path}: '{key}' has shape {values.shape}, expected ({length},)")
        if finite and not np.all(np.isfinite(values)):
            raise InputError(f"{what} {path}: '{key}' contains NaN or infinite values")
        return values

    t = series("t", n)
    if t[0] != 0.0 or np.any(np.diff(t) <= 0):
        raise InputError(f"{what} {path}: 't' must start at 0 and increase strictly")
    return {
        "t": t,
        "states": np.stack([series(name, n) for name in STATE_NAMES]),
        "controls": np.stack([series(key, n - 1) for key in ("thrust", "gimbal_cmd")]),
        "data": data,
    }


def load_trajectory(path: Path) -> dict:
    """Read a solution file back as arrays: ``t``, ``states`` (8, K+1), ``controls`` (2, K) [SI]."""
    return read_trajectory(path)
