"""Independent verification: re-simulate the controls with an adaptive integrator.

The solver's own states are ignored. The controls (zero-order hold) are
integrated from the initial state with ``scipy.integrate.solve_ivp`` (DOP853,
``rtol = 1e-10``), interval by interval so the integrator never steps across
a control switch, and the result is compared with the case's target and
bounds in SI units. Bounds on states (the mass floor, the gimbal, "never
below the pad") are checked along the whole path, between the nodes too,
from the integrator's dense output.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from flipnlp.model.backends import numpy_ops, scalar_ops
from flipnlp.model.dynamics import STATE_NAMES, ModelParams, dynamics, gimbal_rate
from flipnlp.problem import Problem, interval_bounds, interval_params, node_times, phase_nodes, uniform_grid

RTOL, ATOL = 1e-10, 1e-12
PATH_SAMPLES = 16  # dense-output samples per control interval for the path checks


def held_rhs(params: ModelParams, u: list[float]):
    """``f(t, x)`` for ``solve_ivp``: the model under held controls ``u``, on Python floats (``scalar_ops``)."""
    return lambda _t, x: dynamics(x.tolist(), u, params, scalar_ops)


def integrate_interval(params: ModelParams, x: np.ndarray, u: list[float], dt: float):
    """The verifier's integration of one interval from ``x`` under held ``u`` for ``dt`` (DOP853, dense output):
    scipy's solution, or ``None`` when the integrator fails."""
    sol = solve_ivp(held_rhs(params, u), (0.0, dt), x, method="DOP853", rtol=RTOL, atol=ATOL, dense_output=True)
    return sol if sol.success else None


def resimulate_path(
    problem: Problem,
    controls: np.ndarray,
    final_time: float,
    samples: int = PATH_SAMPLES,
    grid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate non-dimensional ``controls`` (2, K) over ``[0, final_time]``, densely.

    ``grid`` (K,) gives each interval's share of ``final_time``: the problem's
    grid by default, or uniform when the controls have another K. Returns times
    (K·samples+1,) and states (8, K·samples+1), non-dimensional: ``samples``
    points per interval from the integrator's dense output, the nodes (every
    ``samples``-th column) from its step endpoints. After a non-finite control
    or an integrator failure the rest is NaN.
    """
    K = controls.shape[1]
    grid = control_grid(problem, K) if grid is None else grid
    nodes_t = node_times(grid, final_time)
    p = problem.params
    fraction = np.arange(samples) / samples
    t = np.append((nodes_t[:-1, None] + np.diff(nodes_t)[:, None] * fraction).ravel(), final_time)
    states = np.full((problem.x0.size, K * samples + 1), np.nan)
    states[:, 0] = problem.x0
    for k in range(K):
        u = controls[:, k].tolist()
        if not all(map(math.isfinite, u)):
            break
        dt = nodes_t[k + 1] - nodes_t[k]
        sol = integrate_interval(
            interval_params(problem, k) if K == problem.nodes else p, states[:, k * samples], u, dt
        )
        if sol is None:
            break
        states[:, k * samples + 1 : (k + 1) * samples] = sol.sol(dt * fraction[1:])
        states[:, (k + 1) * samples] = sol.y[:, -1]
    return t, states


def control_grid(problem: Problem, nodes: int) -> np.ndarray:
    """The interval shares of a control sequence with ``nodes`` intervals: the problem's grid, else uniform."""
    return problem.grid if nodes == problem.nodes else uniform_grid(nodes)


def resimulate(problem: Problem, controls: np.ndarray, final_time: float) -> np.ndarray:
    """Integrate non-dimensional ``controls`` (2, K) over ``[0, final_time]``.

    Returns the non-dimensional states (8, K+1) at the control switch times.
    """
    return resimulate_path(problem, controls, final_time)[1][:, ::PATH_SAMPLES]


@dataclass
class Verification:
    """Re-simulated terminal errors [SI], bound violations and the verdict."""

    position_error_m: float
    velocity_error_mps: float
    pitch_error_deg: float
    pitch_rate_error_degps: float
    max_bound_violation: float
    bound_violations: dict
    below_pad_m: float
    below_pad_time_s: float
    climb_mps: float  # the largest v_y above the sink bound at a node after the first (0: always sinking)
    fuel_kg: float
    final_mass_kg: float
    flip_time_s: float
    max_state_gap: dict
    passed: bool
    failures: list
    phase_limits: dict = field(default_factory=dict)  # with phases: phase_excess of the re-simulated nodes

    def to_dict(self) -> dict:
        return asdict(self)


def bound_violations(problem: Problem, states: np.ndarray, controls: np.ndarray) -> dict:
    """Largest violation of each bound as a fraction of that bound's range (0 = none, ``inf`` = not finite).

    ``states`` may be the nodes or the dense path (every sample is checked).
    """
    lo, hi = problem.control_lower, problem.control_upper
    span = problem.control_range
    m_lo, m_hi = problem.mass_bounds
    lo_k, hi_k = interval_bounds(problem) if controls.shape[1] == problem.nodes else (lo[:, None], hi[:, None])

    def excess(values, lower, upper, width):
        if not np.all(np.isfinite(values)):
            return math.inf  # a NaN or infinite control or state violates every bound it has
        return float(max(0.0, np.max(lower - values), np.max(values - upper)) / width)

    return {
        "throttle": excess(controls[0], lo_k[0], hi_k[0], span[0]),
        "gimbal_cmd": excess(controls[1], lo_k[1], hi_k[1], span[1]),
        "gimbal": excess(states[7], lo[1], hi[1], span[1]),
        "mass": excess(states[6], m_lo, np.inf, m_hi - m_lo),
    }


def phase_excess(problem: Problem, nodes: np.ndarray, controls: np.ndarray) -> dict:
    """How far the re-simulated nodes exceed each phase's path limits, SI (``{}`` without phases; 0: within;
    ``inf``: not finite): the actual gimbal's rate at each interval's start [deg/s] (its fastest), the pitch's
    distance from the target's beyond the tilt limit [deg] and the distance outside the glide-slope cone [m],
    at the nodes, as the NLP bounds them."""
    if not problem.phases:
        return {}
    if not (np.all(np.isfinite(nodes)) and np.all(np.isfinite(controls))):
        return dict.fromkeys(("gimbal_rate_degps", "tilt_deg", "glide_slope_m"), math.inf)
    rate = tilt = cone = 0.0
    rates = np.abs(gimbal_rate(controls[1] - nodes[7, :-1], problem.params, numpy_ops))
    for ph, index in zip(problem.phases, phase_nodes(problem), strict=True):
        rate = max(rate, float(np.max(rates[index[:-1]] - ph.gimbal_rate_max, initial=0.0)))
        tilt = max(tilt, float(np.max(np.abs(nodes[2, index] - ph.tilt_about) - ph.tilt_max, initial=0.0)))
        if math.isfinite(ph.glide_slope):
            across, height = np.abs(nodes[0, index] - problem.target[0]), nodes[1, index] - problem.target[1]
            cone = max(cone, float(np.max(across - ph.glide_slope * height, initial=0.0)))
    s = problem.scales
    return {"gimbal_rate_degps": math.degrees(rate / s.time_s), "tilt_deg": math.degrees(tilt),
            "glide_slope_m": cone * s.length_m}  # fmt: skip


def sink_excess(problem: Problem, nodes: np.ndarray) -> float:
    """How far v_y rises above ``path.max_vertical_speed_mps`` at the nodes after the first [m/s] (0: never;
    ``inf``: not finite). The nodes, as the NLP bounds them: between nodes the path may differ by its
    integration error."""
    vy = nodes[4, 1:]
    if not np.all(np.isfinite(vy)):
        return math.inf
    if not math.isfinite(problem.vertical_speed_max):
        return 0.0
    return float(max(0.0, np.max(vy - problem.vertical_speed_max)) * problem.scales.velocity_mps)


def below_pad(problem: Problem, t: np.ndarray, states: np.ndarray) -> tuple[float, float]:
    """Deepest point of the path below the lowest allowed height [m], and when [s].

    ``(0, nan)`` when the path never goes below; ``(inf, nan)`` when it is not finite.
    """
    if not np.all(np.isfinite(states[1])):
        return math.inf, math.nan
    depth = (problem.height_min - states[1]) * problem.scales.length_m
    deepest = int(np.argmax(depth))
    if depth[deepest] <= 0.0:
        return 0.0, math.nan
    return float(depth[deepest]), float(t[deepest] * problem.scales.time_s)


def flip_nodes(pitch_rad: np.ndarray, start_deg: float, end_deg: float, band_deg: float) -> tuple[int, int] | None:
    """Indices where the pitch first leaves ``start ± band`` and then first enters ``end ± band``.

    ``None`` when it never leaves the start band or never reaches the end band.
    """
    pitch = np.degrees(pitch_rad)
    left = np.nonzero(np.abs(pitch - start_deg) > band_deg)[0]
    if left.size == 0:
        return None
    arrived = np.nonzero(np.abs(pitch[left[0] :] - end_deg) < band_deg)[0]
    return (int(left[0]), int(left[0] + arrived[0])) if arrived.size else None


def flip_time(t_s: np.ndarray, pitch_rad: np.ndarray, start_deg: float, end_deg: float, band_deg: float) -> float:
    """Time from leaving ``start ± band`` to first entering ``end ± band`` [s] (``nan`` if it never does).

    Each crossing of a band's edge is placed by linear interpolation between the two samples around it,
    so on a densely sampled path (:func:`resimulate_path`) the measure is the continuous flip's.
    """
    span = flip_span(t_s, pitch_rad, start_deg, end_deg, band_deg)
    return float("nan") if span is None else span[1] - span[0]


def flip_span(t_s: np.ndarray, pitch_rad: np.ndarray, start_deg: float, end_deg: float, band_deg: float):
    """When the flip of :func:`flip_time` starts and ends [s] (``None`` if it never does)."""
    samples = flip_nodes(pitch_rad, start_deg, end_deg, band_deg)
    if samples is None:
        return None
    pitch = np.degrees(pitch_rad)
    leave, arrive = samples
    left = _crossing(t_s, np.abs(pitch - start_deg) - band_deg, leave)
    return left, _crossing(t_s, band_deg - np.abs(pitch - end_deg), arrive)


def _crossing(t: np.ndarray, margin: np.ndarray, index: int) -> float:
    """When ``margin`` (≤ 0 before ``index``, > 0 at it) crosses zero, linear between samples ``index − 1`` and
    ``index``; the sample's own time when it is the first."""
    if index == 0:
        return float(t[0])
    before, after = margin[index - 1], margin[index]
    return float(t[index - 1] + (t[index] - t[index - 1]) * (-before) / (after - before))


def terminal_errors(end_si: np.ndarray, target_si: np.ndarray) -> dict:
    """Distance of a final state (8,) from the target (6,), SI: position, velocity, pitch, pitch rate."""
    return {
        "position_error_m": float(np.hypot(*(end_si[0:2] - target_si[0:2]))),
        "velocity_error_mps": float(np.hypot(*(end_si[3:5] - target_si[3:5]))),
        "pitch_error_deg": float(np.degrees(abs(end_si[2] - target_si[2]))),
        "pitch_rate_error_degps": float(np.degrees(abs(end_si[5] - target_si[5]))),
    }


def verify(
    problem: Problem, controls: np.ndarray, final_time: float, solver_states: np.ndarray | None = None
) -> Verification:
    """Re-simulate and judge a non-dimensional control sequence.

    Parameters
    ----------
    problem : the scaled problem (target, bounds, tolerances).
    controls : (2, K) throttle [-] and gimbal command [rad].
    final_time : non-dimensional t_f.
    solver_states : optional (8, K+1) states the solver claims; their largest
        gap to the re-simulation is reported per state in SI.
    """
    t_path, path = resimulate_path(problem, controls, final_time)
    sim = path[:, ::PATH_SAMPLES]
    scale = problem.scales.state_si
    sim_si = sim * scale[:, None]
    tol = problem.tolerance
    end = sim_si[:, -1]
    tgt = problem.target * scale[:6]
    errors = terminal_errors(end, tgt)
    limits = {
        "position_error_m": tol.position_m,
        "velocity_error_mps": tol.velocity_mps,
        "pitch_error_deg": tol.pitch_deg,
        "pitch_rate_error_degps": tol.pitch_rate_degps,
    }
    violations = bound_violations(problem, path, controls)
    worst = max(violations.values())
    depth_m, depth_time_s = below_pad(problem, t_path, path)
    climb_mps = sink_excess(problem, sim)
    failures = [f"{k} {v:.3g} > {limits[k]:g}" for k, v in errors.items() if not v <= limits[k]]
    if not worst <= tol.bound_relative:
        failures.append(f"bound violation {worst:.3g} > {tol.bound_relative:g}")
    if not depth_m <= tol.position_m:  # the path may graze the pad limit by the touchdown tolerance, no more
        failures.append(f"path {depth_m:.3g} m below the pad limit at t = {depth_time_s:.3g} s")
    if not climb_mps <= tol.velocity_mps:  # the nodes may exceed the sink bound by the velocity tolerance
        failures.append(f"v_y {climb_mps:.3g} m/s above the sink bound")
    limits = phase_excess(problem, sim, controls) if controls.shape[1] == problem.nodes else {}
    allowed = {"gimbal_rate_degps": tol.gimbal_rate_degps, "tilt_deg": tol.pitch_deg, "glide_slope_m": tol.position_m}
    failures += [
        f"{key} {value:.3g} over its phase limit" for key, value in limits.items() if not value <= allowed[key]
    ]
    start_deg, end_deg = np.degrees(problem.x0[2]), np.degrees(problem.target[2])
    flip_s = flip_time(t_path * problem.scales.time_s, path[2], start_deg, end_deg, problem.flip_band_deg)
    if problem.flip_limit is not None and not flip_s <= problem.flip_limit * problem.scales.time_s + 1e-9:
        failures.append(f"flip time {flip_s:.3g} s > the enforced {problem.flip_limit * problem.scales.time_s:g} s")
    gaps = {}
    if solver_states is not None:
        diff = np.abs(solver_states - sim) * scale[:, None]
        gaps = {name: float(np.max(diff[i])) for i, name in enumerate(STATE_NAMES)}
    return Verification(
        **errors,
        max_bound_violation=worst,
        bound_violations=violations,
        below_pad_m=depth_m,
        below_pad_time_s=depth_time_s,
        climb_mps=climb_mps,
        fuel_kg=float(sim_si[6, 0] - end[6]),
        final_mass_kg=float(end[6]),
        flip_time_s=flip_s,
        max_state_gap=gaps,
        passed=not failures,
        failures=failures,
        phase_limits=limits,
    )
