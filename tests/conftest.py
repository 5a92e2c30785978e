"""Shared fixtures: the shipped case 1 and its scaled problem; hypothesis made reproducible; a fresh code cache."""

import dataclasses
import os
import tempfile

import pytest
from hypothesis import settings

from flipnlp import build_problem, load_case, with_overrides
from flipnlp.case import with_settings

# Property-based tests draw the same examples on every machine and every run (derandomised), and keep no
# example database in the working directory, so no run's inputs depend on an earlier run.
settings.register_profile("flipnlp", derandomize=True, database=None, deadline=None)
settings.load_profile("flipnlp")


@pytest.fixture(scope="session")
def case1():
    return load_case(1)


@pytest.fixture(scope="session")
def problem1(case1):
    return build_problem(case1)


@pytest.fixture(scope="session")
def small_case(case1):
    """Case 1 for closed-loop tests: K = 30 with six RK4 substeps, a re-plan every second."""
    case = with_overrides(case1, nodes=30)
    case = dataclasses.replace(case, time=dataclasses.replace(case.time, rk4_substeps=6))
    return with_settings(case, ["guidance.replan_every_s=1.0", "guidance.flyout_s=1.5"])


@pytest.fixture(scope="session", autouse=True)
def fresh_code_cache():
    """Compiled libraries go to a directory made for this session (inherited by CLI subprocesses):
    no test relies on a cache left by an earlier run, and the session compiles each structure once."""
    with tempfile.TemporaryDirectory(prefix="flipnlp-cache-") as cache:
        previous = os.environ.get("FLIPNLP_CACHE_DIR")
        os.environ["FLIPNLP_CACHE_DIR"] = cache
        yield cache
        if previous is None:
            del os.environ["FLIPNLP_CACHE_DIR"]
        else:
            os.environ["FLIPNLP_CACHE_DIR"] = previous
