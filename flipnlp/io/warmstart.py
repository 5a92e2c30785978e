"""Warm-start files: a time grid, states and controls in SI units, as JSON.

Format (``docs/solution-format.md``): keys ``t`` (K+1 times [s]), the eight
state series ``x, y, theta, vx, vy, omega, mass, gimbal`` (K+1 samples each),
``thrust`` [N] and ``gimbal_cmd`` [rad] (K values, held over each interval),
plus ``source`` and ``case``. A solution file is also a valid warm start.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flipnlp.files import write_json
from flipnlp.problem import Problem, node_times
from flipnlp.solution import controls_from_si, controls_to_si, read_trajectory, resample, trajectory_dict
from flipnlp.solvers.nlp import Guess
from flipnlp.verification import control_grid


def warm_start_dict(problem: Problem, states: np.ndarray, controls: np.ndarray, final_time: float, source: str) -> dict:
    """Serialise non-dimensional ``states`` (8, K+1) and ``controls`` (2, K) in SI."""
    t = node_times(control_grid(problem, controls.shape[1]), final_time * problem.scales.time_s)
    out = trajectory_dict(t, states * problem.scales.state_si[:, None], controls_to_si(problem, controls))
    out.update(source=source, case=problem.case.to_dict())
    return out


def save_warm_start(path: Path, problem: Problem, states, controls, final_time: float, source: str) -> Path:
    return write_json(path, warm_start_dict(problem, states, controls, final_time, source))


def load_warm_start(path: Path, problem: Problem, free_time: bool = False, warn=print) -> Guess:
    """Read a warm start and resample it onto the problem's K-interval grid (uniform or not).

    States are interpolated linearly in normalised time; controls are sampled
    at the new intervals' midpoints (zero-order hold). Controls outside the
    actuator box are clipped, with a one-line notice through ``warn``. The
    file's t_f is kept with ``free_time`` (clipped to the case bounds), else
    the case's fixed t_f is used.

    Raises
    ------
    InputError
        Missing file or key, wrong shapes, NaN/Inf values, a bad time grid.
    """
    path = Path(path)
    trajectory = read_trajectory(path, "warm start", finite=True)
    t, states_si, controls_si = trajectory["t"], trajectory["states"], trajectory["controls"]
    controls = controls_from_si(problem, controls_si)
    lo, hi = problem.control_lower[:, None], problem.control_upper[:, None]
    outside = int(np.sum((controls < lo - 1e-9) | (controls > hi + 1e-9)))
    if outside:
        warn(f"flipnlp: warm start {path}: clipped {outside} control values into the actuator bounds")
        controls = np.clip(controls, lo, hi)
    states = states_si / problem.scales.state_si[:, None]
    final_time = float(t[-1]) / problem.scales.time_s
    if free_time:
        final_time = float(np.clip(final_time, *problem.final_time_bounds))
    elif not math.isclose(final_time, problem.final_time, rel_tol=1e-9):
        fixed_s = problem.final_time * problem.scales.time_s
        warn(f"flipnlp: warm start {path}: t_f {t[-1]:.4g} s rescaled to the case's fixed {fixed_s:.4g} s")
        final_time = problem.final_time
    states, controls = resample(t / t[-1], states, controls, problem.node_times(1.0))  # in normalised time
    return Guess(states=states, controls=controls, final_time=final_time)
