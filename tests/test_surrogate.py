"""Case 2 surrogate: the CasADi export is the torch model, exactly; data and weights are checked."""

import json

import casadi as ca
import numpy as np
import pytest
import torch

from flipnlp import FlipNlp, Guess, InputError, build_problem, load_case, solve_ipopt
from flipnlp.model.backends import numpy_ops, torch_ops
from flipnlp.model.dynamics import dynamics, model_parameter_values
from flipnlp.model.mlp import ACTIVATIONS, casadi_function, load_weights, random_weights, save_weights
from flipnlp.model.surrogate import SURROGATE_DIR, predict
from flipnlp.solvers.adam import run_adam
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.ipopt import solution_from_nlp
from flipnlp.training.aero_data import engineering_coefficients, read_table, stand_in_table, write_table
from flipnlp.training.fit import TorchMlp, train_and_save
from flipnlp.transcription.schemes import continuous_rhs

from helpers import run_cli

ALPHAS = np.radians(np.linspace(0.0, 359.0, 37))


def torch_eval(model, alpha):
    a = torch.tensor(alpha, dtype=torch.float64)
    return model(torch.sin(a), torch.cos(a)).detach().numpy()


@pytest.mark.parametrize("activation", ACTIVATIONS)
@pytest.mark.parametrize("widths", [[5], [16, 8], [7, 7, 7]])
def test_casadi_export_equals_torch_for_random_networks(activation, widths):
    weights = random_weights(widths, activation, seed=len(widths))
    f = casadi_function(weights)
    via_casadi = np.hstack([np.asarray(f(np.sin(a), np.cos(a))) for a in ALPHAS])
    np.testing.assert_allclose(via_casadi, torch_eval(TorchMlp(weights), ALPHAS), rtol=1e-12, atol=1e-13)


def test_shipped_weights_export_exactly():
    weights, _ = load_weights(SURROGATE_DIR)
    f = casadi_function(weights)
    via_casadi = np.hstack([np.asarray(f(np.sin(a), np.cos(a))) for a in ALPHAS])
    np.testing.assert_allclose(via_casadi, torch_eval(TorchMlp(weights), ALPHAS), rtol=1e-12, atol=1e-13)


def test_casadi_jacobian_and_hessian_equal_torch_autograd():
    weights, _ = load_weights(SURROGATE_DIR)
    s, c = ca.SX.sym("s"), ca.SX.sym("c")
    out = casadi_function(weights)(s, c)
    x = ca.vertcat(s, c)
    jac = ca.Function("j", [x], [ca.jacobian(out, x)])
    hess = [ca.Function(f"h{i}", [x], [ca.hessian(out[i], x)[0]]) for i in range(3)]
    model = TorchMlp(weights)

    def fn(v):
        return model(v[0:1], v[1:2]).squeeze(-1)

    for a in ALPHAS[::6]:
        point = np.array([np.sin(a), np.cos(a)])
        tj = torch.autograd.functional.jacobian(fn, torch.tensor(point))
        np.testing.assert_allclose(np.asarray(jac(point)), tj.numpy(), rtol=1e-10, atol=1e-12)
        for i in range(3):
            th = torch.autograd.functional.hessian(lambda v, i=i: fn(v)[i], torch.tensor(point))
            np.testing.assert_allclose(np.asarray(hess[i](point)), th.numpy(), rtol=1e-9, atol=1e-11)


def test_shipped_surrogate_meets_accuracy_bound():
    weights, meta = load_weights(SURROGATE_DIR)
    held = read_table(SURROGATE_DIR / "aero_validation.csv")
    err = np.abs(predict(weights, held.alpha_deg) - held.coefficients).max(axis=1)
    assert np.all(err < 0.02 * np.ptp(held.coefficients, axis=1))
    np.testing.assert_allclose(err, list(meta["heldout_max_abs_error"].values()), rtol=1e-9)


def test_training_meets_the_accuracy_claim_and_repeats_bitwise_in_one_process(tmp_path):
    # A training run is bitwise reproducible only on the same CPU and BLAS: another machine's kernels
    # move the result by as much as a 1e-15 change of the initial weights does (0.40-0.44 / 0.80-0.83 /
    # 0.75-0.78 % measured). So assert the claim (held-out max < 1 % of each range, README and
    # docs/aero.md; the spread above leaves a 20 % margin) and bitwise equality of two runs in one process.
    args = (SURROGATE_DIR / "aero_table.csv", SURROGATE_DIR / "aero_validation.csv")
    first, report, paths = train_and_save(args[0], tmp_path / "a", epochs=3000, validation=args[1])
    second, again, _ = train_and_save(args[0], tmp_path / "b", epochs=3000, validation=args[1])
    assert max(report.heldout_max_abs_pct_range) < 1.0, report.heldout_max_abs_pct_range
    for a, b in zip(first.tensors().values(), second.tensors().values(), strict=True):
        assert np.array_equal(a, b)
    assert report.heldout_max_abs == again.heldout_max_abs
    assert all(p.exists() for p in paths)
    meta = json.loads((tmp_path / "a" / "mlp.json").read_text())
    assert list(meta["heldout_max_abs_error_pct_of_range"].values()) == report.heldout_max_abs_pct_range


def test_train_surrogate_command(tmp_path):
    out = tmp_path / "mlp"
    result = run_cli("train-surrogate", "--out", str(out), "--epochs", "300", "--widths", "8", "8", "--no-progress")
    assert result.returncode == 0, result.stderr
    assert "held-out max |error| [% range]" in result.stdout
    weights, meta = load_weights(out)
    assert weights.widths == [8, 8] and meta["epochs"] == 300 and meta["validation_file"] == "aero_validation.csv"
    held = read_table(SURROGATE_DIR / "aero_validation.csv")
    err = np.abs(predict(weights, held.alpha_deg) - held.coefficients).max(axis=1)
    pct = 100 * err / np.ptp(held.coefficients, axis=1)
    np.testing.assert_allclose(pct, list(meta["heldout_max_abs_error_pct_of_range"].values()), rtol=1e-9)
    assert np.all(pct < 2.0)  # 300 epochs + L-BFGS give 0.5-0.7 % here; 2 % is the shipped-weights bound
    assert (out / "fit.png").stat().st_size > 10_000
    bad = run_cli("train-surrogate", "--out", str(tmp_path / "x"), "--epochs", "0")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "--epochs" in bad.stderr
    assert not (tmp_path / "x").exists()


def test_stand_in_physics():
    # belly-flop (α = 90°): drag makes ~108 m/s near terminal at 135 t, sea level
    table = stand_in_table(np.array([90.0]))
    drag_area = table.coefficients[1, 0] * table.reference_area_m2
    v_terminal = np.sqrt(2 * 135000 * 9.80665 / (1.225 * drag_area))
    assert 90.0 < v_terminal < 115.0
    # the centre of pressure moves aft as α grows from 10° to 90°
    alpha = np.arange(10.0, 91.0, 10.0)
    cl, cd, cm = engineering_coefficients(alpha)
    a = np.radians(alpha)
    normal = cl * np.cos(a) - cd * np.sin(a)  # body-normal force coefficient (negative: opposes the motion)
    cp_from_nose = 30.0 - cm * 50.0 / normal
    assert np.all(np.diff(cp_from_nose) > 0)
    # the folded aft flaps break the α ↔ 360° − α symmetry
    assert engineering_coefficients([90.0])[1, 0] != pytest.approx(engineering_coefficients([270.0])[1, 0])


def test_case2_dynamics_agree_across_backends_and_are_finite_at_rest():
    problem = build_problem(load_case(2))
    f = continuous_rhs(problem)
    rng = np.random.default_rng(0)
    for _ in range(10):
        x = problem.x0 + rng.normal(scale=0.1, size=8)
        u = np.array([rng.uniform(0.25, 1), rng.uniform(-0.17, 0.17)])
        ref = dynamics(x, u, problem.params, numpy_ops)
        theta = model_parameter_values(problem.params)
        np.testing.assert_allclose(np.asarray(f(x, u, theta)).ravel(), ref, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            dynamics(torch.tensor(x), torch.tensor(u), problem.params, torch_ops).numpy(), ref, rtol=1e-12, atol=1e-15
        )
    xs, us = ca.SX.sym("x", 8), ca.SX.sym("u", 2)
    jac = ca.Function("j", [xs, us], [ca.jacobian(dynamics(xs, us, problem.params), xs)])
    rest = problem.x0.copy()
    rest[3:5] = 0.0
    assert np.all(np.isfinite(np.asarray(jac(rest, [0.5, 0.0]))))


def _edit_csv(tmp_path, transform):
    text = (SURROGATE_DIR / "aero_table.csv").read_text()
    path = tmp_path / "table.csv"
    path.write_text(transform(text))
    return path


@pytest.mark.parametrize(
    ("transform", "message"),
    [
        (lambda t: t.replace("\n10,", "\n0,", 1), "increase strictly"),
        (lambda t: t.replace("\n20,", "\n10,", 1), "increase strictly"),
        (lambda t: t + "355,1,2\n", "expected 4 values"),
        (lambda t: t + "355,abc,1,1\n", "not a number"),
        (lambda t: t + "355,nan,1,1\n", "NaN"),
        (lambda t: "\n".join(line for line in t.splitlines() if "reference_area" not in line), "missing metadata"),
        (lambda t: t.replace("alpha_deg,CL,CD,CM", "a,b,c,d"), "header"),
    ],
)
def test_bad_tables_are_refused(tmp_path, transform, message):
    with pytest.raises(InputError, match=message):
        read_table(_edit_csv(tmp_path, transform))


def test_weights_that_disagree_with_metadata_are_refused(tmp_path):
    weights = random_weights([6, 6])
    save_weights(tmp_path, weights, {})
    meta = json.loads((tmp_path / "mlp.json").read_text())
    meta["widths"] = [6, 5]
    (tmp_path / "mlp.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="has shape"):
        load_weights(tmp_path)
    (tmp_path / "mlp.safetensors").unlink()
    with pytest.raises(InputError, match="missing file"):
        load_weights(tmp_path)


def test_corrupt_weights_file_is_refused(tmp_path):
    save_weights(tmp_path, random_weights([4]), {})
    (tmp_path / "mlp.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(InputError, match="not a safetensors file"):
        load_weights(tmp_path)


def test_table_round_trip(tmp_path):
    table = stand_in_table(np.arange(0.0, 360.0, 30.0))
    back = read_table(write_table(tmp_path / "t.csv", table))
    np.testing.assert_allclose(back.coefficients, table.coefficients, rtol=1e-11)
    assert back.reference_area_m2 == pytest.approx(table.reference_area_m2)


def test_case2_force_signs_by_hand():
    # Falling belly-first is not this state; this one is simple enough to check by hand: nose up (θ = 90°),
    # falling straight down at 50 m/s, so α = 180°. Drag opposes the motion (+y), lift is the velocity
    # direction (0, -1) turned +90° (+x). The cross-backend tests share one model and cannot catch a sign.
    problem = build_problem(load_case(2))
    scales, a = problem.scales, problem.case.aero
    x = problem.x0.copy()
    x[2], x[3], x[4] = np.pi / 2, 0.0, -50.0 / scales.velocity_mps
    fx, fy, _ = problem.params.aero(x, numpy_ops)
    cl, cd, _ = predict(load_weights(SURROGATE_DIR)[0], np.array([180.0]))[:, 0]
    q_s = 0.5 * problem.case.environment.air_density_kgm3 * 50.0**2 * a.reference_area_m2
    # the speed floor (1e-3 m/s) and cos(90°) = 6e-17 move α off 180° by ~1e-10: tolerance 1e-6 of the drag
    assert fy * scales.force_n == pytest.approx(q_s * cd, rel=1e-6) and fy > 0
    assert fx * scales.force_n == pytest.approx(q_s * cl, abs=1e-6 * q_s * cd)
    assert abs(cl) > 1e-3 * abs(cd)  # C_L(180°) is not zero, so the x check means something


SHOOTING_FUEL_KG = 8995.8  # docs/results.md: case 2's multiple-shooting optimum (compiled and VM: test_codegen.py)


def test_case2_collocation_and_adam_warm_start_reach_the_shooting_optimum():
    problem = build_problem(load_case(2))
    collocation, raw = solve_ipopt(problem, "collocation")
    assert raw.converged and collocation.success, collocation.verification.failures
    # the transcriptions integrate differently (RK4 map vs Legendre collocation): 0.5 kg, as for case 1
    assert collocation.verification.fuel_kg == pytest.approx(SHOOTING_FUEL_KG, abs=0.5)
    adam = run_adam(problem, AdamSettings.from_case(problem, iterations=100))
    warm = solution_from_nlp(problem, FlipNlp(problem).solve(Guess(adam.states, adam.controls, adam.final_time)))
    assert warm.success, warm.verification.failures
    assert warm.verification.fuel_kg == pytest.approx(SHOOTING_FUEL_KG, abs=0.5)
