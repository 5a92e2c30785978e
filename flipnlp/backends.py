"""Array backends: the model is written once against this small namespace.

Each backend exposes the same functions (``sin``, ``cos``, ``sqrt``, ``tanh``,
``exp``, ``log``, ``abs``, ``atan2``, ``stack``, ``where``, ``sumsqr``, ``relu``,
``dense`` for ``W @ h + b``) so that :mod:`flipnlp.model` evaluates with
numpy (verification), torch (Adam) and CasADi (Ipopt) from one definition.
Model code never branches in Python on a value; it uses ``where``.
"""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca
import numpy as np
import torch


def _np_stack(items):
    return np.stack(np.broadcast_arrays(*items))


def _np_sumsqr(a):
    return np.sum(np.square(a))


def _np_dense(w, b, h):
    out = np.asarray(w) @ h
    return out + (b if np.ndim(h) == 1 else np.asarray(b)[:, None])


def _torch_dense(w, b, h):
    w, b = torch.as_tensor(w, dtype=h.dtype), torch.as_tensor(b, dtype=h.dtype)
    return w @ h + (b if h.ndim == 1 else b[:, None])


def _casadi_dense(w, b, h):
    return ca.mtimes(ca.DM(w), h) + ca.DM(b)


def _torch_stack(items):
    return torch.stack(torch.broadcast_tensors(*[torch.as_tensor(i) for i in items]))


numpy_ops = SimpleNamespace(
    name="numpy",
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

torch_ops = SimpleNamespace(
    name="torch",
    sin=torch.sin,
    cos=torch.cos,
    sqrt=torch.sqrt,
    tanh=torch.tanh,
    exp=torch.exp,
    atan2=torch.atan2,
    stack=_torch_stack,
    where=torch.where,
    sumsqr=lambda a: torch.sum(a * a),
    relu=torch.relu,
    abs=torch.abs,
    log=torch.log,
    dense=_torch_dense,
)

casadi_ops = SimpleNamespace(
    name="casadi",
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


def ops_for(value) -> SimpleNamespace:
    """Return the backend namespace that matches the type of ``value``."""
    if isinstance(value, torch.Tensor):
        return torch_ops
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return casadi_ops
    return numpy_ops
