"""Array backends: the model is written once against this small namespace.

Each backend exposes the same functions (``sin``, ``cos``, ``sqrt``, ``tanh``,
``exp``, ``log``, ``abs``, ``atan2``, ``stack``, ``columns``, ``where``,
``sumsqr``, ``relu``, ``dense`` for ``W @ h + b``, ``array(values, like)`` for
a constant in ``like``'s backend and precision) so that :mod:`flipnlp.model.dynamics`
evaluates with numpy (verification), torch (Adam) and CasADi (Ipopt) from one
definition. Model code never branches in Python on a value; it uses ``where``.
``torch_ops`` imports torch on first use only: the CasADi and numpy paths never
pay for it. ``scalar_ops`` is numpy's with ``math`` for Python floats: the
verifier's right-hand side, given the state as a list, runs 1.6 times faster
than on an 8-element array (case 1; numpy dispatches every scalar operation).
"""

from __future__ import annotations

import math
import sys
from types import SimpleNamespace

import casadi as ca
import numpy as np


def _np_stack(items):
    try:
        return np.array(items, dtype=float)  # scalars, or arrays of one shape: the common, fast case
    except ValueError:  # scalars mixed with arrays (a batch): broadcast first
        return np.stack(np.broadcast_arrays(*items))


def _np_sumsqr(a):
    return np.sum(np.square(a))


def _np_dense(w, b, h):
    out = np.asarray(w) @ h
    return out + (b if np.ndim(h) == 1 else np.asarray(b)[:, None])


def _casadi_dense(w, b, h):
    return ca.mtimes(ca.DM(w), h) + ca.DM(b)


numpy_ops = SimpleNamespace(
    name="numpy",
    array=lambda values, like: np.asarray(values, dtype=float),
    columns=lambda items: np.stack(items, axis=1),
    sin=np.sin,
    cos=np.cos,
    sqrt=np.sqrt,
    tanh=np.tanh,
    exp=np.exp,
    atan2=np.arctan2,
    stack=_np_stack,
    where=np.where,
    sumsqr=_np_sumsqr,
    relu=lambda a: np.maximum(a, 0.0),
    abs=np.abs,
    log=np.log,
    dense=_np_dense,
)


def _float_or_array(on_float, on_array):
    """``on_float`` (``math``) for a Python float, ``on_array`` (numpy) for anything else."""
    return lambda value: on_float(value) if isinstance(value, float) else on_array(value)


scalar_ops = SimpleNamespace(
    **{
        **vars(numpy_ops),
        "name": "scalar",
        "sin": _float_or_array(math.sin, np.sin),
        "cos": _float_or_array(math.cos, np.cos),
        "sqrt": _float_or_array(math.sqrt, np.sqrt),
    }
)

casadi_ops = SimpleNamespace(
    name="casadi",
    array=lambda values, like: ca.DM(values),
    columns=lambda items: ca.horzcat(*items),
    sin=ca.sin,
    cos=ca.cos,
    sqrt=ca.sqrt,
    tanh=ca.tanh,
    exp=ca.exp,
    atan2=ca.atan2,
    stack=lambda items: ca.vertcat(*items),
    where=ca.if_else,
    sumsqr=ca.sumsqr,
    relu=lambda a: ca.fmax(a, 0.0),
    abs=ca.fabs,
    log=ca.log,
    dense=_casadi_dense,
)


def _torch_namespace() -> SimpleNamespace:
    import torch

    def dense(w, b, h):
        w, b = torch.as_tensor(w, dtype=h.dtype), torch.as_tensor(b, dtype=h.dtype)
        return w @ h + (b if h.ndim == 1 else b[:, None])

    return SimpleNamespace(
        name="torch",
        array=lambda values, like: torch.as_tensor(values, dtype=like.dtype),
        columns=lambda items: torch.stack(items, dim=1),
        sin=torch.sin,
        cos=torch.cos,
        sqrt=torch.sqrt,
        tanh=torch.tanh,
        exp=torch.exp,
        atan2=torch.atan2,
        stack=lambda items: torch.stack(torch.broadcast_tensors(*[torch.as_tensor(i) for i in items])),
        where=torch.where,
        sumsqr=lambda a: torch.sum(a * a),
        relu=torch.relu,
        abs=torch.abs,
        log=torch.log,
        dense=dense,
    )


def __getattr__(name: str):
    if name == "torch_ops":  # built (and torch imported) on first access
        globals()["torch_ops"] = _torch_namespace()
        return globals()["torch_ops"]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def ops_for(value) -> SimpleNamespace:
    """Return the backend namespace that matches the type of ``value``."""
    torch = sys.modules.get("torch")  # a tensor exists only once torch is imported
    if torch is not None and isinstance(value, torch.Tensor):
        return globals().get("torch_ops") or __getattr__("torch_ops")
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return casadi_ops
    return numpy_ops
