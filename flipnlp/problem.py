"""The scaled (non-dimensional) optimal-control problem built from a case.

Reference quantities follow the paper: length ``L`` (vehicle length), velocity
``V`` (sea-level speed of sound) and mass ``M``; time is ``L/V``, force
``M V²/L``. Arrays are state-major: states ``(8, K+1)``, controls ``(2, K)``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass

import numpy as np

from flipnlp.case import Case
from flipnlp.model.backends import ops_for
from flipnlp.model.dynamics import (
    MODEL_PARAMETERS,
    N_STATES,
    ConstantDrag,
    ModelParams,
    model_parameter_values,
    with_model_parameters,
)
from flipnlp.phases import PhaseSpec, engines_max, phase_grid, phase_specs
from flipnlp.sections import ConstantDragAero, Tolerance

TERMINAL_STATES = slice(0, 6)  # x, y, theta, vx, vy, omega are fixed at t_f
PARAMETER_BLOCKS = {"x0": N_STATES, "target": 6, "final_time": 1, "model": len(MODEL_PARAMETERS)}
"""What a built solver takes as parameters (non-dimensional), in this order; everything else is structure."""
N_PARAMETERS = sum(PARAMETER_BLOCKS.values())


@dataclass(frozen=True)
class Scales:
    """Reference length [m], velocity [m/s] and mass [kg] of the non-dimensionalisation."""

    length_m: float
    velocity_mps: float
    mass_kg: float

    @property
    def time_s(self) -> float:
        return self.length_m / self.velocity_mps

    @property
    def force_n(self) -> float:
        return self.mass_kg * self.velocity_mps**2 / self.length_m

    @property
    def acceleration_mps2(self) -> float:
        return self.velocity_mps**2 / self.length_m

    @property
    def state_si(self) -> np.ndarray:
        """Factor from non-dimensional to SI for each state (angles stay in rad)."""
        L, V, M = self.length_m, self.velocity_mps, self.mass_kg
        return np.array([L, L, 1.0, V, V, V / L, M, 1.0])


def aero_from_case(case: Case, scales: Scales):
    """Build the non-dimensional aerodynamic model named by ``case.aero.model``."""
    a, L = case.aero, scales.length_m
    rho_nd = case.environment.air_density_kgm3 * L**3 / scales.mass_kg
    speed_floor = case.numerics.speed_floor_mps / scales.velocity_mps
    if isinstance(a, ConstantDragAero):
        return ConstantDrag(
            drag_factor=0.5 * rho_nd * a.drag_coefficient * a.reference_area_m2 / L**2,
            cp_arm=(case.vehicle.cg_from_nose_m - a.cp_from_nose_m) / L,
            speed_floor=speed_floor,
        )
    from flipnlp.model.surrogate import surrogate_aero

    return surrogate_aero(case, scales, rho_nd, speed_floor)


@dataclass(frozen=True)
class Problem:
    """Everything the solvers need, non-dimensional, built by :func:`build_problem`."""

    case: Case
    scales: Scales
    params: ModelParams
    x0: np.ndarray
    target: np.ndarray
    grid: np.ndarray  # (K,) each control interval's share of t_f (sum 1): uniform, refined (solvers.refine) or phased
    substeps: int
    final_time: float
    final_time_bounds: tuple[float, float]
    throttle_bounds: tuple[float, float]
    gimbal_max: float
    mass_bounds: tuple[float, float]
    height_min: float
    vertical_speed_max: float  # v_y at every node after the first (inf: no bound)
    smoothness_weight: float
    collocation_degree: int
    terminal_scale: np.ndarray
    tolerance: Tolerance
    flip_band_deg: float
    flip_limit: float | None = None  # non-dimensional maximum flip duration Ipopt enforces (None: free)
    upright: tuple[float, float, float] = (0.0, 0.0, 0.0)  # Ipopt's last stretch before t_f: duration and the
    # largest pitch error [rad] and rate there (non-dimensional); a closed-loop planner's choice, 0 s = off
    steady_end: tuple[float, float] = (0.0, 0.0)  # over that stretch the throttle holds the weight of this mass
    # (non-dimensional) within this band [-]: a closed-loop planner's gate, (0, 0) = off
    approach_floor: tuple[float, float] = (0.0, 0.0)  # heights at the nodes stay above the target's + the first
    # x the time left there, at most the second (non-dimensional speed and time; a closed-loop planner's, 0 = off)
    throttle_rate_max: float = math.inf  # the plans' throttle slew (non-dimensional; a closed-loop planner's choice)
    phases: tuple[PhaseSpec, ...] = ()  # the [[phase]] tables (flipnlp.phases); (): one phase, the vehicle's limits
    fuel_weight: float = 1.0  # J counts this x the fuel used (M_ref / objective.fuel_reference_kg)
    throttle_effort: float = 0.0  # J adds this x ∫ throttle² dt (non-dimensional; a closed-loop planner's, 0 = off)
    switch_weight: float = 0.0  # J subtracts this x the height at the end of the first phase (non-dimensional)

    @property
    def nodes(self) -> int:
        """K, the number of control intervals."""
        return int(self.grid.size)

    @property
    def uniform(self) -> bool:
        """Whether every interval lasts t_f / K (the paper's grid, the one Adam and the closed loop use)."""
        return bool(np.all(self.grid == self.grid[0]))

    def node_times(self, final_time: float | None = None) -> np.ndarray:
        """The K+1 node times over ``[0, final_time]`` (non-dimensional; default the problem's t_f)."""
        return node_times(self.grid, self.final_time if final_time is None else final_time)

    @property
    def control_range(self) -> np.ndarray:
        lo, hi = self.throttle_bounds
        return np.array([hi - lo, 2.0 * self.gimbal_max])

    @property
    def control_lower(self) -> np.ndarray:
        return np.array([self.throttle_bounds[0], -self.gimbal_max])

    @property
    def control_upper(self) -> np.ndarray:
        return np.array([self.throttle_bounds[1], self.gimbal_max])


def uniform_grid(nodes: int) -> np.ndarray:
    """``nodes`` equal interval shares of t_f."""
    return np.full(nodes, 1.0 / nodes)


def node_times(grid: np.ndarray, final_time: float) -> np.ndarray:
    """Node times (K+1,) of interval shares ``grid`` (K,) over ``[0, final_time]``; the last is ``final_time``."""
    t = np.concatenate([[0.0], np.cumsum(grid)]) * final_time
    t[-1] = final_time
    return t


def control_spacing(grid: np.ndarray) -> np.ndarray:
    """Time between consecutive intervals' midpoints (K−1,), as shares of t_f: the smoothness term's Δt."""
    return 0.5 * (grid[:-1] + grid[1:])


def parameter_vector(problem: Problem) -> np.ndarray:
    """The problem's values of :data:`PARAMETER_BLOCKS`, one flat vector (non-dimensional)."""
    model = model_parameter_values(problem.params)
    return np.concatenate([problem.x0, problem.target, [problem.final_time], model]).astype(float)


def split_parameters(p) -> dict:
    """The blocks of a parameter vector ``p`` (numbers or a CasADi symbol) by name."""
    out, i = {}, 0
    for name, size in PARAMETER_BLOCKS.items():
        out[name] = p[i : i + size]
        i += size
    return out


def structure_key(problem: Problem) -> str:
    """A hash of everything a built NLP cannot change: equal keys share one solver.

    Left out: the parameters (:data:`PARAMETER_BLOCKS`) and the mass, height and
    t_f bounds, which are solver inputs too, and the verdict's tolerances.
    """
    varying = ("case", "x0", "target", "final_time", "mass_bounds", "height_min", "vertical_speed_max", "upright")
    varying += ("steady_end", "approach_floor")
    varying += ("final_time_bounds",)
    varying += ("tolerance", "flip_band_deg", "flip_limit")  # the verdict's, or bounds (not the NLP's graph)
    neutral = dataclasses.replace(
        problem,
        **dict.fromkeys(varying),
        params=with_model_parameters(problem.params, [0.0] * len(MODEL_PARAMETERS)),
    )
    return hashlib.sha256(repr(_canonical(neutral)).encode()).hexdigest()[:16]


def _canonical(value):
    """A repr-able, exact description: arrays by their bytes, floats by ``repr``, dataclasses by field."""
    if dataclasses.is_dataclass(value):
        fields = dataclasses.fields(value)
        return (type(value).__name__, tuple((f.name, _canonical(getattr(value, f.name))) for f in fields))
    if isinstance(value, np.ndarray):
        digest = hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()
        return ("array", value.shape, str(value.dtype), digest)
    if isinstance(value, (tuple, list)):
        return tuple(_canonical(v) for v in value)
    return repr(value)


def build_problem(case: Case) -> Problem:
    """Scale a validated case into a :class:`Problem`."""
    s = case.scaling
    scales = Scales(s.length_m, s.velocity_mps, s.mass_kg)
    v, env, L, V = case.vehicle, case.environment, s.length_m, s.velocity_mps
    params = ModelParams(
        thrust_max=v.thrust_max_n * engines_max(case) / scales.force_n,
        exhaust_velocity=v.isp_s * env.gravity_mps2 / V,
        gravity=env.gravity_mps2 / scales.acceleration_mps2,
        inertia=v.inertia_kgm2 / (s.mass_kg * L**2),
        engine_arm=(v.engine_from_nose_m - v.cg_from_nose_m) / L,
        gimbal_time_constant=v.gimbal_time_constant_s / scales.time_s,
        gimbal_rate_max=math.radians(v.gimbal_rate_max_degps) * scales.time_s if v.gimbal_rate_max_degps else math.inf,
        aero=aero_from_case(case, scales),
    )
    ini, tgt = case.initial, case.target
    x0_si = np.array(
        [
            *ini.position_m,
            np.radians(ini.pitch_deg),
            *ini.velocity_mps,
            np.radians(ini.pitch_rate_degps),
            v.mass_wet_kg,
            np.radians(ini.gimbal_deg),
        ]
    )
    target_si = np.array(
        [*tgt.position_m, np.radians(tgt.pitch_deg), *tgt.velocity_mps, np.radians(tgt.pitch_rate_degps)]
    )
    t, phases = case.time, phase_specs(case, scales.time_s)
    grid = phase_grid(phases, [ph.duration for ph in phases]) if phases else uniform_grid(t.nodes)
    throttle = (v.throttle_min, v.throttle_max)
    if phases:  # the vehicle's range: the union of the phases'
        throttle = (min(ph.throttle_bounds[0] for ph in phases), max(ph.throttle_bounds[1] for ph in phases))
    gimbal = max([ph.gimbal_max for ph in phases], default=math.radians(v.gimbal_max_deg))
    objective_table = case.objective
    return Problem(
        case=case,
        scales=scales,
        params=params,
        x0=x0_si / scales.state_si,
        target=target_si / scales.state_si[TERMINAL_STATES],
        grid=grid,
        substeps=t.rk4_substeps,
        final_time=t.final_time_s / scales.time_s,
        final_time_bounds=(t.final_time_min_s / scales.time_s, t.final_time_max_s / scales.time_s),
        throttle_bounds=throttle,
        gimbal_max=float(gimbal),
        mass_bounds=(v.mass_dry_kg / s.mass_kg, v.mass_wet_kg / s.mass_kg),
        height_min=(tgt.position_m[1] - case.path.max_below_target_m) / L,
        vertical_speed_max=case.path.max_vertical_speed_mps / scales.velocity_mps,
        smoothness_weight=case.objective.smoothness_weight_s / scales.time_s,
        collocation_degree=t.collocation_degree,
        terminal_scale=_terminal_scale(case, scales),
        tolerance=case.tolerance,
        flip_band_deg=case.flip.pitch_band_deg,
        flip_limit=case.flip.max_time_s / scales.time_s if case.flip.enforce else None,
        phases=phases,
        fuel_weight=s.mass_kg / objective_table.fuel_reference_kg,
        switch_weight=objective_table.switch_altitude_weight * L / objective_table.switch_altitude_reference_m,
    )


def _terminal_scale(case: Case, scales: Scales) -> np.ndarray:
    """The case tolerances as non-dimensional scales of x, y, θ, vx, vy, ω (Adam's penalty units)."""
    tol = case.tolerance
    pos, vel = tol.position_m, tol.velocity_mps
    si = np.array([pos, pos, np.radians(tol.pitch_deg), vel, vel, np.radians(tol.pitch_rate_degps)])
    return si / scales.state_si[TERMINAL_STATES]


def objective(mass_initial, mass_final, controls, final_time, problem: Problem, ops=None, durations=None):
    """Fuel used plus control smoothness, the objective every solver minimises (phases add a switch term in
    :mod:`flipnlp.solvers.nlp`), plus a closed-loop planner's throttle effort.

    ``J = c (m_0 - m_K) + w Σ_k Σ_i ((u_i,k+1 - u_i,k) / range_i)² / h_k``, all
    non-dimensional, with ``c`` the problem's ``fuel_weight`` (1: fuel over
    M_ref) and ``h_k`` the time between the midpoints of intervals ``k`` and
    ``k+1`` (``t_f / K`` on a uniform grid); ``w`` is
    ``objective.smoothness_weight_s`` over the time reference, so the sum
    approximates ``w ∫ (du/dt / range)² dt``. ``final_time`` may be a symbol;
    ``durations`` is the intervals' Δt as a (1, K) row (the NLP's, symbolic, on an
    unequal or phased grid; else ``final_time`` times the grid).

    With ``problem.throttle_effort`` = e > 0, ``J`` adds ``e t_f Σ_k g_k u_0,k²`` (``e ∫ throttle² dt``), with
    ``g`` the grid's shares (with a free t_f not convex in (u, t_f): :attr:`FlipNlp.objective_hessian` says
    what PTR takes).
    """
    ops = ops or ops_for(controls)
    cost = problem.fuel_weight * (mass_initial - mass_final)
    if problem.throttle_effort:
        shares = np.sqrt(problem.grid)[None, :]
        cost = cost + problem.throttle_effort * final_time * ops.sumsqr(controls[0, :] * shares)
    rough = 0.0
    if durations is None and problem.uniform:
        for i, span in enumerate(problem.control_range):
            rough = rough + ops.sumsqr(controls[i, 1:] - controls[i, :-1]) / span**2
        return cost + problem.smoothness_weight * rough / (final_time / problem.nodes)
    if durations is None:  # a numeric t_f on an unequal grid (the NLP passes its symbolic row)
        durations = final_time * problem.grid[None, :]
    spacing = 0.5 * (durations[:, :-1] + durations[:, 1:])
    for i, span in enumerate(problem.control_range):
        rough = rough + ops.sumsqr((controls[i, 1:] - controls[i, :-1]) / ops.sqrt(spacing)) / span**2
    return cost + problem.smoothness_weight * rough


def simple_initial_guess(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Cold-start guess: states linear from ``x0`` to the target, hover throttle.

    Mass falls linearly to the middle of the propellant budget, the gimbal
    stays at zero and the throttle is the value whose thrust equals the
    initial weight (clipped to the throttle bounds).
    """
    K = problem.nodes
    s = np.linspace(0.0, 1.0, K + 1)
    end = problem.x0.copy()
    end[TERMINAL_STATES] = problem.target
    m_dry, m_wet = problem.mass_bounds
    end[6] = 0.5 * (m_dry + m_wet)
    end[7] = 0.0
    states = problem.x0[:, None] + (end - problem.x0)[:, None] * s[None, :]
    controls = np.vstack([np.full(K, hover_throttle(problem, problem.x0[6])), np.zeros(K)])
    return states, controls


def hover_throttle(problem: Problem, mass: float, params: ModelParams | None = None) -> float:
    """The throttle [-] whose thrust equals the weight of ``mass`` (non-dimensional) in ``params`` (default the
    problem's), clipped to the throttle bounds."""
    p = problem.params if params is None else params
    return float(np.clip(mass * p.gravity / p.thrust_max, *problem.throttle_bounds))


def approach_floor(problem: Problem) -> np.ndarray:
    """The lowest height at each node (K+1,), non-dimensional: with ``problem.approach_floor = (rate, longest)`` the
    target's plus ``rate`` times the time left there, counted up to ``longest``, never above what the start can
    reach sinking at ``problem.vertical_speed_max`` (so that a start below the line is not made infeasible by it);
    the start's own node unbounded (-inf). All -inf when off (rate 0)."""
    floor = np.full(problem.nodes + 1, -np.inf)
    rate, longest = problem.approach_floor
    if rate <= 0.0:
        return floor
    t = problem.node_times()
    line = problem.target[1] + rate * np.minimum(t[-1] - t, longest)
    reachable = problem.x0[1] + problem.vertical_speed_max * t
    floor[1:] = np.minimum(line, reachable)[1:]
    return floor


def upright_nodes(problem: Problem, skip: int = 2) -> int:
    """The first node bounded upright before t_f (``problem.upright``), never one of the first ``skip`` after the
    start (a re-plan starts wherever the vehicle is); K + 1 when the stretch is off."""
    duration = problem.upright[0]
    if duration <= 0.0:
        return problem.nodes + 1
    start = problem.final_time - duration
    first = int(np.searchsorted(problem.node_times(), start - 1e-9 * problem.final_time))
    return max(skip, first)


def phase_of(problem: Problem) -> np.ndarray:
    """Each interval's phase index (K,): all 0 without phases (:mod:`flipnlp.phases`)."""
    if not problem.phases:
        return np.zeros(problem.nodes, int)
    return np.repeat(np.arange(len(problem.phases)), [ph.intervals for ph in problem.phases])


def phase_nodes(problem: Problem) -> list[np.ndarray]:
    """The node indices of each phase, its first interval's start to its last one's end."""
    edges = np.concatenate([[0], np.cumsum([ph.intervals for ph in problem.phases])])
    return [np.arange(edges[p], edges[p + 1] + 1) for p in range(len(problem.phases))]


def interval_params(problem: Problem, k: int) -> ModelParams:
    """The model parameters interval ``k`` flies with: its phase's I_sp (the problem's without phases)."""
    if not problem.phases:
        return problem.params
    factor = problem.phases[int(phase_of(problem)[k])].exhaust_factor
    return dataclasses.replace(problem.params, exhaust_velocity=problem.params.exhaust_velocity * factor)


def exhaust_factors(problem: Problem) -> np.ndarray:
    """Each interval's I_sp over the vehicle's (K,): ones without phases."""
    if not problem.phases:
        return np.ones(problem.nodes)
    return np.array([ph.exhaust_factor for ph in problem.phases])[phase_of(problem)]


def phase_shares(problem: Problem) -> np.ndarray:
    """Each interval's share of its own phase's duration (K,), in the proportions of ``problem.grid`` (equal,
    or refined)."""
    index = phase_of(problem)
    return problem.grid / np.bincount(index, weights=problem.grid)[index]


def solved_grid(problem: Problem, durations) -> np.ndarray:
    """The intervals' shares of the total time (K,) for phase ``durations``: each phase's duration divided
    among its intervals by :func:`phase_shares`."""
    durations = np.asarray(durations, float)
    return phase_shares(problem) * durations[phase_of(problem)] / durations.sum()


def switch_node(problem: Problem) -> int:
    """The node where the first phase ends (K without phases)."""
    return problem.phases[0].intervals if problem.phases else problem.nodes


def interval_bounds(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (2, K) of throttle and gimbal command in each interval."""
    K = problem.nodes
    if not problem.phases:
        return np.repeat(problem.control_lower[:, None], K, 1), np.repeat(problem.control_upper[:, None], K, 1)
    index = phase_of(problem)
    lower = np.array([[ph.throttle_bounds[0], -ph.gimbal_max] for ph in problem.phases])[index].T
    upper = np.array([[ph.throttle_bounds[1], ph.gimbal_max] for ph in problem.phases])[index].T
    return lower, upper


def phase_durations(problem: Problem, grid: np.ndarray, final_time: float) -> np.ndarray:
    """Each phase's duration (P,) on a solved ``grid`` (the intervals' shares of ``final_time``)."""
    return np.bincount(phase_of(problem), weights=grid) * final_time


def solved_durations(problem: Problem, grid: np.ndarray, final_time: float) -> tuple[PhaseSpec, ...]:
    """The phases with their durations read from a solved ``grid`` (shares of ``final_time``)."""
    durations = phase_durations(problem, grid, final_time)
    return tuple(dataclasses.replace(ph, duration=float(d)) for ph, d in zip(problem.phases, durations, strict=True))


def split_phases(problem: Problem, counts: np.ndarray) -> tuple[PhaseSpec, ...]:
    """The phases after their intervals are cut into ``counts`` (K,) pieces each."""
    index = phase_of(problem)
    return tuple(
        dataclasses.replace(ph, intervals=int(counts[index == p].sum())) for p, ph in enumerate(problem.phases)
    )
