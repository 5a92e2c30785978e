"""Case 2: the learned aerodynamic surrogate in the dynamics, and its training.

The surrogate enters the model as an :class:`SurrogateAero` aerodynamic model
(the same protocol as case 1's constant drag), so numpy, torch and CasADi all
evaluate the MLP through :func:`flipnlp.mlp.mlp_forward`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from flipnlp.aero_data import AeroTable, read_table
from flipnlp.case import CaseError
from flipnlp.mlp import MlpWeights, TorchMlp, load_weights, mlp_forward, random_weights, save_weights
from flipnlp.model import moment_about_cg

REPO = Path(__file__).resolve().parent.parent
SURROGATE_DIR = REPO / "surrogate"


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
    """

    mlp: MlpWeights
    force_factor: float
    reference_length: float
    ref_arm: float
    speed_floor: float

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
        moment = k * speed * self.reference_length * cm + moment_about_cg(x[2], self.ref_arm, fx, fy, ops)
        return fx, fy, moment


def resolve_weights_dir(weights: str, case_source: str = "") -> Path:
    """A case's ``aero.weights`` path: absolute, or relative to the case file's folder."""
    path = Path(weights)
    if path.is_absolute():
        return path
    base = Path(case_source).parent if case_source else REPO / "cases"
    return (base / path).resolve()


def surrogate_aero(case, scales, rho_nd: float, speed_floor: float) -> SurrogateAero:
    """Build the case-2 aerodynamic model from the case's ``[aero]`` table."""
    a, L = case.aero, scales.length_m
    weights, meta = load_weights(resolve_weights_dir(a.weights, case.source))
    for key in ("reference_area_m2", "reference_length_m", "moment_ref_from_nose_m"):
        trained = meta.get("table", {}).get(key)
        if trained is not None and not np.isclose(trained, getattr(a, key)):
            raise CaseError(f"aero.{key}: {getattr(a, key)} disagrees with the surrogate's training table ({trained})")
    return SurrogateAero(
        mlp=weights,
        force_factor=0.5 * rho_nd * a.reference_area_m2 / L**2,
        reference_length=a.reference_length_m / L,
        ref_arm=(case.vehicle.cg_from_nose_m - a.moment_ref_from_nose_m) / L,
        speed_floor=speed_floor,
    )


@dataclass
class TrainingReport:
    """Errors of a trained surrogate [coefficient units], and provenance."""

    train_max_abs: list[float]
    heldout_max_abs: list[float]
    heldout_max_abs_pct_range: list[float]
    epochs: int
    seconds: float


def _inputs(alpha_deg: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    a = torch.tensor(np.radians(alpha_deg), dtype=torch.float64)
    return torch.sin(a), torch.cos(a)


def predict(weights: MlpWeights, alpha_deg: np.ndarray) -> np.ndarray:
    """Surrogate (CL, CD, CM) at ``alpha_deg``, shape (3, N)."""
    a = np.radians(np.asarray(alpha_deg, float))
    return np.stack(mlp_forward(weights, np.sin(a), np.cos(a)))


def train(
    table: AeroTable,
    heldout_alpha_deg: np.ndarray,
    heldout: np.ndarray,
    widths=(12, 12),
    activation_name: str = "tanh",
    seed: int = 0,
    epochs: int = 3000,
    progress: bool = False,
) -> tuple[MlpWeights, TrainingReport]:
    """Fit the MLP to ``table`` (full batch, Adam then L-BFGS), seeded and deterministic.

    ``heldout`` (3, N) at ``heldout_alpha_deg`` is never trained on; its errors
    are reported.
    """
    from flipnlp.progress import steps_progress

    torch.manual_seed(seed)
    mean, std = table.coefficients.mean(axis=1), table.coefficients.std(axis=1)
    init = random_weights(list(widths), activation_name, seed)
    model = TorchMlp(MlpWeights(init.weights, init.biases, activation_name, mean, std))
    s, c = _inputs(table.alpha_deg)
    target = torch.tensor(table.coefficients)
    scale = torch.tensor(std)[:, None]

    def loss_fn():
        return torch.mean(((model(s, c) - target) / scale) ** 2)

    t0 = time.perf_counter()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs, eta_min=1e-4)
    with steps_progress("training surrogate", epochs, enabled=progress) as bar:
        for epoch in range(epochs):
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            opt.step()
            sched.step()
            bar.update(epoch + 1, float(loss.detach()))
    lbfgs = torch.optim.LBFGS(
        model.parameters(), max_iter=500, tolerance_grad=1e-12, tolerance_change=1e-14, line_search_fn="strong_wolfe"
    )

    def closure():
        lbfgs.zero_grad()
        loss = loss_fn()
        loss.backward()
        return loss

    lbfgs.step(closure)
    weights = model.as_weights()
    train_err = np.abs(predict(weights, table.alpha_deg) - table.coefficients).max(axis=1)
    held_err = np.abs(predict(weights, heldout_alpha_deg) - heldout).max(axis=1)
    spread = np.ptp(heldout, axis=1)
    report = TrainingReport(
        train_err.tolist(), held_err.tolist(), (100 * held_err / spread).tolist(), epochs, time.perf_counter() - t0
    )
    return weights, report


def train_and_save(
    data: Path,
    out: Path,
    seed: int = 0,
    epochs: int = 3000,
    widths=(12, 12),
    activation_name: str = "tanh",
    progress: bool = False,
    validation: Path | None = None,
):
    """Train on the CSV ``data``, write weights, metadata and the fit figure into ``out``.

    Held-out errors use the ``validation`` table; without one, the training
    table itself is reported (train errors only are meaningful then).
    """
    import hashlib

    from flipnlp.plots import plot_surrogate_fit

    table = read_table(data)
    held = read_table(validation) if validation is not None else table
    weights, report = train(table, held.alpha_deg, held.coefficients, widths, activation_name, seed, epochs, progress)
    names = ("CL", "CD", "CM")
    meta = {
        "seed": seed,
        "epochs": epochs,
        "data_file": Path(data).name,
        "data_sha256": hashlib.sha256(Path(data).read_bytes()).hexdigest(),
        "validation_file": Path(validation).name if validation is not None else None,
        "table": {k: getattr(table, k) for k in ("reference_area_m2", "reference_length_m", "moment_ref_from_nose_m")},
        "train_max_abs_error": dict(zip(names, report.train_max_abs, strict=True)),
        "heldout_max_abs_error": dict(zip(names, report.heldout_max_abs, strict=True)),
        "heldout_max_abs_error_pct_of_range": dict(zip(names, report.heldout_max_abs_pct_range, strict=True)),
    }
    paths = save_weights(out, weights, meta)
    figure = plot_surrogate_fit(Path(out) / "fit.png", table, held.alpha_deg, held.coefficients, weights)
    return weights, report, (*paths, figure)
