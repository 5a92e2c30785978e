"""The truth a closed-loop run flies: the vehicle and the air as they are, not as the planner believes.

A run's disturbances (:class:`Draw`) are drawn from the case's ``[disturbance]``
table. Their constant part (I_sp, actuator time constant, initial mass and
state, the aerodynamic model and its factor) makes a *truth case*, an ordinary
case file; their time-varying part (thrust factor, gusts) is held constant over
each flown *segment*. On top, the case's ``[truth]`` table gives the truth
physics the planner does not have (docs/model.md, "The truth"): the engine's
throttle follows its command with a first-order lag (a ninth state, the
achieved throttle), the gimbal's slew rate is limited, the air thins with
altitude (exponential atmosphere) and the steady wind grows with height (power
law). A segment is integrated with the verifier's adaptive integrator (DOP853,
``rtol = 1e-10``) and stops at *ground contact*, the first instant the path
reaches the pad's height: the flight ends there, and the touchdown is judged
there. The truth case, the draw and the list of segments are all it takes to
re-fly a run (:func:`refly`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from flipnlp.case import Case, load_case
from flipnlp.model.backends import scalar_ops
from flipnlp.model.dynamics import dynamics
from flipnlp.problem import Problem, build_problem
from flipnlp.sections import ConstantDragAero
from flipnlp.studies.dispersions import DISPERSIONS, initial_half_widths, offset_initial
from flipnlp.verification import ATOL, RTOL

NAV_AXES = ("x_m", "y_m", "pitch_deg", "vx_mps", "vy_mps", "pitch_rate_degps")
"""The navigation's read states, as the bias of a :class:`Draw` names them (SI, degrees)."""
SEGMENT_FIELDS = ("t_start_s", "t_end_s", "throttle", "gimbal_cmd_deg", "thrust_factor", "gust_x_mps", "gust_y_mps")


@dataclass(frozen=True)
class Draw:
    """One run's disturbances (SI, degrees; relative errors as fractions).

    ``gust_mps`` holds one ``(x, y)`` gust velocity per ``gust_step_s``, from t = 0.
    """

    thrust_bias: float
    thrust_drift_per_s: float
    gimbal_misalignment_deg: float
    gimbal_time_constant: float
    aero_factor: float
    wind_mps: float
    isp: float
    mass_kg: float
    initial: dict
    gust_step_s: float
    gust_mps: tuple
    nav_seed: int
    nav_bias: dict  # the navigation's constant error per read state (:data:`NAV_AXES`), SI and degrees

    def scalars(self) -> dict:
        """The draw without the gust series (for rows and tables)."""
        out = dataclasses.asdict(self)
        gusts = np.asarray(self.gust_mps, float).reshape(-1, 2)
        out.pop("gust_mps")
        out.update({f"nav_bias_{name}": value for name, value in out.pop("nav_bias").items()})
        out.update(out.pop("initial"))
        out["gust_rms_mps"] = float(np.sqrt(np.mean(gusts**2))) if gusts.size else 0.0
        return out


def draw_disturbances(case: Case, rng: np.random.Generator, scale: float = 1.0) -> Draw:
    """Draw one run's disturbances from ``case.disturbance`` (every spread times ``scale``).

    Biases are uniform in ``±`` their half-width; the gusts are a first-order
    Gauss–Markov sequence with the table's standard deviation and correlation
    time, sampled every ``gust_step_s`` over ``time.final_time_max_s``.
    """
    d = case.disturbance

    def uniform(half_width: float) -> float:
        return float(rng.uniform(-1.0, 1.0) * half_width * scale)

    scalars = {
        name: uniform(getattr(d, name))
        for name in (
            "thrust_bias",
            "thrust_drift_per_s",
            "gimbal_misalignment_deg",
            "gimbal_time_constant",
            "aero_factor",
            "wind_mps",
            "isp",
            "mass_kg",
        )
    }
    offsets = rng.uniform(-1.0, 1.0, len(DISPERSIONS)) * initial_half_widths(case) * d.initial_state * scale
    steps = math.ceil(case.time.final_time_max_s / d.gust_step_s) + 1
    a = math.exp(-d.gust_step_s / d.gust_time_constant_s)
    sigma = d.gust_mps * scale
    gusts = np.empty((steps, 2))
    gusts[0] = rng.normal(0.0, sigma, 2)
    for n in range(1, steps):
        gusts[n] = a * gusts[n - 1] + math.sqrt(1.0 - a * a) * rng.normal(0.0, sigma, 2)
    nav_seed = int(rng.integers(2**31))
    pos, vel, pitch, rate = (
        d.nav_position_bias_m,
        d.nav_velocity_bias_mps,
        d.nav_pitch_bias_deg,
        d.nav_pitch_rate_bias_degps,
    )
    bias = rng.uniform(-1.0, 1.0, len(NAV_AXES)) * np.array([pos, pos, pitch, vel, vel, rate]) * scale
    return Draw(
        **scalars,
        initial=dict(zip(DISPERSIONS, offsets.tolist(), strict=True)),
        gust_step_s=d.gust_step_s,
        gust_mps=tuple(map(tuple, gusts.tolist())),
        nav_seed=nav_seed,
        nav_bias=dict(zip(NAV_AXES, bias.tolist(), strict=True)),
    )


def zero_draw(case: Case) -> Draw:
    """No disturbance at all: the truth is the planner's model."""
    return draw_disturbances(case, np.random.default_rng(0), scale=0.0)


def truth_case(case: Case, draw: Draw) -> Case:
    """The constant part of the truth as a case: I_sp, T_d, initial mass and state, aerodynamic model.

    The aerodynamic factor is applied by :func:`truth_problem` (a surrogate's reference area is fixed
    by its training table).
    """
    v = case.vehicle
    vehicle = dataclasses.replace(
        v,
        isp_s=v.isp_s * (1.0 + draw.isp),
        gimbal_time_constant_s=v.gimbal_time_constant_s * (1.0 + draw.gimbal_time_constant),
        mass_wet_kg=v.mass_wet_kg + draw.mass_kg,
    )
    aero = case.aero
    if case.disturbance.truth_aero:
        other = load_case(case.disturbance.truth_aero)
        aero = other.aero
        if not isinstance(aero, ConstantDragAero):
            from flipnlp.model.surrogate import resolve_weights_dir

            aero = dataclasses.replace(aero, weights=str(resolve_weights_dir(aero.weights, other.source)))
    initial = offset_initial(case.initial, draw.initial)
    return dataclasses.replace(case, name=f"{case.name}-truth", vehicle=vehicle, aero=aero, initial=initial)


def truth_problem(case: Case, aero_factor: float) -> Problem:
    """The truth case scaled, with every aerodynamic force and moment times ``1 + aero_factor``."""
    problem = build_problem(case)
    aero = problem.params.aero
    scaled = dataclasses.replace(aero, **{aero.factor_field: getattr(aero, aero.factor_field) * (1.0 + aero_factor)})
    return dataclasses.replace(problem, params=dataclasses.replace(problem.params, aero=scaled))


@dataclass(frozen=True)
class Physics:
    """The ``[truth]`` table and the draw's steady wind and misalignment, non-dimensional, for one problem."""

    throttle_time_constant: float  # 0: the engine follows its command at once
    gimbal_rate_max: float  # 0: no limit
    pad_y: float
    pad_altitude_m: float
    density_scale_height_m: float  # 0: the planner's constant density
    wind_mps: float  # steady horizontal wind at the reference height [m/s]
    wind_reference_height_m: float
    wind_shear_exponent: float
    misalignment_rad: float

    @classmethod
    def of(cls, case: Case, problem: Problem, wind_mps: float, misalignment_deg: float) -> Physics:
        """``case.truth`` for ``problem``'s scales, with a draw's steady wind [m/s] and gimbal misalignment [deg]."""
        tr, s = case.truth, problem.scales
        return cls(
            throttle_time_constant=tr.throttle_time_constant_s / s.time_s,
            gimbal_rate_max=math.radians(tr.gimbal_rate_max_degps) * s.time_s,
            pad_y=problem.target[1],
            pad_altitude_m=tr.pad_altitude_m,
            density_scale_height_m=tr.density_scale_height_m,
            wind_mps=wind_mps,
            wind_reference_height_m=tr.wind_reference_height_m,
            wind_shear_exponent=tr.wind_shear_exponent,
            misalignment_rad=math.radians(misalignment_deg),
        )

    @property
    def uniform_air(self) -> bool:
        """Whether density and steady wind are the same at every height."""
        return self.density_scale_height_m == 0.0 and self.wind_shear_exponent == 0.0

    def steady_wind_mps(self, height_m: float) -> float:
        """The steady wind at ``height_m`` above the pad [m/s]: power law, zero at the pad."""
        if self.wind_shear_exponent == 0.0:
            return self.wind_mps
        return self.wind_mps * (max(height_m, 0.0) / self.wind_reference_height_m) ** self.wind_shear_exponent

    def density_ratio(self, height_m: float) -> float:
        """Air density at ``height_m`` above the pad over the planner's (sea-level) density [-]."""
        if self.density_scale_height_m == 0.0:
            return 1.0
        return math.exp(-(self.pad_altitude_m + max(height_m, 0.0)) / self.density_scale_height_m)


def truth_rhs(problem: Problem, physics: Physics, segment: dict):
    """``f(t, z)`` for ``solve_ivp`` on ``z`` = (the 8 states, the achieved throttle), non-dimensional."""
    s, base = problem.scales, problem.params
    params = dataclasses.replace(base, thrust_max=base.thrust_max * segment["thrust_factor"])
    aero, field = base.aero, base.aero.factor_field
    factor = getattr(aero, field)
    gust_x, gust_y = segment["gust_x_mps"], segment["gust_y_mps"]
    throttle_cmd = segment["throttle"]
    gimbal = math.radians(segment["gimbal_cmd_deg"]) + physics.misalignment_rad
    tau, rate = physics.throttle_time_constant, physics.gimbal_rate_max

    def air_at(height_m: float):  # the model's parameters in the air at ``height_m`` above the pad
        return dataclasses.replace(
            params,
            aero=dataclasses.replace(aero, **{field: factor * physics.density_ratio(height_m)}),
            wind_x=(physics.steady_wind_mps(height_m) + gust_x) / s.velocity_mps,
            wind_y=gust_y / s.velocity_mps,
        )

    uniform = air_at(0.0) if physics.uniform_air else None  # built once: the air does not change with height

    def rhs(_t, z):
        x = z[:8].tolist()
        air = uniform if uniform is not None else air_at((x[1] - physics.pad_y) * s.length_m)
        dx = list(dynamics(x, [float(z[8]), gimbal], air, scalar_ops))
        if rate:
            dx[7] = min(max(dx[7], -rate), rate)
        dx.append((throttle_cmd - z[8]) / tau if tau else 0.0)
        return dx

    return rhs


def integrate_segment(problem: Problem, physics: Physics, z: np.ndarray, segment: dict) -> tuple[np.ndarray, float]:
    """Fly one segment (a dict of :data:`SEGMENT_FIELDS`, SI) from ``z`` (9 states, non-dimensional).

    Returns the state at its end and that end [s]: the segment's own, or the ground contact inside it.
    """
    s = problem.scales
    if not physics.throttle_time_constant:
        z = np.append(z[:8], segment["throttle"])  # the engine is at its command at once
    duration = (segment["t_end_s"] - segment["t_start_s"]) / s.time_s
    if duration <= 0.0:
        return z, segment["t_end_s"]

    def contact(_t, zz):
        return zz[1] - physics.pad_y

    contact.terminal, contact.direction = True, -1.0
    events = contact if z[1] > physics.pad_y else None
    sol = solve_ivp(truth_rhs(problem, physics, segment), (0.0, duration), z, method="DOP853", rtol=RTOL,
                    atol=ATOL, events=events)  # fmt: skip
    if not sol.success:
        return np.full_like(z, np.nan), segment["t_end_s"]
    end = segment["t_end_s"] if sol.status == 0 else segment["t_start_s"] + float(sol.t[-1]) * s.time_s
    return sol.y[:, -1], end


class Truth:
    """The vehicle a run flies: its truth case and physics, plus the draw's time-varying thrust factor and gusts.

    Its state is the planner's 8 plus the achieved throttle (:attr:`z0`); :meth:`fly` integrates one segment.
    """

    def __init__(self, case: Case, draw: Draw):
        self.draw = draw
        self.case = truth_case(case, draw)
        self.problem = truth_problem(self.case, draw.aero_factor)
        self.physics = Physics.of(self.case, self.problem, draw.wind_mps, draw.gimbal_misalignment_deg)
        self._gusts = np.asarray(draw.gust_mps, float).reshape(-1, 2)

    @property
    def z0(self) -> np.ndarray:
        """The initial state: the planner's 8, and the achieved throttle (NaN: at the first command)."""
        return np.append(self.problem.x0, np.nan)

    def thrust_factor(self, t_s: float) -> float:
        """Thrust over its nominal value at ``t_s`` [-]."""
        return 1.0 + self.draw.thrust_bias + self.draw.thrust_drift_per_s * t_s

    def gust_mps(self, t_s: float) -> tuple[float, float]:
        """The gust sample holding at ``t_s`` [m/s]."""
        n = min(int(t_s / self.draw.gust_step_s + 1e-9), len(self._gusts) - 1)
        return float(self._gusts[n, 0]), float(self._gusts[n, 1])

    def gust_times(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Times in ``(t0, t1)`` where the gust sample changes [s]."""
        step = self.draw.gust_step_s
        first = math.floor(t0_s / step + 1e-9) + 1
        times = np.arange(first, math.ceil(t1_s / step - 1e-9)) * step
        return times[(times > t0_s + 1e-9) & (times < t1_s - 1e-9)]

    def segment(self, t0_s: float, t1_s: float, command: np.ndarray) -> dict:
        """A segment from ``t0`` to ``t1`` [s] with ``command`` = (throttle, gimbal [rad]) held."""
        mid = 0.5 * (t0_s + t1_s)
        gx, gy = self.gust_mps(mid)
        return {
            "t_start_s": t0_s,
            "t_end_s": t1_s,
            "throttle": float(command[0]),
            "gimbal_cmd_deg": math.degrees(float(command[1])),
            "thrust_factor": self.thrust_factor(mid),
            "gust_x_mps": gx,
            "gust_y_mps": gy,
        }

    def fly(self, z: np.ndarray, segment: dict) -> tuple[np.ndarray, float]:
        """Integrate one segment from ``z``: ``(the state at its end, that end [s])``, ended early by contact."""
        if np.isnan(z[8]):
            z = np.append(z[:8], segment["throttle"])
        return integrate_segment(self.problem, self.physics, z, segment)


def refly(record: dict) -> np.ndarray:
    """Re-fly a saved flight from its own data: the truth case (TOML), the draw and the segments.

    ``record`` is one method's entry of a saved run (:mod:`flipnlp.studies.closed_loop.study`)
    together with the run's ``truth_case_toml`` and ``draw`` (its ``aero_factor``,
    ``wind_mps`` and ``gimbal_misalignment_deg`` are what the case does not hold); returns the SI
    states at the segment ends, (8, n_segments + 1).
    """
    import tomllib

    from flipnlp.case import parse_case

    case = parse_case(tomllib.loads(record["truth_case_toml"]), source="<saved run>")
    draw = record["draw"]
    problem = truth_problem(case, draw["aero_factor"])
    physics = Physics.of(case, problem, draw["wind_mps"], draw["gimbal_misalignment_deg"])
    segments = record["segments"]
    z = np.append(problem.x0, segments["throttle"][0])
    out = [z[:8]]
    for i in range(len(segments["t_start_s"])):
        z, _ = integrate_segment(problem, physics, z, {k: segments[k][i] for k in SEGMENT_FIELDS})
        out.append(z[:8])
    return np.array(out).T * problem.scales.state_si[:, None]
