"""Labelled ablations of the closed loop: the case file's realism switched off, one named part at a time.

The case files fly what #29 calls realistic: one interval of compute latency, navigation errors and
physics the planner does not have (docs/model.md, "Latency", "Navigation", "The truth"). An ablation
is a named list of ``SECTION.KEY=VALUE`` settings applied before ``--set``; a study says in its title
line what it flew (:func:`realism_text`), and its manifest holds the case.
"""

from __future__ import annotations

import dataclasses

from flipnlp.case import Case, with_settings
from flipnlp.errors import InputError
from flipnlp.sections import Disturbance

NAVIGATION_KEYS = tuple(f.name for f in dataclasses.fields(Disturbance) if f.name.startswith("nav_"))
"""``[disturbance]``'s navigation errors: white noise and bias of position, velocity, pitch and rate."""
TRUTH_PHYSICS_KEYS = ("throttle_time_constant_s", "gimbal_rate_max_degps", "density_scale_height_m",
                      "wind_shear_exponent")  # fmt: skip
"""``[truth]``'s physics the planner does not have: engine lag, gimbal slew limit, thinning air, wind shear."""
GUIDANCE_MODEL_KEYS = ("engine_time_constant_s", "density_scale_height_m", "gimbal_rate_max_degps",
                       "gate_throttle_band")  # fmt: skip
"""``[guidance]``'s models of those physics (and the gate's steady throttle the engine's lag asks for)."""

ABLATIONS: dict[str, tuple[str, ...]] = {
    "zero-latency": ("guidance.latency_intervals=0",),
    "perfect-navigation": tuple(f"disturbance.{key}=0" for key in NAVIGATION_KEYS),
    "planner-truth": tuple(f"truth.{key}=0" for key in TRUTH_PHYSICS_KEYS)
    + tuple(f"guidance.{key}=0" for key in GUIDANCE_MODEL_KEYS),
}
"""Each ablation's settings: ``zero-latency`` flies each plan from its measurement's instant,
``perfect-navigation`` lets the guidance read the truth (mass included), ``planner-truth`` integrates
the planner's own equations (no engine lag, slew limit, thinning air or shear) and takes the
guidance's models of them out."""


def with_ablations(case: Case, names: list[str] | tuple[str, ...]) -> Case:
    """``case`` with the named :data:`ABLATIONS` applied in turn (an unknown name: ``InputError``)."""
    for name in names:
        if name not in ABLATIONS:
            raise InputError(f"--ablation: unknown {name!r}; one of {', '.join(ABLATIONS)}")
        case = with_settings(case, list(ABLATIONS[name]))
    return case


def realism_text(case: Case) -> str:
    """What a study's navigation and truth have, for its title: ``navigation errors, truth physics``, or
    ``perfect navigation`` and ``the planner's physics`` where they are off."""
    noisy = any(getattr(case.disturbance, key) > 0 for key in NAVIGATION_KEYS)
    physics = any(getattr(case.truth, key) > 0 for key in TRUTH_PHYSICS_KEYS)
    return (f"{'navigation errors' if noisy else 'perfect navigation'}, "
            f"{'truth physics' if physics else 'the planner’s physics'}")  # fmt: skip
