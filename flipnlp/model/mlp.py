"""The aerodynamic MLP, written once: f(sin α, cos α) -> (CL, CD, CM).

:func:`mlp_forward` runs on numpy, torch and CasADi (:mod:`flipnlp.model.backends`),
so the CasADi export is the same code fed with the trained weights: one SX
function with exact first and second derivatives. Weights are stored as
safetensors plus a JSON metadata file; nothing is ever unpickled.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
from safetensors.numpy import load_file, save_file

from flipnlp.errors import InputError
from flipnlp.model.backends import casadi_ops, ops_for

ACTIVATIONS = ("tanh", "sigmoid", "softplus", "silu")
N_INPUTS, N_OUTPUTS = 2, 3
OUTPUT_NAMES = ("CL", "CD", "CM")


def activation(name: str, h, ops):
    """Smooth (C∞) activations, so Ipopt's exact Hessians exist everywhere."""
    if name == "tanh":
        return ops.tanh(h)
    if name == "sigmoid":
        return 0.5 * (1.0 + ops.tanh(0.5 * h))
    if name == "softplus":
        return ops.relu(h) + ops.log(1.0 + ops.exp(-ops.abs(h)))
    if name == "silu":
        return h * 0.5 * (1.0 + ops.tanh(0.5 * h))
    raise ValueError(f"activation: expected one of {ACTIVATIONS}, got {name!r}")


@dataclass(frozen=True)
class MlpWeights:
    """Layer weights ``W_i`` (out, in) and biases ``b_i`` (out,), with output scaling.

    The network predicts standardised coefficients; ``output_mean`` and
    ``output_std`` (3,) map them back to (CL, CD, CM).
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    output_mean: np.ndarray
    output_std: np.ndarray

    @property
    def widths(self) -> list[int]:
        return [w.shape[0] for w in self.weights[:-1]]

    def tensors(self) -> dict[str, np.ndarray]:
        out = {f"W{i}": w for i, w in enumerate(self.weights)} | {f"b{i}": b for i, b in enumerate(self.biases)}
        return out | {"output_mean": self.output_mean, "output_std": self.output_std}


def mlp_forward(weights: MlpWeights, sin_a, cos_a, ops=None):
    """(CL, CD, CM) at the given sin α and cos α (scalars, arrays or symbols)."""
    ops = ops or ops_for(sin_a)
    h = ops.stack([sin_a, cos_a])
    last = len(weights.weights) - 1
    for i, (w, b) in enumerate(zip(weights.weights, weights.biases, strict=True)):
        h = ops.dense(w, b, h)
        if i < last:
            h = activation(weights.activation, h, ops)
    return tuple(weights.output_mean[j] + weights.output_std[j] * h[j] for j in range(N_OUTPUTS))


def random_weights(widths: list[int], activation_name: str = "tanh", seed: int = 0) -> MlpWeights:
    """Glorot-uniform weights for a 2 → widths → 3 network (also the training start)."""
    rng = np.random.default_rng(seed)
    sizes = [N_INPUTS, *widths, N_OUTPUTS]
    ws, bs = [], []
    for n_in, n_out in itertools.pairwise(sizes):
        limit = np.sqrt(6.0 / (n_in + n_out))
        ws.append(rng.uniform(-limit, limit, size=(n_out, n_in)))
        bs.append(rng.uniform(-0.1, 0.1, size=n_out))
    return MlpWeights(tuple(ws), tuple(bs), activation_name, np.zeros(N_OUTPUTS), np.ones(N_OUTPUTS))


def casadi_function(weights: MlpWeights) -> ca.Function:
    """``aero(sin_a, cos_a) -> (CL, CD, CM)`` as one exact SX function."""
    s, c = ca.SX.sym("sin_a"), ca.SX.sym("cos_a")
    out = mlp_forward(weights, s, c, casadi_ops)
    return ca.Function("aero_mlp", [s, c], [ca.vertcat(*out)], ["sin_a", "cos_a"], ["coefficients"])


def save_weights(directory: Path, weights: MlpWeights, metadata: dict) -> tuple[Path, Path]:
    """Write ``mlp.safetensors`` and ``mlp.json`` (architecture, scaling, provenance)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensor_path, meta_path = directory / "mlp.safetensors", directory / "mlp.json"
    save_file({k: np.ascontiguousarray(v) for k, v in weights.tensors().items()}, str(tensor_path))
    meta = {
        "inputs": ["sin_alpha", "cos_alpha"],
        "outputs": list(OUTPUT_NAMES),
        "activation": weights.activation,
        "widths": weights.widths,
        **metadata,
    }
    meta_path.write_text(json.dumps(meta, indent=1) + "\n")
    return tensor_path, meta_path


def load_weights(directory: Path) -> tuple[MlpWeights, dict]:
    """Read weights saved by :func:`save_weights` and check them against their metadata.

    Raises
    ------
    InputError
        Missing files, an unknown activation, or tensor shapes that disagree
        with the metadata's architecture.
    """
    directory = Path(directory)
    tensor_path, meta_path = directory / "mlp.safetensors", directory / "mlp.json"
    for path in (tensor_path, meta_path):
        if not path.is_file():
            raise InputError(f"surrogate weights: missing file {path}")
    try:
        meta = json.loads(meta_path.read_text())
        widths = [int(w) for w in meta["widths"]]
        act = meta["activation"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"surrogate weights: {meta_path} is not valid metadata ({exc})") from None
    if act not in ACTIVATIONS:
        raise InputError(f"surrogate weights: {meta_path}: activation {act!r} is not one of {ACTIVATIONS}")
    try:
        tensors = load_file(str(tensor_path))
    except Exception as exc:  # safetensors raises its own error types for corrupt files
        raise InputError(f"surrogate weights: {tensor_path} is not a safetensors file ({exc})") from None
    sizes = [N_INPUTS, *widths, N_OUTPUTS]
    ws, bs = [], []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        for name, shape, bucket in ((f"W{i}", (n_out, n_in), ws), (f"b{i}", (n_out,), bs)):
            if name not in tensors:
                raise InputError(f"surrogate weights: {tensor_path} lacks tensor {name} for widths {widths}")
            if tensors[name].shape != shape:
                raise InputError(
                    f"surrogate weights: tensor {name} has shape {tensors[name].shape}, metadata implies {shape}"
                )
            bucket.append(tensors[name].astype(np.float64))
    extra = set(tensors) - {f"W{i}" for i in range(len(ws))} - {f"b{i}" for i in range(len(bs))}
    if extra != {"output_mean", "output_std"}:
        raise InputError(f"surrogate weights: {tensor_path}: unexpected tensors {sorted(extra)}")
    for name in ("output_mean", "output_std"):
        if tensors[name].shape != (N_OUTPUTS,):
            raise InputError(f"surrogate weights: tensor {name} has shape {tensors[name].shape}, expected (3,)")
    return MlpWeights(tuple(ws), tuple(bs), act, tensors["output_mean"], tensors["output_std"]), meta
