"""The gradient of a loss through a folded rollout: a backward fold that reuses the forward's transcendentals.

Through ``x_{k+1} = F(x_k, u_k)`` the gradient is the adjoint recursion
``λ_K = ∂L/∂x_K``, ``λ_k = ∂L/∂x_k + (∂F/∂x)ᵀ λ_{k+1}``, ``∂L/∂u_k = (∂F/∂u)ᵀ λ_{k+1}``:
one vector-Jacobian product of ``F`` per interval, run backwards as a
``mapaccum``. A vector-Jacobian product recomputes its interval, and most of
that cost is the model's ``tanh`` (the surrogate MLP) and ``sin`` / ``cos``
(the pitch and the gimbal). So ``F`` is traced twice with a :class:`Tape`: in
the forward fold every ``tanh(h)``, and ``sin(h)`` and ``cos(h)`` of each
argument ``h`` once, are evaluated and ``h`` and the values are extra outputs;
in the backward product each call is replaced by its tangent at the taped
point — ``tanh h`` by ``a + (1 − a²)(h − η)``, ``sin h`` by ``s + c(h − η)``,
``cos h`` by ``c − s(h − η)`` with ``η``, ``a``, ``s``, ``c`` the taped
values — which equals the function there and has its derivative, with no
transcendental to evaluate.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace

import casadi as ca

from flipnlp.model.backends import casadi_ops
from flipnlp.problem import Problem
from flipnlp.transcription.schemes import interval_expression, interval_symbols

UNNESTED = {"base": -1}  # one call per interval: CasADi's default tower of 10-step loops copies the tape (4 %)


class Tape:
    """CasADi ``tanh``, ``sin`` and ``cos`` that record their calls; ``replay=True`` stands each call in by its tape.

    ``sin`` and ``cos`` of one scalar argument share one entry (the pitch enters
    as both), so each argument is taped, and its pair evaluated, once.
    """

    def __init__(self, replay: bool = False):
        self.replay = replay
        self.inputs: list = []  # h (forward) or η (replay), per entry
        self.outputs: list = []  # the values at h (forward) or their symbols (replay), per entry
        self._pairs: dict = {}  # element hash of a scalar argument -> (argument, (sin, cos))

    def _entry(self, h, functions: tuple) -> tuple:
        """Tape ``functions`` at ``h``: ``(η, values)``, evaluated (forward) or new symbols (replay)."""
        if self.replay:
            eta, values = ca.SX.sym("eta", *h.shape), tuple(ca.SX.sym("a", *h.shape) for _ in functions)
        else:
            eta, values = h, tuple(f(h) for f in functions)
        self.inputs.append(eta)
        self.outputs.extend(values)
        return eta, values

    def tanh(self, h):
        eta, (a,) = self._entry(h, (ca.tanh,))
        return a + (1.0 - a * a) * (h - eta) if self.replay else a

    def sincos(self, h) -> tuple:
        """``(sin h, cos h)`` of a scalar ``h``, taped once per argument."""
        key = h.element_hash()
        if key not in self._pairs:
            eta, (s, c) = self._entry(h, (ca.sin, ca.cos))
            pair = (s + c * (h - eta), c - s * (h - eta)) if self.replay else (s, c)
            self._pairs[key] = (h, pair)  # the argument is kept so that its hash stays its own
        return self._pairs[key][1]

    def ops(self) -> SimpleNamespace:
        """:data:`~flipnlp.model.backends.casadi_ops` with this tape's ``tanh``, ``sin`` and ``cos``."""
        sin, cos = (lambda h: self.sincos(h)[0]), (lambda h: self.sincos(h)[1])
        return SimpleNamespace(**{**vars(casadi_ops), "tanh": self.tanh, "sin": sin, "cos": cos})

    def taped(self) -> tuple:
        """All recorded inputs and outputs, each as one column."""
        return ca.vertcat(*self.inputs), ca.vertcat(*self.outputs)


def taped_interval(problem: Problem) -> tuple[ca.Function, ca.Function]:
    """The interval map with its tape, and its backward step.

    Returns
    -------
    forward : ``(x, u, dt, theta) -> (x_next, taped inputs, taped values)``.
    backward : ``(λ, x, u, dt, theta, taped inputs, taped values, g) -> (g + (∂F/∂x)ᵀ λ, (∂F/∂u)ᵀ λ)``.
    """
    x, u, dt, theta = interval_symbols()
    tape, replay = Tape(), Tape(replay=True)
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
