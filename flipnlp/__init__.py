"""flipnlp: CasADi/Ipopt baseline and cross-check for Starship-like flip-landing optimisation.

Public API
----------
>>> import flipnlp
>>> case = flipnlp.load_case(1)                     # doctest: +SKIP
>>> problem = flipnlp.build_problem(case)           # doctest: +SKIP
>>> solution, raw = flipnlp.solve_ipopt(problem)    # doctest: +SKIP
>>> solution.success, solution.verification.fuel_kg  # doctest: +SKIP
>>> check = flipnlp.run_crosscheck(problem, adam=flipnlp.AdamSettings.from_case(problem))  # doctest: +SKIP
"""

from flipnlp.adam import AdamSettings, run_adam
from flipnlp.case import Case, CaseError, load_case, with_overrides
from flipnlp.crosscheck import CrossCheck, run_crosscheck
from flipnlp.ipopt import solve_ipopt
from flipnlp.nlp import FlipNlp, Guess
from flipnlp.plots import plot_run
from flipnlp.problem import Problem, build_problem
from flipnlp.solution import Solution, load_trajectory, save_solution
from flipnlp.verify import Verification, resimulate, verify

__all__ = [
    "AdamSettings",
    "Case",
    "CaseError",
    "CrossCheck",
    "FlipNlp",
    "Guess",
    "Problem",
    "Solution",
    "Verification",
    "build_problem",
    "load_case",
    "load_trajectory",
    "plot_run",
    "resimulate",
    "run_adam",
    "run_crosscheck",
    "save_solution",
    "solve_ipopt",
    "verify",
    "with_overrides",
]
