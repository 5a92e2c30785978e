"""The block-assembled Lagrangian Hessian (flipnlp.transcription.hessian) against CasADi's generic one."""

import casadi as ca
import numpy as np
import pytest

from flipnlp import FlipNlp, build_problem, load_case
from flipnlp.problem import parameter_vector
from flipnlp.transcription.hessian import interval_hessian

from helpers import REFINED_GRID, block_and_generic, small_problem

EFFORT = {"throttle_effort": 0.05}  # a closed-loop planner's throttle effort (tests/test_throttle_effort.py)


@pytest.mark.parametrize("grid", [None, REFINED_GRID], ids=["uniform", "refined"])
@pytest.mark.parametrize(
    ("case_number", "free_time", "changes"),
    [
        (1, False, {}),
        (1, True, {}),
        (1, False, EFFORT),
        (1, True, EFFORT),
        (2, False, {}),
        (2, True, {}),
        (3, False, {}),  # case 3: two phases, durations always free
    ],
    ids=["case1", "case1-free", "case1-effort", "case1-free-effort", "case2", "case2-free", "case3-phases"],
)
def test_block_hessian_equals_casadis_generic_hessian(case_number, free_time, changes, grid):
    problem, nlp, blocks, generic = block_and_generic(case_number, free_time, "nlp_hess_l", "hess_lag", grid, **changes)
    pattern = blocks.sparsity_out(0)
    assert pattern.is_triu() and pattern.nnz() == generic.sparsity_out(0).nnz()
    rng = np.random.default_rng(case_number)
    n, m = nlp._nlp["x"].numel(), nlp._nlp["g"].numel()
    for _ in range(3):
        args = (0.5 + 0.1 * rng.normal(size=n), parameter_vector(problem), rng.uniform(0.5, 2.0), rng.normal(size=m))
        expected, got = (np.array(ca.densify(f(*args))) for f in (generic, blocks))
        # the same arithmetic in another order: equal to rounding of the largest entry
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


def test_small_blocks_are_expanded_and_the_surrogates_are_calls():
    kinds = {n: interval_hessian(build_problem(load_case(n)), n == 3).class_name() for n in (1, 2, 3)}
    assert kinds == {1: "SXFunction", 2: "MXFunction", 3: "SXFunction"}  # case 3: 48 600 instructions


def test_generic_and_block_derivatives_reach_the_same_optimum():
    problem = small_problem()
    blocks, generic = FlipNlp(problem).solve(), FlipNlp(problem, derivatives="generic").solve()
    assert blocks.converged and generic.converged
    # the same Newton steps up to rounding: the same iterations, the optimum to Ipopt's tolerance
    assert blocks.iterations == generic.iterations
    assert blocks.objective == pytest.approx(generic.objective, rel=1e-9)
    with pytest.raises(ValueError, match="derivatives"):
        FlipNlp(problem, derivatives="exact")
