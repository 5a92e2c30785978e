"""Parametric sensitivity of the Ipopt optimum: what fuel and objective cost per unit of each parameter.

At a KKT point ``w*(p)`` of ``min f(w, p)  s.t.  g(w, p) = 0,  lbx <= w <= ubx``
with strict complementarity, the active bounds stay active and the rest of
the solution moves with ``p`` by the linearised KKT system

    [ H_FF  A_Fᵀ ] [ dw_F ]     [ ∂²L/∂w_F∂p ]
    [ A_F    0   ] [ dλ   ] = − [ ∂g/∂p      ]

(``L = f + λᵀg``, ``F`` the variables off their bounds), so
``d fuel / dp = ∇_w fuel · dw/dp``. The objective needs no solve: by the
envelope theorem ``dJ*/dp = ∂L/∂p``, which CasADi returns as ``-lam_p``.
Bounds (the throttle floor, the gimbal limit, the pad) enter the same way: the
variables on a moved bound move with it. The throttle floor and the gimbal
limit also rescale the objective's smoothness term (it divides by the
controls' ranges), which :func:`_range_terms` adds to both derivatives.
Every number is converted to SI per a stated unit (``docs/model.md``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from flipnlp.model.dynamics import N_STATES
from flipnlp.problem import Problem, control_spacing, parameter_vector
from flipnlp.sections import ConstantDragAero
from flipnlp.solvers.nlp import FlipNlp, NlpResult, active_mask


@dataclass(frozen=True)
class Sensitivity:
    """``d_fuel_kg`` and ``d_objective`` [-] per ``per`` (e.g. ``"+0.1 C_D"``) of one parameter."""

    d_fuel_kg: float
    d_objective: float
    per: str

    def to_dict(self) -> dict:
        return {"d_fuel_kg": self.d_fuel_kg, "per": self.per, "d_objective": self.d_objective}


PARAMETERS = {
    "drag_coefficient": "+0.1 C_D",
    "target_x_m": "+1 m of target x",
    "target_y_m": "+1 m of target y (the pad moves with it)",
    "final_time_s": "+1 s of t_f",
    "thrust_max_n": "+1 kN of full thrust",
    "isp_s": "+1 s of I_sp",
    "inertia_kgm2": "+1e6 kg m² of J_z",
    "throttle_min": "+1 % of full thrust on the throttle floor",
    "gimbal_max_deg": "+1° of gimbal limit",
}
"""The reported parameters and the step each sensitivity is quoted per."""


def shifted(problem: Problem, name: str, steps: float = 1.0) -> Problem:
    """``problem`` with parameter ``name`` moved by ``steps`` of its unit (:data:`PARAMETERS`)."""
    s, p = problem.scales, problem.params
    if name == "drag_coefficient":
        cd = problem.case.aero.drag_coefficient
        aero = dataclasses.replace(p.aero, drag_factor=p.aero.drag_factor * (cd + 0.1 * steps) / cd)
        return dataclasses.replace(problem, params=dataclasses.replace(p, aero=aero))
    if name in ("target_x_m", "target_y_m"):
        i, delta = ("target_x_m", "target_y_m").index(name), steps / s.length_m
        target = problem.target.copy()
        target[i] += delta
        height = problem.height_min + (delta if i == 1 else 0.0)
        return dataclasses.replace(problem, target=target, height_min=height)
    if name == "final_time_s":
        return dataclasses.replace(problem, final_time=problem.final_time + steps / s.time_s)
    if name == "throttle_min":
        lo, hi = problem.throttle_bounds
        return dataclasses.replace(problem, throttle_bounds=(lo + 0.01 * steps, hi))
    if name == "gimbal_max_deg":
        return dataclasses.replace(problem, gimbal_max=problem.gimbal_max + np.radians(steps))
    moved = {
        "thrust_max_n": ("thrust_max", 1e3 / s.force_n),
        "isp_s": ("exhaust_velocity", problem.case.environment.gravity_mps2 / s.velocity_mps),
        "inertia_kgm2": ("inertia", 1e6 / (s.mass_kg * s.length_m**2)),
    }
    field, unit = moved[name]
    return dataclasses.replace(problem, params=dataclasses.replace(p, **{field: getattr(p, field) + steps * unit}))


def reported(problem: Problem, free_time: bool) -> list[str]:
    """The parameters that apply: C_D only for constant drag, t_f only when it is fixed."""
    names = list(PARAMETERS)
    if not isinstance(problem.case.aero, ConstantDragAero):
        names.remove("drag_coefficient")
    if free_time:
        names.remove("final_time_s")
    return names


def _range_terms(problem: Problem, result: NlpResult, moved: Problem, size: int) -> tuple[np.ndarray, float]:
    """What a change of the controls' ranges does to the smoothness term: ``(d ∇_w f, d f)`` for ``moved``.

    ``S_i = w Σ_k (Δu_i,k)² / (range_i² h_k)`` gives ``dS_i = −2 S_i dr_i / r_i`` and ``d∇S_i = −2 ∇S_i dr_i / r_i``.
    """
    K = problem.nodes
    h = result.final_time * control_spacing(problem.grid)
    grad, value = np.zeros(size), 0.0
    for i, (r, moved_r) in enumerate(zip(problem.control_range, moved.control_range, strict=True)):
        if moved_r == r:
            continue
        du = np.diff(result.controls[i]) / h
        smooth = problem.smoothness_weight * float(du @ (du * h)) / (r * r)
        gradient = 2.0 * problem.smoothness_weight / (r * r) * (np.append(0.0, du) - np.append(du, 0.0))
        index = N_STATES * (K + 1) + i + 2 * np.arange(K)  # U follows X in the decision vector, column by column
        grad[index] += -2.0 * gradient * (moved_r - r) / r
        value += -2.0 * smooth * (moved_r - r) / r
    return grad, value


def sensitivities(nlp: FlipNlp, result: NlpResult, problem: Problem | None = None) -> dict[str, Sensitivity]:
    """Fuel and objective sensitivities of a converged ``result`` of ``nlp`` (for ``problem``'s values).

    Raises
    ------
    ValueError
        ``result`` did not converge (no KKT point to linearise about).
    """
    if not result.converged:
        raise ValueError(f"sensitivities need a converged optimum, got {result.status}")
    if nlp.phased:
        raise ValueError("sensitivities: not for a phased problem (its limits are per phase, not the parameters moved)")
    problem = problem or nlp.problem
    w, p, f, g = (nlp._nlp[k] for k in ("x", "p", "f", "g"))
    lam = ca.MX.sym("lam", g.numel())
    lagrangian = f + ca.dot(lam, g)
    grad_w = ca.gradient(lagrangian, w)
    terms = ca.Function(
        "kkt_terms",
        [w, p, lam],
        [ca.hessian(lagrangian, w)[0], ca.jacobian(grad_w, p), ca.jacobian(g, w), ca.jacobian(g, p)],
    )
    w_opt = result.decision
    values = parameter_vector(problem)
    H, Hwp, A, Gp = (np.asarray(ca.densify(m)) for m in terms(w_opt, values, result.multipliers["lam_g"]))
    lbx, ubx = nlp.bounds(problem)
    active, at_upper = active_mask(w_opt, result.multipliers["lam_x"], lbx, ubx)
    free = ~active
    nf, m = int(free.sum()), A.shape[0]
    kkt = np.zeros((nf + m, nf + m))
    kkt[:nf, :nf] = H[np.ix_(free, free)]
    kkt[:nf, nf:] = A[:, free].T
    kkt[nf:, :nf] = A[:, free]
    K = problem.nodes
    fuel_gradient = np.zeros(w_opt.size)
    fuel_gradient[6], fuel_gradient[N_STATES * K + 6] = 1.0, -1.0  # m_0 - m_K; X is stored column by column
    names = reported(problem, nlp.free_time)
    steps, moves, rhs, direct = [], [], [], []
    for name in names:
        moved = shifted(problem, name)
        dp = parameter_vector(moved) - values  # the maps are linear: one unit step is exact
        lo, hi = nlp.bounds(moved)
        with np.errstate(invalid="ignore"):  # inf - inf where a variable has no bound: no move
            dbound = np.nan_to_num(np.where(at_upper, hi - ubx, lo - lbx), nan=0.0)
        fixed = np.where(free, 0.0, dbound)  # active bounds stay active: those variables move with their bound
        range_grad, range_value = _range_terms(problem, result, moved, w_opt.size)
        steps.append(dp)
        moves.append(fixed)
        direct.append(range_value)
        stationarity = Hwp[free] @ dp + H[:, ~free][free] @ fixed[~free] + range_grad[free]
        rhs.append(-np.concatenate([stationarity, Gp @ dp + A[:, ~free] @ fixed[~free]]))
    solution = np.linalg.lstsq(kkt, np.stack(rhs, axis=1), rcond=None)[0]  # one factorisation for all parameters
    out = {}
    for j, name in enumerate(names):
        dw = moves[j].copy()
        dw[free] = solution[:nf, j]
        d_fuel = problem.scales.mass_kg * float(fuel_gradient @ dw)
        d_objective = float(-result.multipliers["lam_p"] @ steps[j] - result.multipliers["lam_x"] @ moves[j])
        d_objective += float(direct[j])
        out[name] = Sensitivity(d_fuel, d_objective, PARAMETERS[name])
    return out
