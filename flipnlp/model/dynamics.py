"""The 3-DoF flip-landing dynamics, written once for every backend.

Everything here is non-dimensional (see :class:`flipnlp.problem.Scales`).

State ``x`` (8): ``[x, y, theta, vx, vy, omega, m, delta_d]`` — position, pitch
from +x counter-clockwise [rad], velocity, pitch rate, mass and the actual
gimbal deflection [rad]. Control ``u`` (2): ``[throttle, delta_cmd]`` —
thrust as a fraction of ``thrust_max`` and the commanded gimbal [rad]. A
positive gimbal deflection gives a counter-clockwise (positive) torque.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, Protocol

from flipnlp.model.backends import ops_for

STATE_NAMES = ("x", "y", "theta", "vx", "vy", "omega", "mass", "gimbal")
CONTROL_NAMES = ("throttle", "gimbal_cmd")
N_STATES = len(STATE_NAMES)
N_CONTROLS = len(CONTROL_NAMES)


class AeroModel(Protocol):
    factor_field: ClassVar[str]  # the field that scales every aerodynamic force (an NLP parameter)
    crossflow: float  # the blend towards a crossflow body's aerodynamics, see :func:`crossflow_correction`
    axial_ratio: float  # ... and that body's axial force over its normal force, less 1 (both NLP parameters)

    def __call__(self, x, ops) -> tuple:
        """Return aerodynamic force ``(fx, fy)`` and moment about the CG ``m``."""


@dataclass(frozen=True)
class ConstantDrag:
    """Paper section 4.1: drag only, ``F = -k |v| v``, fixed centre of pressure.

    Parameters
    ----------
    drag_factor : ½ ρ C_D S_ref, non-dimensional.
    cp_arm : distance from the CG to the centre of pressure towards the nose.
    speed_floor : regularisation of ``|v|`` so its gradient is finite at rest.
    crossflow, axial_ratio : the blend towards a crossflow body, :func:`crossflow_correction` (0, 0: the
        paper's model; the closed loop's estimator may fit them).
    """

    drag_factor: float
    cp_arm: float
    speed_floor: float
    crossflow: float = 0.0
    axial_ratio: float = 0.0
    factor_field: ClassVar[str] = "drag_factor"

    def __call__(self, x, ops):
        vx, vy = x[3], x[4]
        speed = ops.sqrt(vx * vx + vy * vy + self.speed_floor**2)
        fx, fy = -self.drag_factor * speed * vx, -self.drag_factor * speed * vy
        fx, fy = with_crossflow(self, self.drag_factor, fx, fy, x, speed, ops)
        return fx, fy, moment_about_cg(x[2], self.cp_arm, fx, fy, ops)


def with_crossflow(aero: AeroModel, scale, fx, fy, x, speed, ops):
    """``(fx, fy)`` plus :func:`crossflow_correction` with ``aero``'s blend on the force ``scale``; unchanged
    (the same graph) when both its numbers are exactly 0."""
    if is_zero(aero.crossflow) and is_zero(aero.axial_ratio):
        return fx, fy
    dfx, dfy = crossflow_correction(scale, aero.crossflow, aero.axial_ratio, x, speed, ops)
    return fx + dfx, fy + dfy


def crossflow_correction(scale, crossflow, axial_ratio, x, speed, ops):
    """The force ``(fx, fy)`` that blends a drag ``-k |v| v`` (``k`` = ``scale``) towards a crossflow body.

    In body axes (``e_x`` to the nose, ``e_n`` turned +90°), with α from ``e_x`` to the air-relative
    velocity of ``x`` (``speed`` its norm) and ``c`` = ``crossflow``, ``r`` = ``axial_ratio``, the
    blended force is ``-k |v|² [((1 - c) sin α + c sin α |sin α|) e_n + ((1 - c) cos α + c (1 + r)
    cos α |cos α|) e_x]``: at ``c = 0`` the drag alone, at ``c = 1`` the normal force of a body in
    crossflow (``sin α |sin α|``, Jorgensen's viscous term; its lift peaks near 125°) with an axial
    force ``1 + r`` times as large (docs/model.md). Returned: the blend less the drag.
    """
    cos_t, sin_t = ops.cos(x[2]), ops.sin(x[2])
    vx, vy = x[3], x[4]
    along, across = (vx * cos_t + vy * sin_t) / speed, (vy * cos_t - vx * sin_t) / speed  # cos α, sin α
    k = scale * speed * speed
    normal = -k * crossflow * (across * ops.abs(across) - across)
    axial = -k * crossflow * ((1.0 + axial_ratio) * along * ops.abs(along) - along)
    return axial * cos_t - normal * sin_t, axial * sin_t + normal * cos_t


def is_zero(value) -> bool:
    """A number that is exactly 0 (a symbol never is): the term it scales is left out of the graph."""
    return isinstance(value, (int, float)) and value == 0.0


def moment_about_cg(theta, arm, fx, fy, ops):
    """z-moment of a force applied ``arm`` ahead of the CG along the body axis."""
    return arm * (ops.cos(theta) * fy - ops.sin(theta) * fx)


@dataclass(frozen=True)
class ModelParams:
    """Non-dimensional vehicle parameters consumed by :func:`dynamics`."""

    thrust_max: float
    exhaust_velocity: float
    gravity: float
    inertia: float
    engine_arm: float
    gimbal_time_constant: float
    aero: AeroModel
    gimbal_rate_max: float = math.inf  # the servo's slew rate (inf: a linear lag), see :func:`gimbal_rate`
    wind_x: float = 0.0  # air velocity over the ground; the aerodynamics see x' - wind
    wind_y: float = 0.0
    density_scale_height: float = math.inf  # air density rho0 exp(-(y - density_base_y) / this) (inf: constant)
    density_base_y: float = 0.0  # where the density is the aerodynamics' own (rho0)
    aero_shape_free: bool = False  # the aero's crossflow blend and axial ratio are solver parameters (else constants)


MODEL_PARAMETERS = (
    *("thrust_max", "exhaust_velocity", "inertia", "aero_factor", "wind_x", "wind_y"),
    *("crossflow", "axial_ratio"),
)
"""The vehicle and air numbers that enter a built solver as parameters, not constants (in this order); the
last two only with ``aero_shape_free`` (:class:`ModelParams`), else they are ignored and the graph is the
paper's drag."""


def model_parameter_values(p: ModelParams) -> list[float]:
    """The values of :data:`MODEL_PARAMETERS` in ``p`` (non-dimensional)."""
    aero_factor = getattr(p.aero, p.aero.factor_field)
    shape = [p.aero.crossflow, p.aero.axial_ratio]
    return [p.thrust_max, p.exhaust_velocity, p.inertia, aero_factor, p.wind_x, p.wind_y, *shape]


def with_model_parameters(p: ModelParams, theta) -> ModelParams:
    """``p`` with the :data:`MODEL_PARAMETERS` taken from ``theta`` (numbers or symbols; the aerodynamics'
    shape only when ``p.aero_shape_free``)."""
    thrust_max, exhaust_velocity, inertia, aero_factor, wind_x, wind_y, crossflow, axial_ratio = (
        theta[i] for i in range(len(MODEL_PARAMETERS))
    )
    shape = {"crossflow": crossflow, "axial_ratio": axial_ratio} if p.aero_shape_free else {}
    aero = dataclasses.replace(p.aero, **{p.aero.factor_field: aero_factor}, **shape)
    return dataclasses.replace(
        p,
        thrust_max=thrust_max,
        exhaust_velocity=exhaust_velocity,
        inertia=inertia,
        aero=aero,
        wind_x=wind_x,
        wind_y=wind_y,
    )


def dynamics(x, u, p: ModelParams, ops=None):
    """Time derivative of the state, ``dx/dt = f(x, u)`` (non-dimensional)."""
    ops = ops or ops_for(x)
    theta, vx, vy, omega, mass, delta = x[2], x[3], x[4], x[5], x[6], x[7]
    thrust = u[0] * p.thrust_max
    thrust_angle = theta - delta
    fax, fay, moment_aero = p.aero(air_relative(x, p, ops), ops)
    if not math.isinf(p.density_scale_height):  # thinner air above the base: every aerodynamic load scales with rho
        ratio = ops.exp((p.density_base_y - x[1]) / p.density_scale_height)
        fax, fay, moment_aero = ratio * fax, ratio * fay, ratio * moment_aero
    ax = (thrust * ops.cos(thrust_angle) + fax) / mass
    ay = (thrust * ops.sin(thrust_angle) + fay) / mass - p.gravity
    moment_engine = engine_torque(x, u, p, ops)
    return ops.stack(
        [
            vx,
            vy,
            omega,
            ax,
            ay,
            (moment_engine + moment_aero) / p.inertia,
            -thrust / p.exhaust_velocity,
            gimbal_rate(u[1] - delta, p, ops),
        ]
    )


def gimbal_rate(error, p: ModelParams, ops):
    """The actual gimbal's rate for a command ``error`` = command − actual [rad per time unit].

    A first-order lag, ``error / T_d``; with a finite ``gimbal_rate_max`` r a saturating servo,
    ``r tanh(error / (T_d r))``: the same lag for small errors, never faster than r (docs/model.md).
    """
    lag_rate = error / p.gimbal_time_constant
    if math.isinf(p.gimbal_rate_max):
        return lag_rate  # the lag alone: the same graph as a model without a servo limit
    return p.gimbal_rate_max * ops.tanh(lag_rate / p.gimbal_rate_max)


def gimbal_error_at_rate(rate: float, p: ModelParams) -> float:
    """The command error at which :func:`gimbal_rate` reaches ``rate`` (inf: the servo never does)."""
    if math.isinf(p.gimbal_rate_max):
        return rate * p.gimbal_time_constant
    if rate >= p.gimbal_rate_max:
        return math.inf
    return p.gimbal_time_constant * p.gimbal_rate_max * math.atanh(rate / p.gimbal_rate_max)


def air_relative(x, p: ModelParams, ops):
    """``x`` with the velocity over the ground replaced by the velocity through the air."""
    if is_zero(p.wind_x) and is_zero(p.wind_y):
        return x  # still air: the same graph as a model without wind
    return ops.stack([x[0], x[1], x[2], x[3] - p.wind_x, x[4] - p.wind_y, x[5], x[6], x[7]])


def rk4_step(f: Callable, x, u, dt, substeps: int = 1):
    """Advance ``x`` by ``dt`` with ``substeps`` classic RK4 steps, ``u`` held."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def engine_torque(x, u, p: ModelParams, ops=None):
    """Engine pitch torque (non-dimensional), for reports and plots."""
    ops = ops or ops_for(x)
    return p.engine_arm * u[0] * p.thrust_max * ops.sin(x[7])
