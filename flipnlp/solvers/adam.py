"""The paper's method: Adam on the control sequence through the rollout of :mod:`flipnlp.solvers.loss`.

Adam's settings (β, cosine annealed learning rate) are the paper's defaults
from the case file.

Three gradient routes give the same gradient (``tests/test_adam.py``):

``casadi``  the loss and its gradient as one CasADi function: the rollout is a
            fold (``mapaccum``) of one interval function and the gradient a
            backward fold of its vector-Jacobian product, so the generated C
            is small; compiled and cached with ``Evaluation(compile=True)``;
``torch``   plain torch autograd through the unrolled RK4 rollout (reference);
``adjoint`` torchdiffeq ``odeint_adjoint`` per control interval (Neural ODE).

The update is the Adam of ``torch.optim.Adam`` (same arithmetic, tested equal),
written once (:func:`adam_update`) for numpy and CasADi: on the ``casadi`` route
the loss, its gradient and the update are one call per iteration
(:class:`FusedAdam`), so an iteration costs the arithmetic and a few microseconds.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from flipnlp.model.backends import casadi_ops, numpy_ops
from flipnlp.model.dynamics import N_CONTROLS, N_STATES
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
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.adjoint import rollout_with_gradient
from flipnlp.solvers.codegen import FAST_OPTIMISATION, IN_VM, VM, BuildInfo, Evaluation, compiled_function
from flipnlp.solvers.loss import controls_from_raw, penalty_loss, raw_from_controls, rollout
from flipnlp.transcription.schemes import discrete_map


def casadi_loss_function(problem: Problem, settings: AdamSettings, symbol=ca.MX) -> ca.Function:
    """``(z, p) -> (loss, dloss/dz, x_K)`` as one CasADi function over a folded rollout.

    ``p`` is the NLP's parameter vector (:func:`~flipnlp.problem.parameter_vector`),
    so one function serves every C_D, initial state and target of a structure.
    With ``symbol=ca.MX`` the rollout is a fold (``mapaccum``) of the interval
    map and the gradient a backward fold of its vector-Jacobian product
    (:mod:`flipnlp.solvers.adjoint`): small C code, each interval evaluated twice per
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


_BUILT: dict = {}


def _built(kind: str, problem: Problem, settings: AdamSettings, evaluation: Evaluation, make) -> tuple:
    """``make(symbol)`` built once per structure and process: ``(function, BuildInfo)``.

    ``evaluation.compile``: C generated from the MX graph (a fold, small code), compiled
    and cached; otherwise, or after a fallback, the unrolled SX graph, which
    CasADi's VM evaluates fastest.
    """
    key = (kind, structure_key(problem), problem.height_min, problem.vertical_speed_max, problem.mass_bounds)
    key += (settings.terminal_weight, settings.path_weight, evaluation)
    if key not in _BUILT:
        t0 = time.perf_counter()
        build = BuildInfo(VM)
        if evaluation.compile:
            function, build = compiled_function(make(ca.MX), evaluation.cache_dir, repr(key), FAST_OPTIMISATION)
        if not build.compiled:
            function = make(ca.SX)
        build.build_time_s = time.perf_counter() - t0
        _BUILT[key] = (function, build)
    return _BUILT[key]


def _bind(function: ca.Function, inputs: list, outputs: list) -> tuple:
    """``function``'s evaluation buffer bound to numpy arrays: ``(buffer, evaluate)`` (keep both alive)."""
    buffer, evaluate = function.buffer()
    for i, array in enumerate(inputs):
        buffer.set_arg(i, memoryview(array))
    for i, array in enumerate(outputs):
        buffer.set_res(i, memoryview(array))
    return buffer, evaluate


class CasadiLoss:
    """``z -> (loss, dloss/dz, x_K)`` by the CasADi route: compiled C, or the VM (an SX graph).

    Built once per structure and process (:attr:`build` says how); evaluated
    through preallocated buffers, so a call costs the arithmetic and a few µs.
    """

    def __init__(self, problem: Problem, settings: AdamSettings, evaluation: Evaluation = IN_VM):
        make = functools.partial(casadi_loss_function, problem, settings)
        function, self.build = _built("loss", problem, settings, evaluation, make)
        self._shape = (2, problem.nodes)
        self._args = [np.zeros(2 * problem.nodes), parameter_vector(problem)]
        self._res = [np.zeros(1), np.zeros(2 * problem.nodes), np.zeros(problem.x0.size)]
        self._bound = _bind(function, self._args, self._res)

    def __call__(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        self._args[0][:] = np.ravel(z, order="F")  # CasADi is column-major
        self._bound[1]()
        loss, grad, end = self._res
        return float(loss[0]), grad.reshape(self._shape, order="F").copy(), end.copy()


def loss_and_grad(problem: Problem, settings: AdamSettings, evaluation: Evaluation = IN_VM):
    """Return ``f(z) -> (loss, grad, x_K)`` for the route in ``settings.grad`` (``f.build``: how it is evaluated)."""
    if settings.grad == "casadi":
        return CasadiLoss(problem, settings, evaluation)
    from flipnlp.solvers.adam_torch import TorchLoss  # the paper's reference routes: torch only when asked for

    return TorchLoss(problem, settings)


def cosine_learning_rates(settings: AdamSettings) -> np.ndarray:
    """The learning rate of each iteration: cosine annealing from ``lr_max`` to ``lr_min``."""
    k = np.arange(settings.iterations)
    return settings.lr_min + 0.5 * (settings.lr_max - settings.lr_min) * (1.0 + np.cos(np.pi * k / settings.iterations))


ADAM_EPS = 1e-8  # torch.optim.Adam's default


def bias_corrections(lr: float, betas: tuple[float, float], step: int) -> tuple[float, float]:
    """``(lr / (1 − β₁ᵗ), √(1 − β₂ᵗ))`` of Adam's step ``t = step`` (from 1), as torch computes them."""
    b1, b2 = betas
    return lr / (1.0 - b1**step), (1.0 - b2**step) ** 0.5


def adam_update(z, m, v, grad, step_size, bias2_sqrt, betas, sqrt) -> tuple:
    """One update of ``torch.optim.Adam`` (default options): ``(z, m, v)`` after it.

    The same IEEE operations in the same order as torch's single-tensor Adam,
    for numpy arrays (``sqrt=np.sqrt``) and CasADi symbols (``ca.sqrt``) alike.
    """
    b1, b2 = betas
    m = m + (1.0 - b1) * (grad - m)  # torch: exp_avg.lerp_(grad, 1 - beta1)
    v = b2 * v + (1.0 - b2) * grad * grad  # exp_avg_sq.mul_(beta2).addcmul_(grad, grad, 1 - beta2)
    return z - step_size * (m / (sqrt(v) / bias2_sqrt + ADAM_EPS)), m, v


def fused_adam_step(loss: ca.Function) -> ca.Function:
    """``(z, m, v, p, [step size, √bias2, β₁, β₂]) -> (z', m', v', loss, loss + Σ grad, x_K)`` from ``loss``.

    One call evaluates the loss and its gradient at ``z`` and makes Adam's
    update; the fifth output is NaN or infinite when the loss or any gradient
    entry is (one number for the caller to test).
    """
    symbol = ca.MX if loss.is_a("MXFunction") else ca.SX
    z, m, v = (symbol.sym(name, *loss.size_in(0)) for name in ("z", "m", "v"))
    p, scalars = symbol.sym("p", loss.size_in(1)), symbol.sym("s", 4)
    value, grad, end = loss(z, p)
    updated = adam_update(z, m, v, grad, scalars[0], scalars[1], (scalars[2], scalars[3]), ca.sqrt)
    check = value + ca.sum1(ca.sum2(grad))
    return ca.Function("flipnlp_adam_step", [z, m, v, p, scalars], [*updated, value, check, end])


class FusedAdam:
    """Adam on the CasADi route, one call of :func:`fused_adam_step` per iteration.

    The iterate, moments and outputs live in numpy arrays bound to the
    function's buffers; two bindings alternate (A → B, then B → A), so
    nothing is copied or converted between iterations.
    """

    def __init__(self, problem: Problem, settings: AdamSettings, z0: np.ndarray, evaluation: Evaluation):
        def make(symbol):
            return fused_adam_step(casadi_loss_function(problem, settings, symbol))

        function, self.build = _built("adam step", problem, settings, evaluation, make)
        n = 2 * problem.nodes
        self._shape = (2, problem.nodes)
        self._z = [np.ravel(z0, order="F").astype(float), np.zeros(n)]
        self._moments = [(np.zeros(n), np.zeros(n)), (np.zeros(n), np.zeros(n))]
        self._scalars = np.array([0.0, 0.0, *settings.betas])
        self._loss, self._check, self._end = np.zeros(1), np.zeros(1), np.zeros(problem.x0.size)
        p = parameter_vector(problem)
        self._bindings = []
        for a, b in ((0, 1), (1, 0)):
            inputs = [self._z[a], *self._moments[a], p, self._scalars]
            outputs = [self._z[b], *self._moments[b], self._loss, self._check, self._end]
            self._bindings.append(_bind(function, inputs, outputs))
        self._side = 0

    @property
    def evaluated(self) -> np.ndarray:
        """The iterate (2, K) at which the last :meth:`advance` evaluated the loss."""
        return self._z[1 - self._side].reshape(self._shape, order="F")

    def advance(self, step_size: float, bias2_sqrt: float) -> tuple[float, float, np.ndarray]:
        """Evaluate at the current iterate and step: ``(loss, finiteness check, x_K)``."""
        self._scalars[0], self._scalars[1] = step_size, bias2_sqrt
        self._bindings[self._side][1]()
        self._side = 1 - self._side
        return self._loss[0], self._check[0], self._end


class EagerAdam:
    """Adam around any ``z -> (loss, grad, x_K)`` (the torch routes): :func:`adam_update` in numpy."""

    def __init__(self, f, z0: np.ndarray, betas: tuple[float, float]):
        self.f, self.betas, self.build = f, betas, f.build
        self.z = np.array(z0, dtype=float)
        self.m, self.v = np.zeros_like(self.z), np.zeros_like(self.z)
        self.evaluated = self.z

    def advance(self, step_size: float, bias2_sqrt: float) -> tuple[float, float, np.ndarray]:
        """As :meth:`FusedAdam.advance`."""
        loss, grad, end = self.f(self.z)
        self.evaluated, check = self.z, loss + grad.sum()
        if math.isfinite(check):  # run_adam stops at a non-finite one: no update to make
            self.z, self.m, self.v = adam_update(
                self.z, self.m, self.v, grad, step_size, bias2_sqrt, self.betas, np.sqrt
            )
        return loss, check, end


def adam_stepper(problem: Problem, settings: AdamSettings, z0: np.ndarray, evaluation: Evaluation):
    """The Adam iteration of ``settings.grad``: :class:`FusedAdam` (CasADi) or :class:`EagerAdam` (torch)."""
    if settings.grad == "casadi":
        return FusedAdam(problem, settings, z0, evaluation)
    return EagerAdam(loss_and_grad(problem, settings), z0, settings.betas)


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
    evaluation: Evaluation = IN_VM,
) -> AdamResult:
    """Optimise the controls with Adam and a cosine-annealed learning rate.

    Stops early on Ctrl-C (status ``interrupted``) or a non-finite loss or
    gradient (status ``non-finite at iteration N``); the best finite iterate
    is always returned. ``evaluation`` says whether the CasADi route runs from cached C.

    Raises
    ------
    ValueError
        ``problem`` has a non-uniform grid: the paper's method rolls out K equal intervals.
    """
    if not problem.uniform:
        raise ValueError("Adam: the paper's method needs a uniform time grid (a refined grid is Ipopt's)")
    if z0 is None:
        z0 = raw_from_controls(simple_initial_guess(problem)[1], problem)
    stepper = adam_stepper(problem, settings, z0, evaluation)
    lrs = cosine_learning_rates(settings)
    corrections = [bias_corrections(lr, settings.betas, it + 1) for it, lr in enumerate(lrs.tolist())]
    losses, ends = np.empty(settings.iterations), np.empty((settings.iterations, problem.x0.size))
    best_loss, best_z, best_it, done = math.inf, np.array(z0, dtype=float), 0, 0
    status = "completed"
    t0 = time.perf_counter()
    with steps_progress("Adam", settings.iterations, enabled=progress, show_miss=True) as bar:
        try:
            for it, (step_size, bias2_sqrt) in enumerate(corrections):
                loss, check, end = stepper.advance(step_size, bias2_sqrt)
                if not math.isfinite(check):  # the loss or a gradient entry is NaN or inf
                    status = f"non-finite at iteration {it}"
                    break
                losses[it], ends[it], done = loss, end, it + 1
                if loss < best_loss:
                    best_loss, best_it = loss, it
                    best_z[:] = stepper.evaluated
                bar.update(it + 1, loss, lambda end=ends[it]: float(_miss(problem, end[None])[0][0]))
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
        objective=float(objective(states[6, 0], states[6, -1], controls, problem.final_time, problem, numpy_ops)),
        iterations=done,
        best_iteration=best_it,
        status=status,
        solve_time_s=elapsed,
        build=stepper.build,
        history=history,
    )


def _miss(problem: Problem, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Terminal position [m] and velocity [m/s] errors of end states ``ends`` (N, 8)."""
    err = (ends[:, :6] - problem.target) * problem.scales.state_si[:6]
    return np.hypot(err[:, 0], err[:, 1]), np.hypot(err[:, 3], err[:, 4])
