"""The gradient of a loss through a folded rollout: a backward fold that reuses the forward tanh.

Through ``x_{k+1} = F(x_k, u_k)`` the gradient is the adjoint recursion
``λ_K = ∂L/∂x_K``, ``λ_k = ∂L/∂x_k + (∂F/∂x)ᵀ λ_{k+1}``, ``∂L/∂u_k = (∂F/∂u)ᵀ λ_{k+1}``:
one vector-Jacobian product of ``F`` per interval, run backwards as a
``mapaccum``. A vector-Jacobian product recomputes its interval, and for the
surrogate MLP most of that cost is its ``tanh``. So ``F`` is traced twice with a
taped ``tanh`` (:class:`TanhTape`): in the forward fold every ``tanh(h)`` is
evaluated and ``h`` and ``tanh h`` are extra outputs; in the backward product
every ``tanh(h)`` is replaced by ``a + (1 − a²)(h − η)`` with ``a``, ``η`` those
taped values, which equals ``tanh h`` at the taped point and has its derivative
``1 − a²``, with no exponential to evaluate. Without a ``tanh`` in the model
(case 1) the tapes are empty and nothing changes.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import casadi as ca

from flipnlp.backends import casadi_ops
from flipnlp.problem import Problem
from flipnlp.transcription import interval_expression, interval_symbols

UNNESTED = {"base": -1}  # one call per interval: CasADi's default tower of 10-step loops copies the tape (4 %)


class TanhTape:
    """A CasADi ``tanh`` that records its calls; ``replay=True`` stands each call in by taped values."""

    def __init__(self, replay: bool = False):
        self.replay = replay
        self.inputs: list = []  # h (forward) or η (replay), per call
        self.outputs: list = []  # tanh h (forward) or a (replay), per call

    def __call__(self, h):
        if not self.replay:
            self.inputs.append(h)
            self.outputs.append(ca.tanh(h))
            return self.outputs[-1]
        eta, a = ca.SX.sym("eta", *h.shape), ca.SX.sym("a", *h.shape)
        self.inputs.append(eta)
        self.outputs.append(a)
        return a + (1.0 - a * a) * (h - eta)

    def ops(self) -> SimpleNamespace:
        """:data:`~flipnlp.backends.casadi_ops` with this tape as its ``tanh``."""
        return SimpleNamespace(**{**vars(casadi_ops), "tanh": self})

    def taped(self) -> tuple:
        """All recorded inputs and outputs, each as one column."""
        return ca.vertcat(*self.inputs), ca.vertcat(*self.outputs)


def taped_interval(problem: Problem) -> tuple[ca.Function, ca.Function]:
    """The interval map with its tape, and its backward step.

    Returns
    -------
    forward : ``(x, u, dt, theta) -> (x_next, h, tanh h)``.
    backward : ``(λ, x, u, dt, theta, h, tanh h, g) -> (g + (∂F/∂x)ᵀ λ, (∂F/∂u)ᵀ λ)``.
    """
    x, u, dt, theta = interval_symbols()
    tape, replay = TanhTape(), TanhTape(replay=True)
    x_next = interval_expression(problem, x, u, dt, theta, tape.ops())
    forward = ca.Function("taped_interval", [x, u, dt, theta], [x_next, *tape.taped()])
    stand_in = interval_expression(problem, x, u, dt, theta, replay.ops())
    lam, g = ca.SX.sym("lam", x.numel()), ca.SX.sym("g", x.numel())
    vjp = ca.jtimes(stand_in, ca.vertcat(x, u), lam, True)
    inputs = [lam, x, u, dt, theta, *replay.taped(), g]
    backward = ca.Function("adjoint_step", inputs, [g + vjp[: x.numel()], vjp[x.numel() :]])
    return forward, backward


def rollout_with_gradient(problem: Problem, x0, controls, dt, theta, loss_terms: Callable):
    """States of the rollout, the loss and ``dL/du`` (MX), through one forward and one backward fold.

    ``loss_terms(states, controls) -> (L, ∂L/∂states, ∂L/∂controls)`` gives the
    loss's explicit partial derivatives; the fold adds the part through the states.
    """
    K = controls.shape[1]
    forward, backward = taped_interval(problem)
    x_next, h, t = forward.mapaccum("rollout", K, UNNESTED)(x0, controls, dt, theta)
    states = ca.horzcat(x0, x_next)
    loss, d_states, d_controls = loss_terms(states, controls)
    back = list(range(K - 1, -1, -1))
    _, d_u = backward.mapaccum("adjoint", K, UNNESTED)(
        d_states[:, K], states[:, back], controls[:, back], dt, theta, h[:, back], t[:, back], d_states[:, back]
    )
    return states, loss, d_controls + d_u[:, back]
