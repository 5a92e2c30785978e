"""The paper's Adam method: gradients by every route agree, and Adam does its job."""

import dataclasses
import math

import numpy as np
import pytest

from flipnlp import FlipNlp, Guess, build_problem, load_case
from flipnlp.model.backends import numpy_ops
from flipnlp.problem import simple_initial_guess
from flipnlp.solvers.adam import (
    AdamSettings,
    EagerAdam,
    FusedAdam,
    adam_update,
    bias_corrections,
    loss_and_grad,
    run_adam,
)
from flipnlp.solvers.codegen import Evaluation
from flipnlp.solvers.loss import controls_from_raw, raw_from_controls, raw_scale
from flipnlp.studies.crosscheck import adam_solution

from helpers import small_problem


def short_problem(final_time_s=1.0, nodes=5, substeps=20):
    """A short horizon where both fourth-order integrators are near-exact."""
    case = load_case(1)
    t = dataclasses.replace(
        case.time, final_time_s=final_time_s, final_time_min_s=final_time_s, nodes=nodes, rk4_substeps=substeps
    )
    return build_problem(dataclasses.replace(case, time=t))


def random_raw(problem, seed=0):
    """The cold-start controls perturbed by about 10 % of each control's range."""
    z = raw_from_controls(simple_initial_guess(problem)[1], problem)
    return z + 0.2 * np.asarray(raw_scale(problem))[:, None] * np.random.default_rng(seed).normal(size=z.shape)


def test_torch_gradient_equals_casadi_gradient():
    problem = small_problem(nodes=12, substeps=8)  # h = 0.21 s: stable for T_d = 0.1 s
    z = random_raw(problem)
    settings = AdamSettings.from_case(problem)
    loss_ca, grad_ca, end_ca = loss_and_grad(problem, settings)(z)
    loss_t, grad_t, end_t = loss_and_grad(problem, dataclasses.replace(settings, grad="torch"))(z)
    assert loss_t == pytest.approx(loss_ca, rel=1e-12)
    np.testing.assert_allclose(end_t, end_ca, rtol=1e-12)
    np.testing.assert_allclose(grad_t, grad_ca, rtol=1e-8, atol=1e-8 * np.abs(grad_ca).max())


def test_casadi_gradient_matches_finite_differences():
    problem = small_problem(nodes=12, substeps=8)  # h = 0.21 s: stable for T_d = 0.1 s
    z = random_raw(problem, seed=1)
    f = loss_and_grad(problem, AdamSettings.from_case(problem))
    _, grad, _ = f(z)
    rng = np.random.default_rng(2)
    for _ in range(3):
        direction = rng.normal(size=z.shape)
        h = 1e-6 * np.abs(z).max()
        fd = (f(z + h * direction)[0] - f(z - h * direction)[0]) / (2 * h)
        assert fd == pytest.approx(np.sum(grad * direction), rel=1e-5)


def test_adjoint_gradient_agrees_with_vanilla_on_short_horizon():
    problem = short_problem()
    z = random_raw(problem, seed=3)
    settings = AdamSettings.from_case(problem, grad="torch")
    loss_v, grad_v, _ = loss_and_grad(problem, settings)(z)
    loss_a, grad_a, _ = loss_and_grad(problem, dataclasses.replace(settings, grad="adjoint"))(z)
    assert loss_a == pytest.approx(loss_v, rel=1e-6)
    np.testing.assert_allclose(grad_a, grad_v, rtol=1e-4, atol=1e-4 * np.abs(grad_v).max())


def test_raw_map_keeps_controls_inside_the_box():
    problem = small_problem()
    z = np.array([[-1e3, -1.0, 0.0, 1.0, 1e3], [-1e3, -0.1, 0.0, 0.1, 1e3]])
    u = controls_from_raw(z, problem, numpy_ops)
    assert np.all(u >= problem.control_lower[:, None]) and np.all(u <= problem.control_upper[:, None])
    inner = np.array([[0.3, 0.6, 0.9], [-0.1, 0.0, 0.12]])
    np.testing.assert_allclose(controls_from_raw(raw_from_controls(inner, problem), problem, numpy_ops), inner)


def test_short_adam_run_lowers_loss_and_warm_starts_ipopt():
    problem = small_problem(nodes=30)
    settings = AdamSettings.from_case(problem, iterations=300)
    result = run_adam(problem, settings)
    loss = result.history["loss"]
    assert result.completed and result.iterations == 300
    assert loss[-1] < 0.1 * loss[0]
    assert result.history["position_error_m"][-1] < result.history["position_error_m"][0]
    solution = adam_solution(problem, result, settings)
    assert solution.verification.max_bound_violation == 0.0  # limits hold by construction
    nlp = FlipNlp(problem)
    warm = nlp.solve(Guess(result.states, result.controls, result.final_time))
    assert warm.status == "Solve_Succeeded"


def _sabotage_loss(monkeypatch, problem, settings, after: int, sabotage):
    """Let Adam's loss function work ``after`` times, then pass its output through ``sabotage``."""
    real = loss_and_grad(problem, settings)
    calls = {"n": 0}

    def wrapped(z):
        calls["n"] += 1
        return sabotage(real(z)) if calls["n"] > after else real(z)

    wrapped.build = real.build
    monkeypatch.setattr("flipnlp.solvers.adam.adam_stepper", lambda _p, s, z0, *_: EagerAdam(wrapped, z0, s.betas))


def test_non_finite_loss_stops_and_keeps_best_iterate(monkeypatch):
    problem = small_problem(nodes=10)
    settings = AdamSettings.from_case(problem, iterations=50)
    _sabotage_loss(monkeypatch, problem, settings, 20, lambda out: (math.nan, *out[1:]))
    result = run_adam(problem, settings)
    assert result.status == "non-finite at iteration 20"
    assert result.iterations == 20 and np.isfinite(result.loss)
    assert result.loss == min(result.history["loss"])


def test_an_infinite_gradient_entry_stops_adam(monkeypatch):
    problem = small_problem(nodes=10)
    settings = AdamSettings.from_case(problem, iterations=50)

    def one_inf(out):
        grad = out[1].copy()
        grad[1, 3] = -math.inf
        return out[0], grad, out[2]

    _sabotage_loss(monkeypatch, problem, settings, 7, one_inf)
    result = run_adam(problem, settings)
    assert result.status == "non-finite at iteration 7" and result.iterations == 7


def test_ctrl_c_keeps_best_iterate(monkeypatch):
    problem = small_problem(nodes=10)
    settings = AdamSettings.from_case(problem, iterations=50)

    def interrupt(_out):
        raise KeyboardInterrupt

    _sabotage_loss(monkeypatch, problem, settings, 10, interrupt)
    result = run_adam(problem, settings)
    assert result.status == "interrupted" and result.iterations == 10
    assert np.all(np.isfinite(result.states))


def test_run_adam_follows_the_papers_cosine_schedule():
    problem = small_problem(nodes=10)
    settings = AdamSettings.from_case(problem, iterations=200)
    assert settings.betas == (0.9, 0.999) and AdamSettings.from_case(problem).iterations == 5000
    assert (settings.lr_max, settings.lr_min) == (1e-3, 1e-5)
    lr = np.asarray(run_adam(problem, settings).history["lr"])
    k = np.arange(settings.iterations)
    cosine = settings.lr_min + 0.5 * (settings.lr_max - settings.lr_min) * (1 + np.cos(np.pi * k / settings.iterations))
    np.testing.assert_allclose(lr, cosine, rtol=1e-9)  # the learning rate each step used, not torch's own schedule
    assert lr[0] == settings.lr_max and lr[-1] == pytest.approx(settings.lr_min, rel=0.01)


def test_adam_update_is_torch_optim_adam():
    import torch

    rng = np.random.default_rng(5)
    z0 = rng.normal(size=(2, 7))
    z, m, v = z0.copy(), np.zeros_like(z0), np.zeros_like(z0)
    reference = torch.tensor(z0.copy(), requires_grad=True)
    opt = torch.optim.Adam([reference], lr=1e-3, betas=(0.9, 0.999))
    for k in range(30):
        grad = rng.normal(scale=10.0 ** rng.uniform(-6, 2), size=z0.shape)
        lr = 1e-3 * (0.5 + 0.5 * np.cos(0.1 * k))
        opt.param_groups[0]["lr"] = lr
        reference.grad = torch.tensor(grad)
        opt.step()
        z, m, v = adam_update(z, m, v, grad, *bias_corrections(lr, (0.9, 0.999), k + 1), (0.9, 0.999), np.sqrt)
    # the same IEEE operations in the same order as torch's single-tensor Adam: equal to rounding
    np.testing.assert_allclose(z, reference.detach().numpy(), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("compile", [False, True])
def test_fused_casadi_adam_steps_as_the_numpy_update_does(compile):
    """One C call per iteration (loss, gradient and update) against the loss function plus numpy's update."""
    problem = small_problem(nodes=10)
    settings = AdamSettings.from_case(problem)
    z0 = random_raw(problem, seed=6)
    fused, eager = (
        FusedAdam(problem, settings, z0, Evaluation(compile)),
        EagerAdam(loss_and_grad(problem, settings, Evaluation(compile)), z0, settings.betas),
    )
    assert fused.build.compiled == compile
    for k in range(20):
        corrections = bias_corrections(1e-2, settings.betas, k + 1)
        (loss_f, check_f, end_f), (loss_e, check_e, end_e) = fused.advance(*corrections), eager.advance(*corrections)
        # the same graph and the same IEEE operations of the update, in C or in numpy: equal to rounding
        assert loss_f == pytest.approx(loss_e, rel=1e-13) and check_f == pytest.approx(check_e, rel=1e-12)
        np.testing.assert_allclose(end_f, end_e, rtol=1e-13)
        np.testing.assert_allclose(fused.evaluated, eager.evaluated, rtol=1e-13, atol=1e-15)
