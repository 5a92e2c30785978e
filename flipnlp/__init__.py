"""flipnlp: CasADi/Ipopt baseline and cross-check for Starship-like flip-landing optimisation.

Public API (each name is imported on first use, so ``import flipnlp`` is cheap
and never touches matplotlib's backend or torch)
----------
>>> import flipnlp
>>> case = flipnlp.load_case(1)                     # doctest: +SKIP
>>> problem = flipnlp.build_problem(case)           # doctest: +SKIP
>>> solution, raw = flipnlp.solve_ipopt(problem, evaluation=flipnlp.Evaluation(compile=True))  # doctest: +SKIP
>>> solution.success, solution.verification.fuel_kg  # doctest: +SKIP
>>> check = flipnlp.run_crosscheck(problem, adam=flipnlp.AdamSettings.from_case(problem), ptr="cold")  # doctest: +SKIP
>>> ptr = flipnlp.solve_ptr(flipnlp.shared_nlp(problem))  # successive convexification   # doctest: +SKIP
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("flipnlp")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

_EXPORTS = {
    "AdamSettings": "solvers.adam_settings",
    "run_adam": "solvers.adam",
    "Case": "case",
    "InputError": "errors",
    "load_case": "case",
    "with_overrides": "case",
    "CrossCheck": "studies.crosscheck",
    "run_crosscheck": "studies.crosscheck",
    "Evaluation": "solvers.codegen",
    "solve_ipopt": "solvers.ipopt",
    "solve_ptr": "solvers.ptr",
    "FlipNlp": "solvers.nlp",
    "Guess": "solvers.nlp",
    "shared_nlp": "solvers.nlp",
    "plot_run": "plots.run_figures",
    "Problem": "problem",
    "build_problem": "problem",
    "Solution": "solution",
    "load_trajectory": "solution",
    "save_solution": "solution",
    "Verification": "verification",
    "resimulate": "verification",
}  # the verdict function is flipnlp.verification.verify: the module's name shadows it here

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(import_module(f"flipnlp.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'flipnlp' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
