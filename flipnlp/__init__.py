"""flipnlp: CasADi/Ipopt baseline and cross-check for Starship-like flip-landing optimisation.

Public API
----------
>>> import flipnlp
>>> case = flipnlp.load_case(1)                     # doctest: +SKIP
>>> problem = flipnlp.build_problem(case)           # doctest: +SKIP
>>> solution, raw = flipnlp.solve_ipopt(problem)    # doctest: +SKIP
>>> solution.success, solution.verification.fuel_kg  # doctest: +SKIP
"""

from flipnlp.case import Case, CaseError, load_case, with_overrides
from flipnlp.ipopt import solve_ipopt
from flipnlp.nlp import FlipNlp, Guess
from flipnlp.problem import Problem, build_problem
from flipnlp.solution import Solution, load_trajectory, save_solution
from flipnlp.verify import Verification, resimulate, verify

__all__ = [
    "Case",
    "CaseError",
    "FlipNlp",
    "Guess",
    "Problem",
    "Solution",
    "Verification",
    "build_problem",
    "load_case",
    "load_trajectory",
    "resimulate",
    "save_solution",
    "solve_ipopt",
    "verify",
    "with_overrides",
]
