"""Case files: load, validate and describe one flip-landing problem in SI units.

A case file is TOML with the sections below; every key is required and no
other key is accepted, so a typo never silently falls back to a default. The
meaning and source of each value is in ``docs/model.md``.

Example
-------
>>> case = load_case("cases/case1.toml")          # doctest: +SKIP
>>> case = with_overrides(case, drag_coefficient=1.5, nodes=180)  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import tomllib
import typing
from dataclasses import dataclass, fields
from pathlib import Path

from flipnlp.errors import InputError
from flipnlp.sections import (
    Adam,
    ConstantDragAero,
    Disturbance,
    Environment,
    Flip,
    Guidance,
    Initial,
    Lqr,
    Numerics,
    Objective,
    PathConstraint,
    Phase,
    Ptr,
    Refine,
    Scaling,
    SurrogateAero,
    Sweep,
    Target,
    Time,
    Tolerance,
    Touchdown,
    TruthPhysics,
    Vehicle,
)

DATA_DIR = Path(str(importlib.resources.files("flipnlp") / "data"))  # cases/, surrogate/: package data (or links)
CASES_DIR = DATA_DIR / "cases"


@dataclass(frozen=True)
class Case:
    """One flip-landing problem, every value in SI units (angles in degrees)."""

    name: str
    vehicle: Vehicle
    environment: Environment
    aero: ConstantDragAero | SurrogateAero
    initial: Initial
    target: Target
    path: PathConstraint
    time: Time
    refine: Refine
    ptr: Ptr
    objective: Objective
    adam: Adam
    sweep: Sweep
    disturbance: Disturbance
    truth: TruthPhysics
    guidance: Guidance
    touchdown: Touchdown
    lqr: Lqr
    tolerance: Tolerance
    flip: Flip
    scaling: Scaling
    numerics: Numerics
    phase: tuple[Phase, ...] = ()  # the [[phase]] tables; none: one phase from [time] and [vehicle]
    source: str = ""

    def to_dict(self) -> dict:
        """Every parameter as loaded, SI, JSON-ready."""
        out = dataclasses.asdict(self)
        out.pop("source")
        return out


AERO_MODELS = {"constant-drag": ConstantDragAero, "surrogate": SurrogateAero}
_CASE_HINTS = typing.get_type_hints(Case)
SECTIONS = {f.name: _CASE_HINTS[f.name] for f in fields(Case) if f.name not in ("name", "aero", "phase", "source")}


def _number(value, key: str, kind: type) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise InputError(f"{key}: must be finite, got {value!r}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise InputError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    return float(value)


def _convert(value, key: str, annotation):
    if annotation is bool:
        if not isinstance(value, bool):
            raise InputError(f"{key}: expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise InputError(f"{key}: expected a string, got {value!r}")
        return value
    if typing.get_origin(annotation) is tuple:
        n = len(typing.get_args(annotation))
        if not isinstance(value, list) or len(value) != n:
            raise InputError(f"{key}: expected a list of {n} numbers, got {value!r}")
        return tuple(_number(v, key, float) for v in value)
    return _number(value, key, annotation)


def _section(cls, table, prefix: str):
    if not isinstance(table, dict):
        raise InputError(f"{prefix}: expected a table [{prefix}]")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    for key in table:
        if key not in names:
            raise InputError(f"{prefix}.{key}: unknown key")
    values = {}
    for name in names:
        if name not in table:
            raise InputError(f"{prefix}.{name}: missing key")
        values[name] = _convert(table[name], f"{prefix}.{name}", hints[name])
    return cls(**values)


QP_SOLVERS = ("clarabel", "piqp")
"""Who solves PTR's convex subproblems (``ptr.subproblem_solver``, :mod:`flipnlp.solvers.ptr`)."""

CHOICES = {"ptr.subproblem_solver": QP_SOLVERS}
"""The positive sections' string keys and the values each may take."""

MAY_BE_ZERO = ("lqr.throttle_reserve", "vehicle.gimbal_rate_max_degps")
"""The positive sections' keys that may also be 0 (no reserve; no servo limit)."""

SCALE_RANGE = (1e-6, 1e12)
"""Reference values (``[scaling]``, SI) the non-dimensionalisation can take: 1e154 m would overflow its cube."""


def _check(condition: bool, key: str, message: str) -> None:
    if not condition:
        raise InputError(f"{key}: {message}")


def _check_choice(value: str, key: str, choices: tuple[str, ...]) -> None:
    _check(value in choices, key, f"expected one of {', '.join(choices)}, got {value!r}")


def validate(case: Case) -> Case:
    """Refuse physically impossible values; return ``case`` unchanged otherwise."""
    v, t = case.vehicle, case.time
    sections = ("vehicle", "environment", "adam", "tolerance", "touchdown", "lqr", "flip", "scaling", "numerics")
    for prefix in (*sections, "refine", "ptr"):
        section = getattr(case, prefix)
        for f in fields(section):
            value = getattr(section, f.name)
            key = f"{prefix}.{f.name}"
            if key in MAY_BE_ZERO:
                _check(value >= 0, key, f"must be >= 0, got {value}")
            elif isinstance(value, str):
                _check_choice(value, key, CHOICES[key])
            elif not isinstance(value, bool):
                _check(value > 0, key, f"must be > 0, got {value}")
    for name in ("length_m", "velocity_mps", "mass_kg"):  # their squares and cubes must stay floating-point numbers
        value = getattr(case.scaling, name)
        _check(SCALE_RANGE[0] <= value <= SCALE_RANGE[1], f"scaling.{name}", f"must lie in [1e-6, 1e12], got {value}")
    for key, value in (
        ("objective.smoothness_weight_s", case.objective.smoothness_weight_s),
        ("objective.switch_altitude_weight", case.objective.switch_altitude_weight),
        ("path.max_below_target_m", case.path.max_below_target_m),
    ):
        _check(value >= 0, key, f"must be >= 0, got {value}")
    for key, value in (
        ("objective.fuel_reference_kg", case.objective.fuel_reference_kg),
        ("objective.switch_altitude_reference_m", case.objective.switch_altitude_reference_m),
    ):
        _check(value > 0, key, f"must be > 0, got {value}")
    sink, landing = case.path.max_vertical_speed_mps, case.target.velocity_mps[1]
    _check(sink >= landing, "path.max_vertical_speed_mps", f"must be >= target.velocity_mps[1] ({landing}), got {sink}")
    _check(v.mass_dry_kg < v.mass_wet_kg, "vehicle.mass_dry_kg", "must be below vehicle.mass_wet_kg")
    _check(v.throttle_min <= v.throttle_max, "vehicle.throttle_min", "must not exceed vehicle.throttle_max")
    _check(v.throttle_max <= 1.0, "vehicle.throttle_max", f"must be <= 1, got {v.throttle_max}")
    _check(v.gimbal_max_deg < 90.0, "vehicle.gimbal_max_deg", f"must be below 90, got {v.gimbal_max_deg}")
    for name in ("cg_from_nose_m", "engine_from_nose_m"):
        value = getattr(v, name)
        _check(0.0 <= value <= v.length_m, f"vehicle.{name}", f"must lie on the body [0, {v.length_m}] m")
    a = case.aero
    _check(a.reference_area_m2 > 0, "aero.reference_area_m2", f"must be > 0, got {a.reference_area_m2}")
    if isinstance(a, ConstantDragAero):
        _check(a.drag_coefficient > 0, "aero.drag_coefficient", f"must be > 0, got {a.drag_coefficient}")
        _check(0.0 <= a.cp_from_nose_m <= v.length_m, "aero.cp_from_nose_m", "must lie on the body")
    else:
        _check(a.reference_length_m > 0, "aero.reference_length_m", "must be > 0")
    _check(abs(case.initial.gimbal_deg) <= v.gimbal_max_deg, "initial.gimbal_deg", "exceeds vehicle.gimbal_max_deg")
    _check(t.final_time_s > 0, "time.final_time_s", f"must be > 0, got {t.final_time_s}")
    _check(
        0 < t.final_time_min_s <= t.final_time_s <= t.final_time_max_s,
        "time.final_time_min_s",
        "need 0 < final_time_min_s <= final_time_s <= final_time_max_s",
    )
    _check(t.nodes >= 2, "time.nodes", f"must be >= 2, got {t.nodes}")
    _check(t.rk4_substeps >= 1, "time.rk4_substeps", f"must be >= 1, got {t.rk4_substeps}")
    _check(1 <= t.collocation_degree <= 9, "time.collocation_degree", "must be in 1..9")
    interval_s = t.final_time_s / t.nodes  # a node window spans whole intervals (transcription.flip_window)
    if case.flip.enforce:
        limit = case.flip.max_time_s
        message = f"must be >= one control interval ({interval_s:.3g} s), got {limit}"
        _check(limit >= interval_s, "flip.max_time_s", message)
    _validate_closed_loop(case)
    _validate_phases(case)
    ad = case.adam
    _check(ad.lr_min <= ad.lr_max, "adam.lr_min", "must not exceed adam.lr_max")
    for name in ("beta1", "beta2"):
        _check(getattr(ad, name) < 1.0, f"adam.{name}", "must be < 1")
    return case


def _validate_phases(case: Case) -> None:
    """The ``[[phase]]`` tables: each one's numbers, and together the case's grid and time bounds."""
    if not case.phase:
        return
    t = case.time
    for i, ph in enumerate(case.phase, start=1):
        key = f"phase[{i}]"
        _check(ph.intervals >= 1, f"{key}.intervals", f"must be >= 1, got {ph.intervals}")
        _check(ph.duration_min_s > 0, f"{key}.duration_min_s", f"must be > 0, got {ph.duration_min_s}")
        _check(ph.duration_min_s <= ph.duration_s <= ph.duration_max_s, f"{key}.duration_s",
               f"need duration_min_s <= duration_s <= duration_max_s, got {ph.duration_min_s}, {ph.duration_s}, "
               f"{ph.duration_max_s}")  # fmt: skip
        _check(ph.engines > 0, f"{key}.engines", f"must be > 0, got {ph.engines}")
        _check(ph.isp_s > 0, f"{key}.isp_s", f"must be > 0, got {ph.isp_s}")
        _check(0 < ph.gimbal_max_deg < 90, f"{key}.gimbal_max_deg", f"must lie in (0, 90), got {ph.gimbal_max_deg}")
        _check_non_negative(ph, key, ("gimbal_rate_max_degps", "tilt_max_deg", "glide_slope_deg"))
        _check(ph.glide_slope_deg < 90, f"{key}.glide_slope_deg", f"must be below 90, got {ph.glide_slope_deg}")
    names = [ph.name for ph in case.phase]
    _check(len(set(names)) == len(names), "phase.name", f"must differ between phases, got {names}")
    intervals = sum(ph.intervals for ph in case.phase)
    _check(t.nodes == intervals, "time.nodes", f"must equal the phases' intervals ({intervals}), got {t.nodes}")
    total = sum(ph.duration_s for ph in case.phase)
    _check(math.isclose(t.final_time_s, total, rel_tol=1e-9), "time.final_time_s",
           f"must equal the phases' durations ({total:g} s), got {t.final_time_s:g}")  # fmt: skip
    low, high = sum(ph.duration_min_s for ph in case.phase), sum(ph.duration_max_s for ph in case.phase)
    _check(low <= t.final_time_max_s and high >= t.final_time_min_s, "phase.duration_min_s",
           f"the phases' durations [{low:g}, {high:g}] s miss time's bounds "
           f"[{t.final_time_min_s:g}, {t.final_time_max_s:g}] s")  # fmt: skip
    first = case.phase[0]
    _check(
        abs(case.initial.gimbal_deg) <= first.gimbal_max_deg, "initial.gimbal_deg", "exceeds phase[1].gimbal_max_deg"
    )
    tilt = abs(case.initial.pitch_deg - first.tilt_about_deg)
    _check(first.tilt_max_deg == 0 or tilt <= first.tilt_max_deg, "phase[1].tilt_max_deg",
           f"the initial pitch is {tilt:g} deg from tilt_about_deg, outside the tilt limit")  # fmt: skip


def _check_non_negative(section, prefix: str, names) -> None:
    for name in names:
        value = getattr(section, name)
        _check(value >= 0, f"{prefix}.{name}", f"must be >= 0, got {value}")


def _validate_closed_loop(case: Case) -> None:
    d, g, v = case.disturbance, case.guidance, case.vehicle
    _check_non_negative(d, "disturbance", [f.name for f in fields(d) if f.name != "truth_aero"])
    for name in ("gust_time_constant_s", "gust_step_s"):
        _check(getattr(d, name) > 0, f"disturbance.{name}", f"must be > 0, got {getattr(d, name)}")
    for name in ("thrust_bias", "gimbal_time_constant", "aero_factor", "isp"):
        _check(getattr(d, name) < 1, f"disturbance.{name}", f"a relative spread must be < 1, got {getattr(d, name)}")
    _check_non_negative(case.truth, "truth", [f.name for f in fields(case.truth)])
    _check(case.truth.wind_reference_height_m > 0, "truth.wind_reference_height_m", "must be > 0")
    _check(g.replan_every_s > 0, "guidance.replan_every_s", f"must be > 0, got {g.replan_every_s}")
    _check(g.max_iterations >= 1, "guidance.max_iterations", f"must be >= 1, got {g.max_iterations}")
    for name, choices in (("solver", GUIDANCE_SOLVERS), ("tracking", TRACKING_MODES)):
        _check_choice(getattr(g, name), f"guidance.{name}", choices)
    _check(g.ptr_iterations >= 1, "guidance.ptr_iterations", f"must be >= 1, got {g.ptr_iterations}")
    _check(g.ptr_max_iterations >= g.ptr_iterations, "guidance.ptr_max_iterations",
           f"must be >= guidance.ptr_iterations ({g.ptr_iterations}), got {g.ptr_max_iterations}")  # fmt: skip
    _check(g.ptr_iterations_per_s > 0, "guidance.ptr_iterations_per_s", f"must be > 0, got {g.ptr_iterations_per_s}")
    share = g.reserve_attempt_intervals
    _check(share > 0, "guidance.reserve_attempt_intervals", f"must be > 0, got {share}")
    for key in ("ptr_trust_region_weight", "ptr_final_trust_region_weight"):
        _check(getattr(g, key) > 0, f"guidance.{key}", f"must be > 0, got {getattr(g, key)}")
    _check_non_negative(g, "guidance", ("latency_intervals", "solver_iterations_per_s", "flyout_s", "retime_guess_s",
                                        "retime_guess_fraction",
                                        "estimation_drift", "estimation_aero_drift", "alternative_sigmas",
                                        "upright_final_s", "upright_pitch_deg", "upright_pitch_rate_degps",
                                        "engine_time_constant_s", "throttle_rate_max_per_s", "throttle_effort_weight",
                                        "density_scale_height_m", "gimbal_rate_max_degps", "final_box_s",
                                        "gate_height_m", "descent_hold_s", "descent_hover_max_s", "gate_throttle_band",
                                        "reserve_halvings", "gimbal_trim_prior_deg", "approach_floor_mps",
                                        "approach_floor_s", "fuel_reserve_kg", "ptr_final_s",
                                        "replan_budget_intervals"))  # fmt: skip
    _check(g.approach_floor_mps == 0 or g.approach_floor_s > 0, "guidance.approach_floor_s",
           "must be > 0 when guidance.approach_floor_mps > 0 (the stretch the floor slopes over)")  # fmt: skip
    _check(g.gate_throttle_band == 0 or g.upright_final_s > 0, "guidance.gate_throttle_band",
           "needs guidance.upright_final_s > 0 (the stretch it holds)")  # fmt: skip
    fraction = g.final_box_fraction
    _check(0 < fraction <= 1, "guidance.final_box_fraction", f"must be in (0, 1], got {fraction}")
    _check(g.final_box_s == 0 or g.solver == "ipopt", "guidance.final_box_s",
           'needs guidance.solver = "ipopt" (PTR aims at the exact target)')  # fmt: skip
    lead_s = g.latency_intervals * g.replan_every_s
    _check(g.flyout_s > lead_s, "guidance.flyout_s", f"must exceed the latency ({lead_s:g} s), got {g.flyout_s}")
    _check(not g.handover_below_gate or g.descent_hold_s > 0, "guidance.handover_below_gate",
           "needs guidance.descent_hold_s > 0 (the descent it hands over to)")  # fmt: skip
    calm = g.descent_calm_fraction
    _check(0 <= calm <= 1, "guidance.descent_calm_fraction", f"must be in [0, 1] (of the envelope), got {calm}")
    shape = g.estimation_shape_prior
    _check(0 <= shape <= 1, "guidance.estimation_shape_prior", f"must be in [0, 1] (the blend's range), got {shape}")
    for name in ("estimation_prior", "estimation_wind_mps", "estimation_noise_mps", "estimation_noise_kg",
                 "nav_accel_noise_mps2", "nav_angular_accel_noise_degps2", "nav_mass_flow_noise_kgps",
                 "gate_speed_mps", "descent_position_m", "descent_velocity_mps", "descent_gimbal_deg",
                 "gimbal_trim_noise_deg"):  # fmt: skip
        _check(getattr(g, name) > 0, f"guidance.{name}", f"must be > 0, got {getattr(g, name)}")
    for key, reserve in (
        ("guidance.thrust_reserve", g.thrust_reserve),
        ("lqr.throttle_reserve", case.lqr.throttle_reserve),
    ):
        _check(0 <= reserve < v.throttle_max - v.throttle_min, key,
               f"must be in [0, throttle_max - throttle_min), got {reserve}")  # fmt: skip


def parse_case(data: dict, source: str = "<dict>") -> Case:
    """Build and validate a :class:`Case` from a parsed TOML table."""
    known = set(SECTIONS) | {"name", "aero"}
    for key in data:
        if key not in known | {"phase"}:
            raise InputError(f"{key}: unknown key")
    for key in sorted(known):
        if key not in data:
            raise InputError(f"{key}: missing key")
    tables = data.get("phase", [])
    if not isinstance(tables, list):
        raise InputError("phase: expected an array of tables [[phase]]")
    phases = tuple(_section(Phase, table, f"phase[{i + 1}]") for i, table in enumerate(tables))
    name = _convert(data["name"], "name", str)
    aero_table = data["aero"]
    if not isinstance(aero_table, dict):
        raise InputError("aero: expected a table [aero]")
    model = aero_table.get("model")
    if not isinstance(model, str) or model not in AERO_MODELS:
        raise InputError(f"aero.model: expected one of {sorted(AERO_MODELS)}, got {model!r}")
    sections = {key: _section(cls, data[key], key) for key, cls in SECTIONS.items()}
    aero = _section(AERO_MODELS[model], aero_table, "aero")
    return validate(Case(name=name, aero=aero, phase=phases, source=source, **sections))


SHIPPED_CASES = ("1", "2", "3")


def resolve_case_path(case: str | Path) -> Path:
    """Map ``1``/``2`` to the shipped case files; anything else is a path.

    Raises
    ------
    InputError
        A number that is not a shipped case.
    """
    text = str(case)
    if text in SHIPPED_CASES:
        return CASES_DIR / f"case{text}.toml"
    if text.isdigit():
        shipped = f"{', '.join(SHIPPED_CASES[:-1])} or {SHIPPED_CASES[-1]}"
        raise InputError(f"`case`: {text} is not a shipped case: use {shipped}, or a TOML path")
    return Path(text)


def load_case(case: str | Path) -> Case:
    """Load a case by number (``1``, ``2``) or by TOML path.

    Raises
    ------
    InputError
        One-line reason naming the bad key, for any malformed input.
    """
    path = resolve_case_path(case)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"case file {path}: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"case file {path}: invalid TOML ({exc})") from None
    return parse_case(data, source=str(path))


GUIDANCE_SOLVERS = ("ipopt", "ptr")
"""Who re-solves in flight (``guidance.solver``): the NLP by Ipopt, or by successive convexification."""

TRACKING_MODES = ("off", "stale", "always")
"""Which plans get the tracking feedback (``guidance.tracking``): none, those flown on past their first
interval, or every plan (:mod:`flipnlp.studies.closed_loop.tracking`)."""

SETTABLE = ("disturbance", "truth", "guidance", "touchdown", "lqr", "ptr")
"""Sections whose keys ``flipnlp closed-loop --set SECTION.KEY=VALUE`` may change."""


def with_settings(case: Case, settings: list[str]) -> Case:
    """Apply ``SECTION.KEY=VALUE`` assignments (VALUE in TOML syntax; bare words are strings), validated.

    Raises
    ------
    InputError
        A malformed assignment, a section outside :data:`SETTABLE`, an unknown key or a bad value.
    """
    for text in settings:
        name, sep, value = text.partition("=")
        section, _, key = name.strip().partition(".")
        if not sep or not key:
            raise InputError(f"`settings`: expected SECTION.KEY=VALUE, got {text!r}")
        if section not in SETTABLE:
            raise InputError(f"`settings` {name}: only {', '.join(SETTABLE)} keys can be set")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()
        table = dataclasses.asdict(getattr(case, section))
        if key not in table:
            raise InputError(f"{section}.{key}: unknown key")
        if typing.get_type_hints(SECTIONS[section])[key] is str and not isinstance(parsed, str):
            parsed = value.strip()  # truth_aero=2 names a case, not a number
        table[key] = parsed
        case = dataclasses.replace(case, **{section: _section(SECTIONS[section], table, section)})
    return validate(case)


def with_overrides(
    case: Case,
    *,
    drag_coefficient: float | None = None,
    nodes: int | None = None,
    max_flip_time: float | None = None,
    final_time: float | None = None,
) -> Case:
    """Return a copy with these overrides applied and validated (``max_flip_time`` [s] also enforces it,
    ``final_time`` [s] is the fixed t_f); an error names the override (```nodes`: must be >= 2``), not the
    case-file key it sets."""
    if drag_coefficient is not None:
        if not isinstance(case.aero, ConstantDragAero):
            raise InputError("`drag_coefficient`: only constant-drag cases have a drag coefficient")
        value = _number(drag_coefficient, "`drag_coefficient`", float)
        case = dataclasses.replace(case, aero=dataclasses.replace(case.aero, drag_coefficient=value))
    if nodes is not None:
        if case.phase:
            raise InputError("`nodes`: a phased case sets its intervals per [[phase]]")
        value = _number(nodes, "`nodes`", int)
        case = dataclasses.replace(case, time=dataclasses.replace(case.time, nodes=value))
    if final_time is not None:
        if case.phase:
            raise InputError("`final_time`: a phased case sets its durations per [[phase]]")
        value = _number(final_time, "`final_time`", float)
        low, high = case.time.final_time_min_s, case.time.final_time_max_s
        bounds = f"must lie in the case's bounds [{low:g}, {high:g}] s, got {value:g}"
        _check(low <= value <= high, "`final_time`", bounds)
        case = dataclasses.replace(case, time=dataclasses.replace(case.time, final_time_s=value))
    if max_flip_time is not None:
        value = _number(max_flip_time, "`max_flip_time`", float)
        case = dataclasses.replace(case, flip=dataclasses.replace(case.flip, max_time_s=value, enforce=True))
    try:
        return validate(case)
    except InputError as exc:
        message = str(exc).replace("aero.drag_coefficient", "`drag_coefficient`").replace("time.nodes", "`nodes`")
        raise InputError(message.replace("flip.max_time_s", "`max_flip_time`")) from None
