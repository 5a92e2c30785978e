"""The model is written once: numpy, torch and CasADi must evaluate it identically."""

import dataclasses

import casadi as ca
import numpy as np
import pytest
import torch

from flipnlp import build_problem, load_case
from flipnlp.model.backends import numpy_ops, scalar_ops, torch_ops
from flipnlp.model.dynamics import dynamics, model_parameter_values, rk4_step
from flipnlp.transcription.schemes import continuous_rhs, discrete_map

from helpers import shape_free, small_problem


def random_points(problem, n=25, seed=0):
    rng = np.random.default_rng(seed)
    x = problem.x0[:, None] + rng.normal(scale=[2, 2, 1, 0.2, 0.2, 0.05, 0.3, 0.1], size=(n, 8)).T
    x[6] = np.abs(x[6]) + 4.0  # positive mass
    u = np.vstack([rng.uniform(0.25, 1.0, n), rng.uniform(-0.17, 0.17, n)])
    return x, u


@pytest.mark.parametrize("cd, shape", [(0.5, (0.0, 0.0)), (1.0, (0.0, 0.0)), (1.5, (0.0, 0.0)), (1.0, (0.7, -0.6))])
def test_dynamics_agree_across_backends(cd, shape):
    problem = shape_free(small_problem(cd))
    f_ca = continuous_rhs(problem)  # built with the shape's two parameters: their values come with theta
    aero = dataclasses.replace(problem.params.aero, crossflow=shape[0], axial_ratio=shape[1])
    params = dataclasses.replace(problem.params, aero=aero)
    xs, us = random_points(problem)
    for x, u in zip(xs.T, us.T, strict=True):
        ref = dynamics(x, u, params, numpy_ops)
        via_torch = dynamics(torch.tensor(x), torch.tensor(u), params, torch_ops).numpy()
        via_casadi = np.asarray(f_ca(x, u, model_parameter_values(params))).ravel()
        via_floats = dynamics(x.tolist(), u.tolist(), params, scalar_ops)  # the verifier's route
        np.testing.assert_allclose(via_torch, ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(via_casadi, ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(via_floats, ref, rtol=1e-14, atol=1e-15)  # libm's sin and cos against numpy's


def test_a_solver_ignores_the_shape_unless_it_is_free(problem1):
    """Without ``aero_shape_free`` the built function is the paper's drag, whatever theta's shape entries say."""
    f_ca = continuous_rhs(problem1)
    theta = model_parameter_values(problem1.params)
    theta[-2:] = 0.7, -0.6
    xs, us = random_points(problem1, n=5)
    for x, u in zip(xs.T, us.T, strict=True):
        ref = dynamics(x, u, problem1.params, numpy_ops)
        np.testing.assert_allclose(np.asarray(f_ca(x, u, theta)).ravel(), ref, rtol=1e-12, atol=1e-15)
    t = ca.SX.sym("theta", len(theta))
    for problem, depends in ((problem1, False), (shape_free(problem1), True)):
        xdot = continuous_rhs(problem)(ca.SX.sym("x", 8), ca.SX.sym("u", 2), t)
        assert ca.depends_on(xdot, t[-2:]) == depends


def test_batched_numpy_matches_pointwise(problem1):
    xs, us = random_points(problem1)
    batched = dynamics(xs, us, problem1.params, numpy_ops)
    pointwise = np.stack([dynamics(x, u, problem1.params, numpy_ops) for x, u in zip(xs.T, us.T, strict=True)], 1)
    np.testing.assert_allclose(batched, pointwise, rtol=1e-14)


def test_rk4_map_agrees_across_backends(problem1):
    F = discrete_map(problem1)
    xs, us = random_points(problem1, n=5)
    dt = problem1.final_time / problem1.nodes
    for x, u in zip(xs.T, us.T, strict=True):
        ref = rk4_step(lambda a, b: dynamics(a, b, problem1.params, numpy_ops), x, u, dt, problem1.substeps)
        tx, tu = torch.tensor(x), torch.tensor(u)
        via_torch = rk4_step(lambda a, b: dynamics(a, b, problem1.params, torch_ops), tx, tu, dt, problem1.substeps)
        np.testing.assert_allclose(via_torch.numpy(), ref, rtol=1e-12)
        theta = model_parameter_values(problem1.params)
        np.testing.assert_allclose(np.asarray(F(x, u, dt, theta)).ravel(), ref, rtol=1e-12)


def test_gradient_is_finite_at_zero_velocity(problem1):
    x = ca.SX.sym("x", 8)
    u = ca.SX.sym("u", 2)
    xdot = dynamics(x, u, problem1.params)
    jac = ca.Function("j", [x, u], [ca.jacobian(xdot, x)])
    at_rest = problem1.x0.copy()
    at_rest[3:5] = 0.0
    assert np.all(np.isfinite(np.asarray(jac(at_rest, [0.5, 0.0]))))


def test_floats_backend_evaluates_the_surrogate_and_wind_as_numpy_does():
    """The verifier's route (scalar_ops on lists) through case 2's MLP and a wind, against numpy on arrays."""
    case = load_case(2)
    problem = build_problem(case)
    params = dataclasses.replace(problem.params, wind_x=0.01, wind_y=-0.005)
    xs, us = random_points(problem, n=10, seed=3)
    for x, u in zip(xs.T, us.T, strict=True):
        ref = dynamics(x, u, params, numpy_ops)
        np.testing.assert_allclose(dynamics(x.tolist(), u.tolist(), params, scalar_ops), ref, rtol=1e-14, atol=1e-15)
