"""The truth a closed-loop run flies: the vehicle as it is, not as the planner believes.

A run's disturbances (:class:`Draw`) are drawn from the case's ``[disturbance]``
table. Their constant part (I_sp, actuator time constant, initial mass and
state, the aerodynamic model and its factor) makes a *truth case*, an ordinary
case file; their time-varying part (thrust factor, wind) is held constant over
each flown *segment*. A segment is a stretch of time with one engine command,
one thrust factor and one wind, integrated with the verifier's adaptive
integrator (DOP853, ``rtol = 1e-10``). The truth case, the gimbal
misalignment and the list of segments are all it takes to re-fly a run
(:func:`refly`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from flipnlp.case import Case, load_case
from flipnlp.model.dynamics import ModelParams
from flipnlp.problem import Problem, build_problem
from flipnlp.sections import ConstantDragAero
from flipnlp.studies.dispersions import DISPERSIONS, initial_half_widths, offset_initial
from flipnlp.verification import ATOL, RTOL, held_rhs

SEGMENT_FIELDS = ("t_start_s", "t_end_s", "throttle", "gimbal_cmd_deg", "thrust_factor", "wind_x_mps", "wind_y_mps")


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

    def scalars(self) -> dict:
        """The draw without the gust series (for rows and tables)."""
        out = dataclasses.asdict(self)
        gusts = np.asarray(self.gust_mps, float).reshape(-1, 2)
        out.pop("gust_mps")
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
    return Draw(
        **scalars,
        initial=dict(zip(DISPERSIONS, offsets.tolist(), strict=True)),
        gust_step_s=d.gust_step_s,
        gust_mps=tuple(map(tuple, gusts.tolist())),
        nav_seed=int(rng.integers(2**31)),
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


def integrate_segment(problem: Problem, misalignment_rad: float, x: np.ndarray, segment: dict) -> np.ndarray:
    """The truth's non-dimensional state after one segment (a dict of :data:`SEGMENT_FIELDS`, SI)."""
    s = problem.scales
    base: ModelParams = problem.params
    params = dataclasses.replace(
        base,
        thrust_max=base.thrust_max * segment["thrust_factor"],
        wind_x=segment["wind_x_mps"] / s.velocity_mps,
        wind_y=segment["wind_y_mps"] / s.velocity_mps,
    )
    u = [segment["throttle"], math.radians(segment["gimbal_cmd_deg"]) + misalignment_rad]
    duration = (segment["t_end_s"] - segment["t_start_s"]) / s.time_s
    if duration <= 0.0:
        return x
    sol = solve_ivp(held_rhs(params, u), (0.0, duration), x, method="DOP853", rtol=RTOL, atol=ATOL)
    if not sol.success:
        return np.full_like(x, np.nan)
    return sol.y[:, -1]


class Truth:
    """The vehicle a run flies: its truth case plus the draw's time-varying thrust factor and wind."""

    def __init__(self, case: Case, draw: Draw):
        self.draw = draw
        self.case = truth_case(case, draw)
        self.problem = truth_problem(self.case, draw.aero_factor)
        self.misalignment_rad = math.radians(draw.gimbal_misalignment_deg)
        self._gusts = np.asarray(draw.gust_mps, float).reshape(-1, 2)

    def thrust_factor(self, t_s: float) -> float:
        """Thrust over its nominal value at ``t_s`` [-]."""
        return 1.0 + self.draw.thrust_bias + self.draw.thrust_drift_per_s * t_s

    def wind_mps(self, t_s: float) -> tuple[float, float]:
        """Wind (steady + the gust sample holding at ``t_s``) [m/s]."""
        n = min(int(t_s / self.draw.gust_step_s + 1e-9), len(self._gusts) - 1)
        return self.draw.wind_mps + self._gusts[n, 0], self._gusts[n, 1]

    def gust_times(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Times in ``(t0, t1)`` where the gust sample changes [s]."""
        step = self.draw.gust_step_s
        first = math.floor(t0_s / step + 1e-9) + 1
        times = np.arange(first, math.ceil(t1_s / step - 1e-9)) * step
        return times[(times > t0_s + 1e-9) & (times < t1_s - 1e-9)]

    def segment(self, t0_s: float, t1_s: float, command: np.ndarray) -> dict:
        """A segment from ``t0`` to ``t1`` [s] with ``command`` = (throttle, gimbal [rad]) held."""
        mid = 0.5 * (t0_s + t1_s)
        wx, wy = self.wind_mps(mid)
        return {
            "t_start_s": t0_s,
            "t_end_s": t1_s,
            "throttle": float(command[0]),
            "gimbal_cmd_deg": math.degrees(float(command[1])),
            "thrust_factor": self.thrust_factor(mid),
            "wind_x_mps": float(wx),
            "wind_y_mps": float(wy),
        }

    def fly(self, x: np.ndarray, segment: dict) -> np.ndarray:
        """Integrate one segment from the non-dimensional state ``x``."""
        return integrate_segment(self.problem, self.misalignment_rad, x, segment)


def refly(record: dict) -> np.ndarray:
    """Re-fly a saved flight from its own data: the truth case (TOML), misalignment and segments.

    ``record`` is one method's entry of a saved run (:mod:`flipnlp.studies.closed_loop.study`)
    together with the run's ``truth_case_toml`` and ``draw`` (its ``aero_factor`` and
    ``gimbal_misalignment_deg`` are what the case does not hold); returns the SI
    states at the segment ends, (8, n_segments + 1).
    """
    import tomllib

    from flipnlp.case import parse_case

    case = parse_case(tomllib.loads(record["truth_case_toml"]), source="<saved run>")
    problem = truth_problem(case, record["draw"]["aero_factor"])
    misalignment = math.radians(record["draw"]["gimbal_misalignment_deg"])
    segments = record["segments"]
    x = problem.x0.copy()
    out = [x]
    for i in range(len(segments["t_start_s"])):
        x = integrate_segment(problem, misalignment, x, {k: segments[k][i] for k in SEGMENT_FIELDS})
        out.append(x)
    return np.array(out).T * problem.scales.state_si[:, None]
