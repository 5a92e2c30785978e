"""Compiled solvers: generated C equals the VM, one built solver serves every parameter, the cache is safe."""

import dataclasses
import json
import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.problem import N_PARAMETERS, parameter_vector, simple_initial_guess
from flipnlp.solvers.adam import casadi_loss_function, loss_and_grad, run_adam
from flipnlp.solvers.adam_settings import AdamSettings
from flipnlp.solvers.codegen import Evaluation, cached_library, compile_source, compiled_function, generate
from flipnlp.solvers.ipopt import solution_from_nlp
from flipnlp.solvers.nlp import NLP_FUNCTIONS, shared_nlp

from helpers import run_cli, run_python, small_problem


@pytest.fixture(scope="module")
def problem():
    return build_problem(load_case(1))


@pytest.fixture(scope="module", params=[1, 2], ids=["case1", "case2"])
def nlps(request):
    """Each case's K = 90 NLP in the VM and compiled (the CLI's structures: the session cache compiles each once;
    case 2's surrogate blocks take some 20 s)."""
    problem = build_problem(load_case(request.param))
    return problem, FlipNlp(problem), FlipNlp(problem, evaluation=Evaluation(compile=True))


def _random_point(nlp, problem, seed):
    """The cold guess with 5 % noise (a point where the model is finite: N(0, 1) states meet NaN), random
    multipliers, and parameter values away from the case's: every model parameter (thrust, exhaust velocity,
    inertia, aerodynamic factor) moved by up to ±10 %, a wind of a few m/s, another start and target."""
    rng = np.random.default_rng(seed)
    x = nlp.flatten(dict(zip(("X", "U"), simple_initial_guess(problem), strict=True)))
    x = x * (1.0 + 0.05 * rng.normal(size=x.size))
    p = parameter_vector(problem) * (1.0 + 0.1 * rng.uniform(-1.0, 1.0, N_PARAMETERS))
    p[-2:] = rng.uniform(-5.0, 5.0, 2) / problem.scales.velocity_mps  # the wind [m/s], zero in both cases
    return [x, p, 1.0, rng.normal(size=nlp._nlp["g"].numel())]


def test_every_generated_nlp_function_equals_the_vm(nlps):
    problem, vm, compiled = nlps
    assert compiled.build.compiled and compiled.build.cache in ("hit", "miss")
    base = ca.nlpsol("ref", "ipopt", vm._nlp, {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}})
    for name in NLP_FUNCTIONS:
        reference, generated = base.get_function(name), ca.external(name, compiled.build.library)
        for seed in range(3):
            point = _random_point(vm, problem, seed)
            args = point[: reference.n_in()]
            for a, b in zip(reference.call(args), generated.call(args), strict=True):
                a, b = np.asarray(ca.densify(a)), np.asarray(ca.densify(b))
                np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(a).max()), err_msg=name)


# The documented optima (docs/results.md, K = 90, t_f = 20 s) [kg]; 0.5 kg as in test_nlp.py
OPTIMUM_FUEL_KG = {"case1": 8573.8, "case2": 8995.8}


def test_compiled_and_vm_ipopt_reach_the_same_verified_optimum(nlps):
    problem, *built = nlps
    vm, compiled = (nlp.solve() for nlp in built)
    assert vm.status == compiled.status == "Solve_Succeeded"
    assert compiled.objective == pytest.approx(vm.objective, rel=1e-8)  # Ipopt's tolerance, scaled
    np.testing.assert_allclose(compiled.controls, vm.controls, atol=1e-6)
    for result in (vm, compiled):
        solution = solution_from_nlp(problem, result)
        assert solution.success, solution.verification.failures
        assert solution.verification.fuel_kg == pytest.approx(OPTIMUM_FUEL_KG[problem.case.name], abs=0.5)
    assert compiled.build.evaluation == "compiled C" and vm.build.evaluation == "CasADi VM"


def test_compiled_adam_loss_equals_the_vm():
    problem = small_problem(nodes=12, substeps=8)
    settings = AdamSettings.from_case(problem)
    vm, compiled = loss_and_grad(problem, settings), loss_and_grad(problem, settings, Evaluation(compile=True))
    assert compiled.build.compiled and not vm.build.compiled
    rng = np.random.default_rng(0)
    for _ in range(3):
        z = rng.normal(scale=0.5, size=(2, problem.nodes))
        (loss_a, grad_a, end_a), (loss_b, grad_b, end_b) = vm(z), compiled(z)
        assert loss_b == pytest.approx(loss_a, rel=1e-12)
        np.testing.assert_allclose(grad_b, grad_a, rtol=1e-11, atol=1e-12 * np.abs(grad_a).max())
        np.testing.assert_allclose(end_b, end_a, rtol=1e-12)
    short = dataclasses.replace(settings, iterations=50)
    a, b = run_adam(problem, short), run_adam(problem, short, evaluation=Evaluation(compile=True))
    np.testing.assert_allclose(b.controls, a.controls, rtol=1e-9)  # 50 steps amplify 1e-16 differences a little


@pytest.mark.parametrize("case_number", [1, 2])
def test_adam_loss_with_the_taped_backward_fold_equals_casadis_own_gradient(case_number):
    """The backward fold's taped tanh, sin and cos (flipnlp.solvers.adjoint), in the VM and compiled, against
    ca.gradient."""
    case = with_overrides(load_case(case_number), nodes=12)
    problem = build_problem(dataclasses.replace(case, time=dataclasses.replace(case.time, rk4_substeps=8)))
    settings = AdamSettings.from_case(problem)
    reference = casadi_loss_function(problem, settings, ca.SX)  # one graph, CasADi's reverse mode
    taped = casadi_loss_function(problem, settings)
    compiled = loss_and_grad(problem, settings, Evaluation(compile=True))
    p = parameter_vector(problem)
    rng = np.random.default_rng(4)
    for _ in range(3):
        z = rng.normal(scale=0.5, size=(2, problem.nodes))
        loss, grad, _ = reference(z, p)
        loss, grad = float(loss), np.asarray(grad)
        for name, (loss_b, grad_b) in {"vm": taped(z, p)[:2], "compiled": compiled(z)[:2]}.items():
            assert float(loss_b) == pytest.approx(loss, rel=1e-12), name
            np.testing.assert_allclose(np.asarray(grad_b), grad, rtol=1e-11, atol=1e-12 * np.abs(grad).max())


def test_generated_tanh_is_libms_to_within_a_few_ulp():
    """The prelude's one-exp tanh (flipnlp.solvers.codegen.PRELUDE) against numpy's, over every magnitude."""
    x = ca.SX.sym("x")
    compiled, info = compiled_function(ca.Function("flipnlp_test_tanh", [x], [ca.tanh(x)]))
    assert info.compiled
    grid = np.concatenate([np.linspace(-25, 25, 20001), np.geomspace(1e-300, 1e3, 2000)])
    grid = np.concatenate([grid, -grid, [0.0, -0.0, np.inf, -np.inf, 800.0, -800.0]])
    values = np.array([float(compiled(v)) for v in grid])
    assert np.abs(values - np.tanh(grid)).max() <= 3e-16  # absolute: 1-e loses relative digits for tiny x
    assert np.signbit(values[grid == 0.0]).tolist() == np.signbit(grid[grid == 0.0]).tolist()
    assert np.isnan(float(compiled(np.nan)))


def test_parameters_change_without_a_rebuild(problem):
    cases = {
        "cd": with_overrides(load_case(1), drag_coefficient=1.5),
        "initial": _edited(load_case(1), "initial", velocity_mps=(-20.0, -105.0)),
        "target": _edited(load_case(1), "target", position_m=(-350.0, -1200.0)),
    }
    nlp = shared_nlp(problem)
    for label, case in cases.items():
        other = build_problem(case)
        assert shared_nlp(other) is nlp, label  # the same built solver: nothing rebuilt
        shared = nlp.solve(problem=other)
        fresh = FlipNlp(other).solve()  # built for these values as if they were constants
        assert shared.converged and fresh.converged, label
        assert shared.objective == pytest.approx(fresh.objective, rel=1e-8), label
        assert solution_from_nlp(other, shared).success, label
    different = small_problem(nodes=30)
    with pytest.raises(ValueError, match="structure"):
        nlp.solve(problem=different)


def test_the_compiled_code_key_changes_with_every_field_the_code_depends_on():
    """Each field that changes the generated NLP changes the key its cached library is found by; parameter
    values (C_D, start, target, t_f) do not, so one library serves them all."""
    base = with_overrides(load_case(1), nodes=6)

    def key(case, **options):
        return FlipNlp(build_problem(case), **options).provenance

    reference = key(base)
    structural = {
        "rk4_substeps": key(_edited(base, "time", rk4_substeps=base.time.rk4_substeps + 1)),
        "smoothness weight": key(_edited(base, "objective", smoothness_weight_s=0.5)),
        "nodes": key(with_overrides(base, nodes=7)),
        "free t_f": key(base, free_time=True),
        "generic derivatives": key(base, derivatives="generic"),
        "collocation": key(base, transcription="collocation"),
        "collocation degree": key(_edited(base, "time", collocation_degree=2), transcription="collocation"),
        "case 2 (the surrogate)": key(with_overrides(load_case(2), nodes=6)),
    }
    assert base.objective.smoothness_weight_s != 0.5 and base.time.collocation_degree != 2
    assert len({reference, *structural.values()}) == len(structural) + 1, structural  # all distinct
    values = {
        "C_D": with_overrides(base, drag_coefficient=1.5),
        "initial": _edited(base, "initial", velocity_mps=(-20.0, -105.0)),
        "target": _edited(base, "target", position_m=(-350.0, -1200.0)),
        "t_f": _edited(base, "time", final_time_s=25.0),
    }
    assert all(key(case) == reference for case in values.values())


def _edited(case, section, **values):
    return dataclasses.replace(case, **{section: dataclasses.replace(getattr(case, section), **values)})


SNIPPET = """
import casadi as ca, json, sys
from flipnlp.solvers.codegen import compiled_function
x = ca.SX.sym("x", 3)
f = ca.Function("flipnlp_test_fn", [x], [ca.sin(x) * ca.sumsqr(x)])
g, info = compiled_function(f, sys.argv[1] if len(sys.argv) > 1 else None)
print(json.dumps({"cache": info.cache, "compiled": info.compiled, "value": float(g([1, 2, 3])[0]),
                  "notice": info.notice}))
"""


def _snippet(cache_dir, env=None):
    code = SNIPPET.replace("sys.argv[1] if len(sys.argv) > 1 else None", repr(str(cache_dir)))
    result = run_python(code, env=env)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_cache_misses_then_hits_across_processes(tmp_path):
    first, second = _snippet(tmp_path), _snippet(tmp_path)
    assert (first["cache"], second["cache"]) == ("miss", "hit")
    assert first["compiled"] and second["compiled"]
    assert first["value"] == second["value"] == pytest.approx(np.sin(1.0) * 14.0, rel=1e-15)


def test_two_processes_racing_on_one_key_both_succeed(tmp_path):
    code = SNIPPET.replace("sys.argv[1] if len(sys.argv) > 1 else None", repr(str(tmp_path)))
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [json.loads(p.communicate(timeout=300)[0]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert all(o["compiled"] and o["value"] == pytest.approx(np.sin(1.0) * 14.0) for o in outputs)
    assert _snippet(tmp_path)["cache"] == "hit"  # what they left is whole
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left behind


def test_corrupt_or_truncated_library_is_rebuilt_never_loaded(tmp_path):
    source = generate([ca.Function("flipnlp_test_corrupt", [x := ca.SX.sym("x")], [2 * x])])
    library, hit, _ = compile_source(source, "flipnlp_test_corrupt", tmp_path)
    assert not hit
    whole = library.read_bytes()
    for damaged in (whole[: len(whole) // 2], b"\x7fELF not a library"):
        library.write_bytes(damaged)
        again, hit, seconds = compile_source(source, "flipnlp_test_corrupt", tmp_path)
        assert again == library and not hit and seconds > 0  # detected by its checksum and rebuilt
        assert float(ca.external("flipnlp_test_corrupt", str(again))(3.0)) == 6.0
    assert compile_source(source, "flipnlp_test_corrupt", tmp_path)[1]  # and then hit


def test_provenance_finds_the_library_without_generating_and_never_a_stale_one(tmp_path, monkeypatch):
    generated = []

    def source(factor: float):
        def make() -> str:
            generated.append(factor)
            return generate([ca.Function("flipnlp_test_link", [x := ca.SX.sym("x")], [factor * x])])

        return make

    def value(library) -> float:
        return float(ca.external("flipnlp_test_link", str(library))(3.0))

    library, hit, _ = cached_library(source(2.0), "flipnlp_test_link", "structure A", tmp_path)
    assert not hit and generated == [2.0]
    again, hit, seconds = cached_library(source(2.0), "flipnlp_test_link", "structure A", tmp_path)
    assert (again, hit, seconds) == (library, True, 0.0) and generated == [2.0]  # found, nothing generated
    assert value(cached_library(source(5.0), "flipnlp_test_link", "structure B", tmp_path)[0]) == 15.0
    monkeypatch.setattr("flipnlp.solvers.codegen.source_digest", lambda: "flipnlp's code edited")
    assert value(cached_library(source(7.0), "flipnlp_test_link", "structure A", tmp_path)[0]) == 21.0
    monkeypatch.undo()
    library.write_bytes(library.read_bytes()[:100])  # the linked library damaged: regenerated, rebuilt
    again, hit, _ = cached_library(source(2.0), "flipnlp_test_link", "structure A", tmp_path)
    assert not hit and value(again) == 6.0 and generated == [2.0, 5.0, 7.0, 2.0]


def test_the_source_digest_covers_every_module_wherever_it_lives(tmp_path):
    """Generated code depends on modules in every subpackage (the model in model/, the blocks in transcription/):
    editing or moving any of them must change the cache key."""
    import shutil

    from flipnlp.solvers.codegen import PACKAGE_DIR, source_digest

    digest = source_digest.__wrapped__  # uncached: the copy changes under the same path
    copy = tmp_path / "flipnlp"
    shutil.copytree(PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__", "data"))
    assert digest(copy) == source_digest()  # the same sources, the same key
    nested = copy / "model" / "dynamics.py"
    nested.write_text(nested.read_text() + "\n# edited\n")
    edited = digest(copy)
    assert edited != source_digest()
    (copy / "model" / "dynamics.py").rename(copy / "dynamics.py")  # the same bytes, moved up a folder
    assert digest(copy) not in (edited, source_digest())


def test_no_compiler_falls_back_to_the_vm_with_a_notice(tmp_path):
    env = dict(os.environ, PATH=str(tmp_path), CC="")  # no cc, no gcc
    out = _snippet(tmp_path / "cache", env=env)
    assert not out["compiled"] and out["cache"] == "off"
    assert out["value"] == pytest.approx(np.sin(1.0) * 14.0, rel=1e-15)
    assert "no C compiler" in out["notice"]
    run = tmp_path / "run"
    result = run_cli("solve", "--no-adam", "--no-plots", "--out", str(run), env=env)
    assert result.returncode == 0, result.stderr
    notices = [line for line in result.stderr.splitlines() if "notice" in line]
    assert len(notices) == 1 and "no C compiler" in notices[0] and "VM" in notices[0]
    data = json.loads((run / "solution_ipopt.json").read_text())
    assert data["build"]["evaluation"] == "CasADi VM" and data["success"] is True
    ws = tmp_path / "ws.json"
    adam = run_cli("warmstart", "--adam-iterations", "5", "--no-progress", "--out", str(ws), env=env)
    assert adam.returncode == 0, adam.stderr
    assert sum("no C compiler" in line for line in adam.stderr.splitlines()) == 1  # Adam falls back too


def test_compiled_function_keeps_the_interface():
    x = ca.SX.sym("x", 2)
    f = ca.Function("flipnlp_test_iface", [x], [x * 2, ca.sum1(x)], ["x"], ["twice", "total"])
    g, info = compiled_function(f)
    assert info.compiled and g.name_out() == ["twice", "total"]
    np.testing.assert_array_equal(np.asarray(g(np.array([1.0, 2.0]))[0]).ravel(), [2.0, 4.0])
