"""The paper's method: Adam on the control sequence through the rollout of :mod:`flipnlp.loss`.

Adam's settings (β, cosine annealed learning rate) are the paper's defaults
from the case file.

Three gradient routes give the same gradient (``tests/test_adam.py``):

``casadi``  the loss and its gradient as one CasADi function: the rollout is a
            fold (``mapaccum``) of one interval function and the gradient a
            backward fold of its vector-Jacobian product, so the generated C
            is small; compiled and cached with ``compile=True``;
``torch``   plain torch autograd through the unrolled RK4 rollout (reference);
``adjoint`` torchdiffeq ``odeint_adjoint`` per control interval (Neural ODE).

The update is the Adam of ``torch.optim.Adam`` (same arithmetic, tested equal)
written in numpy, so an iteration costs the gradient plus a few microseconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from flipnlp.adjoint import rollout_with_gradient
from flipnlp.backends import casadi_ops, numpy_ops
from flipnlp.case import CaseError
from flipnlp.codegen import FAST_OPTIMISATION, VM, BuildInfo, compiled_function
from flipnlp.loss import controls_from_raw, penalty_loss, raw_from_controls, rollout
from flipnlp.model import N_CONTROLS, N_STATES
from flipnlp.problem import (
    N_PARAMETERS,
    Problem,
    objective,
    parameter_vector,
    simple_initial_guess,
    split_parameters,
    structure_key,
)
from flipnlp.progress import steps_progress
from flipnlp.transcription import discrete_map

GRAD_ROUTES = ("casadi", "torch", "adjoint")


@dataclass(frozen=True)
class AdamSettings:
    """Optimiser settings; :meth:`from_case` reads the case's ``[adam]`` table."""

    iterations: int
    lr_max: float
    lr_min: float
    betas: tuple[float, float]
    terminal_weight: float
    path_weight: float
    grad: str = "casadi"

    def __post_init__(self):
        """Refuse impossible settings with a one-line :class:`~flipnlp.case.CaseError` naming the field."""
        b1, b2 = self.betas
        checks = (
            ("iterations", isinstance(self.iterations, int) and self.iterations >= 1, "must be an integer >= 1"),
            ("lr_max", 0 < self.lr_max < math.inf, "must be a positive number"),
            ("lr_min", 0 < self.lr_min <= self.lr_max, "must be positive and <= lr_max"),
            ("betas", 0 <= b1 < 1 and 0 <= b2 < 1, "must lie in [0, 1)"),
            ("terminal_weight", 0 < self.terminal_weight < math.inf, "must be a positive number"),
            ("path_weight", 0 <= self.path_weight < math.inf, "must be a non-negative number"),
            ("grad", self.grad in GRAD_ROUTES, f"expected one of {GRAD_ROUTES}, got {self.grad!r}"),
        )
        for name, ok, message in checks:
            if not ok:
                raise CaseError(f"adam.{name}: {message}")

    @classmethod
    def from_case(cls, problem: Problem, **overrides) -> AdamSettings:
        a = problem.case.adam
        values = dict(
            iterations=a.iterations,
            lr_max=a.lr_max,
            lr_min=a.lr_min,
            betas=(a.beta1, a.beta2),
            terminal_weight=a.terminal_weight,
            path_weight=a.path_weight,
        )
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)


def casadi_loss_function(problem: Problem, settings: AdamSettings, symbol=ca.MX) -> ca.Function:
    """``(z, p) -> (loss, dloss/dz, x_K)`` as one CasADi function over a folded rollout.

    ``p`` is the NLP's parameter vector (:func:`~flipnlp.problem.parameter_vector`),
    so one function serves every C_D, initial state and target of a structure.
    With ``symbol=ca.MX`` the rollout is a fold (``mapaccum``) of the interval
    map and the gradient a backward fold of its vector-Jacobian product
    (:mod:`flipnlp.adjoint`): small C code, each interval evaluated twice per
    gradient, the MLP's tanh once. ``ca.SX`` unrolls everything into one graph
    differentiated by CasADi (fastest in CasADi's VM).
    """
    K = problem.nodes
    z = symbol.sym("z", 2, K)
    p = symbol.sym("p", N_PARAMETERS)
    P = split_parameters(p)
    dt = P["final_time"] / K
    u = controls_from_raw(z, problem, casadi_ops, thrust_max=P["model"][0])
    if symbol is ca.SX:
        states = ca.horzcat(P["x0"], discrete_map(problem).mapaccum("rollout", K)(P["x0"], u, dt, P["model"]))
        loss = penalty_loss(states, u, dt, problem, settings, casadi_ops, target=P["target"])
        return ca.Function("flipnlp_adam_loss", [z, p], [loss, ca.gradient(loss, z), states[:, -1]])
    S, U = ca.MX.sym("S", N_STATES, K + 1), ca.MX.sym("U", N_CONTROLS, K)
    loss_S = penalty_loss(S, U, dt, problem, settings, casadi_ops, target=P["target"])
    terms = ca.Function("loss_terms", [S, U, p], [loss_S, ca.gradient(loss_S, S), ca.gradient(loss_S, U)])
    states, loss, d_controls = rollout_with_gradient(
        problem, P["x0"], u, dt, P["model"], lambda states, controls: terms(states, controls, p)
    )
    d_z = ca.jtimes(u, z, d_controls, True)  # through the smooth box map u(z)
    return ca.Function("flipnlp_adam_loss", [z, p], [loss, d_z, states[:, -1]])


_LOSSES: dict = {}


class CasadiLoss:
    """``z -> (loss, dloss/dz, x_K)`` by the CasADi route: compiled C, or the VM (an SX graph).

    Built once per structure and process (:attr:`build` says how); evaluated
    through preallocated buffers, so a call costs the arithmetic and a few µs.
    """

    def __init__(self, problem: Problem, settings: AdamSettings, compile: bool = False, cache_dir: Path | None = None):
        key = (structure_key(problem), problem.height_min, problem.mass_bounds, settings.terminal_weight)
        key += (settings.path_weight, compile, str(cache_dir))
        if key not in _LOSSES:
            t0 = time.perf_counter()
            build = BuildInfo(VM)
            if compile:
                loss = casadi_loss_function(problem, settings)
                function, build = compiled_function(loss, cache_dir, repr(key), FAST_OPTIMISATION)
            if not build.compiled:  # the VM evaluates the unrolled SX graph fastest (also after a fallback)
                function = casadi_loss_function(problem, settings, ca.SX)
            build.build_time_s = time.perf_counter() - t0
            _LOSSES[key] = (function, build)
        function, self.build = _LOSSES[key]
        self._shape = (2, problem.nodes)
        self._args = [np.zeros(2 * problem.nodes), parameter_vector(problem)]
        self._res = [np.zeros(1), np.zeros(2 * problem.nodes), np.zeros(problem.x0.size)]
        self._buffer, self._evaluate = function.buffer()
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buffer.set_res(i, memoryview(r))

    def __call__(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        self._args[0][:] = np.ravel(z, order="F")  # CasADi is column-major
        self._evaluate()
        loss, grad, end = self._res
        return float(loss[0]), grad.reshape(self._shape, order="F").copy(), end.copy()


def loss_and_grad(problem: Problem, settings: AdamSettings, compile: bool = False, cache_dir: Path | None = None):
    """Return ``f(z) -> (loss, grad, x_K)`` for the route in ``settings.grad`` (``f.build``: how it is evaluated)."""
    if settings.grad == "casadi":
        return CasadiLoss(problem, settings, compile, cache_dir)
    from flipnlp.adam_torch import TorchLoss  # the paper's reference routes: torch only when asked for

    return TorchLoss(problem, settings)


def cosine_learning_rates(settings: AdamSettings) -> np.ndarray:
    """The learning rate of each iteration: cosine annealing from ``lr_max`` to ``lr_min``."""
    k = np.arange(settings.iterations)
    return settings.lr_min + 0.5 * (settings.lr_max - settings.lr_min) * (1.0 + np.cos(np.pi * k / settings.iterations))


class Adam:
    """The update of ``torch.optim.Adam`` (default options), in numpy, in place on ``z``."""

    EPS = 1e-8  # torch's default

    def __init__(self, z: np.ndarray, betas: tuple[float, float]):
        self.z, self.betas, self.step_count = z, betas, 0
        self.m, self.v = np.zeros_like(z), np.zeros_like(z)

    def step(self, grad: np.ndarray, lr: float) -> None:
        b1, b2 = self.betas
        self.step_count += 1
        self.m += (1.0 - b1) * (grad - self.m)  # torch: exp_avg.lerp_(grad, 1 - beta1)
        self.v *= b2
        self.v += (1.0 - b2) * grad * grad
        step_size = lr / (1.0 - b1**self.step_count)
        denom = np.sqrt(self.v) / (1.0 - b2**self.step_count) ** 0.5 + self.EPS
        self.z -= step_size * (self.m / denom)


@dataclass
class AdamResult:
    """Adam's best iterate (non-dimensional), its history and how its gradient was evaluated."""

    controls: np.ndarray
    states: np.ndarray
    final_time: float
    loss: float
    objective: float
    iterations: int
    best_iteration: int
    status: str
    solve_time_s: float
    build: BuildInfo
    history: dict = field(repr=False, default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.status == "completed"


def run_adam(
    problem: Problem,
    settings: AdamSettings,
    z0: np.ndarray | None = None,
    progress: bool = False,
    compile: bool = False,
    cache_dir: Path | None = None,
) -> AdamResult:
    """Optimise the controls with Adam and a cosine-annealed learning rate.

    Stops early on Ctrl-C (status ``interrupted``) or a non-finite loss or
    gradient (status ``non-finite at iteration N``); the best finite iterate
    is always returned. ``compile=True`` evaluates the CasADi route from cached C.
    """
    if z0 is None:
        z0 = raw_from_controls(simple_initial_guess(problem)[1], problem)
    f = loss_and_grad(problem, settings, compile, cache_dir)
    lrs = cosine_learning_rates(settings)
    adam = Adam(np.array(z0, dtype=float), settings.betas)
    losses, ends = np.empty(settings.iterations), np.empty((settings.iterations, problem.x0.size))
    best_loss, best_z, best_it, done = math.inf, adam.z.copy(), 0, 0
    status = "completed"
    t0 = time.perf_counter()
    with steps_progress("Adam", settings.iterations, enabled=progress, show_miss=True) as bar:
        try:
            for it in range(settings.iterations):
                loss, grad, end = f(adam.z)
                if not math.isfinite(loss + grad.sum()):  # a NaN or inf anywhere, one scalar test
                    status = f"non-finite at iteration {it}"
                    break
                losses[it], ends[it], done = loss, end, it + 1
                if loss < best_loss:
                    best_loss, best_it = loss, it
                    best_z[:] = adam.z
                adam.step(grad, lrs[it])
                bar.update(it + 1, loss, lambda end=end: float(_miss(problem, end[None])[0][0]))
        except KeyboardInterrupt:
            status = "interrupted"
    elapsed = time.perf_counter() - t0
    position, velocity = _miss(problem, ends[:done])
    history = {
        "loss": losses[:done].tolist(),
        "lr": lrs[:done].tolist(),
        "position_error_m": position.tolist(),
        "velocity_error_mps": velocity.tolist(),
    }
    controls = controls_from_raw(best_z, problem, numpy_ops)
    dt = problem.final_time / problem.nodes
    states = rollout(problem, controls, dt, numpy_ops)
    return AdamResult(
        controls=controls,
        states=states,
        final_time=problem.final_time,
        loss=best_loss,
        objective=float(objective(states[6, 0], states[6, -1], controls, dt, problem, numpy_ops)),
        iterations=done,
        best_iteration=best_it,
        status=status,
        solve_time_s=elapsed,
        build=f.build,
        history=history,
    )


def _miss(problem: Problem, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Terminal position [m] and velocity [m/s] errors of end states ``ends`` (N, 8)."""
    err = (ends[:, :6] - problem.target) * problem.scales.state_si[:6]
    return np.hypot(err[:, 0], err[:, 1]), np.hypot(err[:, 3], err[:, 4])
