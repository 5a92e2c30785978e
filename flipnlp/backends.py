"""Array backends: the model is written once against this small namespace.

Each backend exposes the same functions (``sin``, ``cos``, ``sqrt``, ``tanh``,
``exp``, ``atan2``, ``stack``, ``where``, ``sumsqr``, ``relu``) so that :mod:`flipnlp.model` evaluates with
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
)


def ops_for(value) -> SimpleNamespace:
    """Return the backend namespace that matches the type of ``value``."""
    if isinstance(value, torch.Tensor):
        return torch_ops
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return casadi_ops
    return numpy_ops
