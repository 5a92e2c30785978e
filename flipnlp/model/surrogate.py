"""Case 2: the learned aerodynamic surrogate in the dynamics (training is :mod:`flipnlp.training.fit`).

The surrogate enters the model as an :class:`SurrogateAero` aerodynamic model
(the same protocol as case 1's constant drag), so numpy, torch and CasADi all
evaluate the MLP through :func:`flipnlp.model.mlp.mlp_forward`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from flipnlp.case import CASES_DIR, DATA_DIR
from flipnlp.errors import InputError
from flipnlp.model.dynamics import moment_about_cg, with_crossflow
from flipnlp.model.mlp import MlpWeights, load_weights, mlp_forward

SURROGATE_DIR = DATA_DIR / "surrogate"  # the shipped weights and tables


@dataclass(frozen=True)
class SurrogateAero:
    """Aerodynamics from (CL, CD, CM) = MLP(sin α, cos α), non-dimensional.

    ``sin α`` and ``cos α`` come from the velocity and pitch directly (no
    atan2), with the regularised speed, so forces and their derivatives stay
    finite at rest. Lift acts along the velocity rotated +90°.

    Parameters
    ----------
    mlp : trained weights.
    force_factor : ½ ρ S_ref (non-dimensional).
    reference_length : L_ref of the moment coefficient (non-dimensional).
    ref_arm : distance from the CG to the moment reference point towards the nose.
    speed_floor : regularisation of ``|v|``.
    crossflow, axial_ratio : a correction towards a crossflow body on the force scale ½ ρ S_ref (0, 0: the
        network alone; :func:`~flipnlp.model.dynamics.crossflow_correction`).
    """

    mlp: MlpWeights
    force_factor: float
    reference_length: float
    ref_arm: float
    speed_floor: float
    crossflow: float = 0.0
    axial_ratio: float = 0.0
    factor_field: ClassVar[str] = "force_factor"

    def coefficients(self, x, ops):
        theta, vx, vy = x[2], x[3], x[4]
        speed = ops.sqrt(vx * vx + vy * vy + self.speed_floor**2)
        c, s = ops.cos(theta), ops.sin(theta)
        cos_a = (vx * c + vy * s) / speed
        sin_a = (vy * c - vx * s) / speed
        return mlp_forward(self.mlp, sin_a, cos_a, ops), speed

    def __call__(self, x, ops):
        (cl, cd, cm), speed = self.coefficients(x, ops)
        vx, vy = x[3], x[4]
        k = self.force_factor * speed
        fx = k * (-cd * vx - cl * vy)
        fy = k * (-cd * vy + cl * vx)
        fx, fy = with_crossflow(self, self.force_factor, fx, fy, x, speed, ops)
        moment = k * speed * self.reference_length * cm + moment_about_cg(x[2], self.ref_arm, fx, fy, ops)
        return fx, fy, moment


def resolve_weights_dir(weights: str, case_source: str = "") -> Path:
    """A case's ``aero.weights`` path: absolute, or relative to the case file's folder."""
    path = Path(weights)
    if path.is_absolute():
        return path
    base = Path(case_source).parent if case_source else CASES_DIR
    return (base / path).resolve()


def surrogate_aero(case, scales, rho_nd: float, speed_floor: float) -> SurrogateAero:
    """Build the case-2 aerodynamic model from the case's ``[aero]`` table."""
    a, L = case.aero, scales.length_m
    weights, meta = load_weights(resolve_weights_dir(a.weights, case.source))
    for key in ("reference_area_m2", "reference_length_m", "moment_ref_from_nose_m"):
        trained = meta.get("table", {}).get(key)
        if trained is not None and not np.isclose(trained, getattr(a, key)):
            raise InputError(f"aero.{key}: {getattr(a, key)} disagrees with the surrogate's training table ({trained})")
    return SurrogateAero(
        mlp=weights,
        force_factor=0.5 * rho_nd * a.reference_area_m2 / L**2,
        reference_length=a.reference_length_m / L,
        ref_arm=(case.vehicle.cg_from_nose_m - a.moment_ref_from_nose_m) / L,
        speed_floor=speed_floor,
    )


def predict(weights: MlpWeights, alpha_deg: np.ndarray) -> np.ndarray:
    """Surrogate (CL, CD, CM) at ``alpha_deg``, shape (3, N)."""
    a = np.radians(np.asarray(alpha_deg, float))
    return np.stack(mlp_forward(weights, np.sin(a), np.cos(a)))
