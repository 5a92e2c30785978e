"""The paper's method: Adam on the control sequence through an unrolled rollout.

Decision variables are the raw K×2 sequence ``z``; the controls are a smooth
map of it onto the actuator box (``u = mid + half·tanh z``), so throttle and
gimbal limits hold by construction. The loss is the NLP objective plus
penalties on the terminal error (in units of the case tolerances) and on
flying below the pad or below the dry mass. Adam's settings (β, cosine
annealed learning rate) are the paper's defaults from the case file.

Three gradient routes give the same gradient (``tests/test_adam.py``):

``casadi``  the loss and its gradient as one CasADi SX function (fast);
``torch``   plain torch autograd through the unrolled RK4 rollout (reference);
``adjoint`` torchdiffeq ``odeint_adjoint`` per control interval (Neural ODE).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import torch

from flipnlp.backends import casadi_ops, numpy_ops, ops_for, torch_ops
from flipnlp.model import dynamics, rk4_step
from flipnlp.problem import TERMINAL_STATES, Problem, objective, simple_initial_guess
from flipnlp.progress import steps_progress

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
        if values.get("grad", "casadi") not in GRAD_ROUTES:
            raise ValueError(f"grad: expected one of {GRAD_ROUTES}, got {values['grad']!r}")
        return cls(**values)


def raw_scale(problem: Problem) -> np.ndarray:
    """Scale of ``z`` so that, at the centre of the box, one unit of ``z`` is one
    unit of the paper's non-dimensional control (thrust in ``M V²/L``, gimbal
    in rad); the paper's learning rates then keep their meaning."""
    half = 0.5 * (problem.control_upper - problem.control_lower)
    return half * np.array([problem.params.thrust_max, 1.0])


def controls_from_raw(z, problem: Problem, ops=None):
    """Map raw parameters ``z`` (2, K) smoothly into the actuator box."""
    ops = ops or ops_for(z)
    lo, hi = problem.control_lower, problem.control_upper
    mid, half, c = 0.5 * (lo + hi), 0.5 * (hi - lo), raw_scale(problem)
    return ops.stack([mid[i] + half[i] * ops.tanh(z[i, :] / c[i]) for i in range(2)])


def raw_from_controls(controls: np.ndarray, problem: Problem) -> np.ndarray:
    """Inverse of :func:`controls_from_raw` (controls clipped just inside the box)."""
    lo, hi = problem.control_lower[:, None], problem.control_upper[:, None]
    s = np.clip((2.0 * controls - (lo + hi)) / (hi - lo), -1 + 1e-9, 1 - 1e-9)
    return raw_scale(problem)[:, None] * np.arctanh(s)


def rollout(problem: Problem, controls, dt, ops=None) -> list:
    """States x_0..x_K (a list) of the RK4 map under zero-order-hold controls."""
    ops = ops or ops_for(controls)
    p = problem.params
    f = lambda x, u: dynamics(x, u, p, ops)  # noqa: E731
    x0 = torch.as_tensor(problem.x0, dtype=controls.dtype) if ops is torch_ops else problem.x0
    states = [x0]
    for k in range(controls.shape[1]):
        states.append(rk4_step(f, states[-1], controls[:, k], dt, problem.substeps))
    return states


def terminal_scale(problem: Problem) -> np.ndarray:
    """The case tolerances as non-dimensional scales of x, y, θ, vx, vy, ω."""
    tol = problem.case.tolerance
    si = np.array(
        [
            tol.position_m,
            tol.position_m,
            math.radians(tol.pitch_deg),
            tol.velocity_mps,
            tol.velocity_mps,
            math.radians(tol.pitch_rate_degps),
        ]
    )
    return si / problem.scales.state_si[TERMINAL_STATES]


def penalty_loss(states: list, controls, dt, problem: Problem, settings: AdamSettings, ops=None):
    """NLP objective + terminal and path penalties (the Adam loss)."""
    ops = ops or ops_for(controls)
    end = states[-1]
    scale = terminal_scale(problem)
    terminal = 0.0
    for i in range(6):
        terminal = terminal + ((end[i] - problem.target[i]) / scale[i]) ** 2
    depth_unit = scale[0]
    mass_unit = 1e-3 * (problem.mass_bounds[1] - problem.mass_bounds[0])
    path = 0.0
    for x in states[1:]:
        path = path + ops.relu((problem.height_min - x[1]) / depth_unit) ** 2
        path = path + ops.relu((problem.mass_bounds[0] - x[6]) / mass_unit) ** 2
    fuel_and_smoothness = objective(states[0][6], end[6], controls, dt, problem, ops)
    return fuel_and_smoothness + settings.terminal_weight * terminal + settings.path_weight * path


class CasadiLoss:
    """``z -> (loss, dloss/dz, x_K)`` as one SX function: the fast gradient route."""

    def __init__(self, problem: Problem, settings: AdamSettings):
        K = problem.nodes
        dt = problem.final_time / K
        z = ca.SX.sym("z", 2, K)
        u = controls_from_raw(z, problem, casadi_ops)
        states = rollout(problem, u, dt, casadi_ops)
        loss = penalty_loss(states, u, dt, problem, settings, casadi_ops)
        self._fn = ca.Function("adam_loss", [z], [loss, ca.gradient(loss, z), states[-1]])

    def __call__(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        loss, grad, end = self._fn(z)
        return float(loss), np.asarray(grad), np.asarray(end).ravel()


class _IntervalField(torch.nn.Module):
    """Right-hand side on one control interval; ``u`` is the interval's control."""

    def __init__(self, problem: Problem, u: torch.Tensor):
        super().__init__()
        self.params, self.u = problem.params, u

    def forward(self, t, x):
        return dynamics(x, self.u, self.params, torch_ops)


def adjoint_rollout(problem: Problem, controls: torch.Tensor, dt: float) -> list:
    """States x_0..x_K integrated interval by interval with torchdiffeq's adjoint.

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
    return states


def torch_loss(z: torch.Tensor, problem: Problem, settings: AdamSettings, route: str):
    """Loss and terminal state by the torch routes (``torch`` or ``adjoint``)."""
    dt = problem.final_time / problem.nodes
    u = controls_from_raw(z, problem, torch_ops)
    states = rollout(problem, u, dt, torch_ops) if route == "torch" else adjoint_rollout(problem, u, dt)
    return penalty_loss(states, u, dt, problem, settings, torch_ops), states[-1]


def loss_and_grad(problem: Problem, settings: AdamSettings):
    """Return ``f(z) -> (loss, grad, x_K)`` for the route in ``settings.grad``."""
    if settings.grad == "casadi":
        return CasadiLoss(problem, settings)

    def evaluate(z: np.ndarray):
        zt = torch.tensor(z, dtype=torch.float64, requires_grad=True)
        loss, end = torch_loss(zt, problem, settings, settings.grad)
        loss.backward()
        return float(loss.detach()), zt.grad.numpy(), end.detach().numpy()

    return evaluate


@dataclass
class AdamResult:
    """Adam's best iterate (non-dimensional) and its history."""

    controls: np.ndarray
    states: np.ndarray
    final_time: float
    loss: float
    objective: float
    iterations: int
    best_iteration: int
    status: str
    solve_time_s: float
    history: dict = field(repr=False, default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.status == "completed"


def run_adam(
    problem: Problem,
    settings: AdamSettings,
    z0: np.ndarray | None = None,
    progress: bool = False,
) -> AdamResult:
    """Optimise the controls with Adam (torch.optim) and a cosine-annealed learning rate.

    Stops early on Ctrl-C (status ``interrupted``) or a non-finite loss or
    gradient (status ``non-finite at iteration N``); the best finite iterate
    is always returned.
    """
    if z0 is None:
        z0 = raw_from_controls(simple_initial_guess(problem)[1], problem)
    f = loss_and_grad(problem, settings)
    z = torch.tensor(z0, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([z], lr=settings.lr_max, betas=settings.betas)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(settings.iterations, 1), eta_min=settings.lr_min)
    scale = problem.scales.state_si
    target = problem.target
    history = {"loss": [], "lr": [], "position_error_m": [], "velocity_error_mps": []}
    best = (math.inf, z0.copy(), 0)
    status = "completed"
    t0 = time.perf_counter()
    with steps_progress("Adam", settings.iterations, enabled=progress, show_miss=True) as bar:
        try:
            for it in range(settings.iterations):
                loss, grad, end = f(z.detach().numpy())
                if not (math.isfinite(loss) and np.all(np.isfinite(grad))):
                    status = f"non-finite at iteration {it}"
                    break
                err = (end[:6] - target) * scale[:6]
                history["loss"].append(loss)
                history["lr"].append(opt.param_groups[0]["lr"])
                history["position_error_m"].append(float(np.hypot(err[0], err[1])))
                history["velocity_error_mps"].append(float(np.hypot(err[3], err[4])))
                if loss < best[0]:
                    best = (loss, z.detach().numpy().copy(), it)
                z.grad = torch.from_numpy(grad)
                opt.step()
                sched.step()
                bar.update(it + 1, loss, history["position_error_m"][-1])
        except KeyboardInterrupt:
            status = "interrupted"
    elapsed = time.perf_counter() - t0
    controls = controls_from_raw(best[1], problem, numpy_ops)
    dt = problem.final_time / problem.nodes
    states = np.stack(rollout(problem, controls, dt, numpy_ops), axis=1)
    return AdamResult(
        controls=controls,
        states=states,
        final_time=problem.final_time,
        loss=best[0],
        objective=float(objective(states[6, 0], states[6, -1], controls, dt, problem, numpy_ops)),
        iterations=len(history["loss"]),
        best_iteration=best[2],
        status=status,
        solve_time_s=elapsed,
        history=history,
    )
