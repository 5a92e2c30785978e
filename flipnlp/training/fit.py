"""Training the aerodynamic MLP (case 2) on a coefficient table: torch, seeded, deterministic.

Full-batch Adam on the standardised mean squared error, then an L-BFGS polish
(``docs/aero.md``); the weights go to safetensors + JSON (:mod:`flipnlp.model.mlp`).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from flipnlp.model.backends import torch_ops
from flipnlp.model.mlp import MlpWeights, mlp_forward, random_weights, save_weights
from flipnlp.model.surrogate import predict
from flipnlp.progress import steps_progress
from flipnlp.training.aero_data import AeroTable, read_table


class TorchMlp(torch.nn.Module):
    """The same forward function with trainable torch parameters (float64)."""

    def __init__(self, init: MlpWeights):
        super().__init__()
        self.activation = init.activation
        self.w = torch.nn.ParameterList([torch.nn.Parameter(torch.tensor(w)) for w in init.weights])
        self.b = torch.nn.ParameterList([torch.nn.Parameter(torch.tensor(b)) for b in init.biases])
        self.register_buffer("mean", torch.tensor(init.output_mean))
        self.register_buffer("std", torch.tensor(init.output_std))

    def as_weights(self) -> MlpWeights:
        return MlpWeights(
            tuple(p.detach().numpy().copy() for p in self.w),
            tuple(p.detach().numpy().copy() for p in self.b),
            self.activation,
            self.mean.numpy().copy(),
            self.std.numpy().copy(),
        )

    def forward(self, sin_a: torch.Tensor, cos_a: torch.Tensor) -> torch.Tensor:
        view = MlpWeights(tuple(self.w), tuple(self.b), self.activation, self.mean, self.std)
        return torch.stack(mlp_forward(view, sin_a, cos_a, torch_ops))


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
    from flipnlp.plots.surrogate_fit import plot_surrogate_fit  # matplotlib only when a figure is drawn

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
