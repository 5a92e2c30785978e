"""The paper's reference gradient routes in torch: plain autograd and the Neural-ODE adjoint.

``torch`` differentiates the unrolled RK4 rollout of :func:`flipnlp.solvers.adam.rollout`
by autograd; ``adjoint`` integrates each control interval with torchdiffeq's
``odeint_adjoint``, so the backward pass re-integrates instead of storing the
substep states. Imported only when one of them is asked for.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from flipnlp.model.backends import torch_ops
from flipnlp.model.dynamics import dynamics
from flipnlp.problem import Problem
from flipnlp.solvers.codegen import BuildInfo
from flipnlp.solvers.loss import controls_from_raw, penalty_loss, rollout

if TYPE_CHECKING:
    from flipnlp.solvers.adam_settings import AdamSettings


class _IntervalField(torch.nn.Module):
    """Right-hand side on one control interval; ``u`` is the interval's control."""

    def __init__(self, problem: Problem, u: torch.Tensor):
        super().__init__()
        self.params, self.u = problem.params, u

    def forward(self, t, x):
        return dynamics(x, self.u, self.params, torch_ops)


def adjoint_rollout(problem: Problem, controls: torch.Tensor, dt: float) -> torch.Tensor:
    """States x_0..x_K (8, K+1) integrated interval by interval with torchdiffeq's adjoint.

    Each interval is one ``odeint_adjoint`` solve (fixed-grid ``rk4``, in
    torchdiffeq the 3/8 rule, with the RK4 map's substep count), so the
    backward pass re-integrates instead of storing the substep states.
    """
    from torchdiffeq import odeint_adjoint

    t = torch.tensor([0.0, float(dt)], dtype=torch.float64)
    options = {"step_size": float(dt) / problem.substeps}
    states = [torch.as_tensor(problem.x0, dtype=torch.float64)]
    for k in range(controls.shape[1]):
        u = controls[:, k]
        rhs = _IntervalField(problem, u)
        states.append(odeint_adjoint(rhs, states[-1], t, method="rk4", options=options, adjoint_params=(u,))[-1])
    return torch.stack(states, dim=1)


def torch_loss(z: torch.Tensor, problem: Problem, settings: AdamSettings, route: str):
    """Loss and terminal state by the torch routes (``torch`` or ``adjoint``)."""
    dt = problem.final_time / problem.nodes
    u = controls_from_raw(z, problem, torch_ops)
    states = rollout(problem, u, dt, torch_ops) if route == "torch" else adjoint_rollout(problem, u, dt)
    return penalty_loss(states, u, dt, problem, settings, torch_ops), states[:, -1]


class TorchLoss:
    """``z -> (loss, dloss/dz, x_K)`` by the route in ``settings.grad`` (``torch`` or ``adjoint``)."""

    build = BuildInfo("torch")

    def __init__(self, problem: Problem, settings: AdamSettings):
        self.problem, self.settings = problem, settings

    def __call__(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        zt = torch.tensor(z, dtype=torch.float64, requires_grad=True)
        loss, end = torch_loss(zt, self.problem, self.settings, self.settings.grad)
        loss.backward()
        return float(loss.detach()), zt.grad.numpy(), end.detach().numpy()
