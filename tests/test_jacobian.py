"""The block-assembled constraint Jacobian (flipnlp.jacobian) against CasADi's generic one."""

import casadi as ca
import numpy as np
import pytest

from flipnlp import FlipNlp, build_problem, load_case, with_overrides
from flipnlp.nlp import Guess
from flipnlp.problem import parameter_vector, simple_initial_guess


@pytest.mark.parametrize("free_time", [False, True])
@pytest.mark.parametrize("case_number", [1, 2])
def test_block_jacobian_equals_casadis_generic_jacobian(case_number, free_time):
    problem = build_problem(with_overrides(load_case(case_number), nodes=6))
    nlp = FlipNlp(problem, free_time=free_time)
    options = {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}}
    generic = ca.nlpsol("generic", "ipopt", nlp._nlp, options).get_function("nlp_jac_g")
    blocks = nlp._derivatives["jac_g"]
    assert blocks.name_out() == generic.name_out() == ["g", "jac_g_x"]
    assert blocks.sparsity_out(1) == generic.sparsity_out(1)
    states, controls = simple_initial_guess(problem)
    rng = np.random.default_rng(case_number)
    for _ in range(3):  # around the cold start: states and controls of flight, with t_f when free
        guess = Guess(states * (1 + 0.05 * rng.normal(size=states.shape)), controls, problem.final_time)
        parts = {"X": guess.states, "U": guess.controls}
        if free_time:
            parts["tf"] = np.array([[problem.final_time * rng.uniform(0.8, 1.2)]])
        args = (nlp._flatten(parts), parameter_vector(problem))
        (g_generic, jac_generic), (g_blocks, jac_blocks) = generic(*args), blocks(*args)
        np.testing.assert_array_equal(np.array(g_blocks), np.array(g_generic))  # the very same expression
        expected, got = np.array(ca.densify(jac_generic)), np.array(ca.densify(jac_blocks))
        # the same derivatives by another route (reverse-free SX Jacobian against forward sweeps): equal to
        # rounding of the largest entry
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13 * np.abs(expected).max())
