"""The block-assembled constraint Jacobian (flipnlp.transcription.jacobian) against CasADi's generic one."""

import casadi as ca
import numpy as np
import pytest

from flipnlp.problem import parameter_vector, simple_initial_guess

from helpers import REFINED_GRID, block_and_generic


@pytest.mark.parametrize("grid", [None, REFINED_GRID], ids=["uniform", "refined"])
@pytest.mark.parametrize(
    ("case_number", "free_time"),
    [(1, False), (1, True), (2, False), (2, True), (3, False)],  # case 3: two phases, durations always free
    ids=["case1", "case1-free", "case2", "case2-free", "case3-phases"],
)
def test_block_jacobian_equals_casadis_generic_jacobian(case_number, free_time, grid):
    problem, nlp, blocks, generic = block_and_generic(case_number, free_time, "nlp_jac_g", "jac_g", grid)
    assert blocks.name_out() == generic.name_out() == ["g", "jac_g_x"]
    assert blocks.sparsity_out(1) == generic.sparsity_out(1)
    states, controls = simple_initial_guess(problem)
    rng = np.random.default_rng(case_number)
    for _ in range(3):  # around the cold start: states and controls of flight, with t_f when free
        parts = {"X": states * (1 + 0.05 * rng.normal(size=states.shape)), "U": controls}
        if "tf" in nlp.shapes:  # t_f when free, or each phase's duration
            count = nlp.shapes["tf"][0]
            parts["tf"] = problem.final_time / count * rng.uniform(0.8, 1.2, size=(count, 1))
        args = (nlp.flatten(parts), parameter_vector(problem))
        (g_generic, jac_generic), (g_blocks, jac_blocks) = generic(*args), blocks(*args)
        np.testing.assert_array_equal(np.array(g_blocks), np.array(g_generic))  # the very same expression
        expected, got = np.array(ca.densify(jac_generic)), np.array(ca.densify(jac_blocks))
        # the same derivatives by another route (reverse-free SX Jacobian against forward sweeps): equal to
        # rounding of the largest entry
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * np.abs(expected).max())
