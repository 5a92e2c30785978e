"""Shared fixtures: the shipped case 1 and its scaled problem; hypothesis made reproducible; a fresh code cache."""

import os
import tempfile

import pytest
from hypothesis import settings

from flipnlp import build_problem, load_case

from helpers import small_case_file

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
def small_case(tmp_path_factory):
    """Case 1 for closed-loop tests (``helpers.small_case_file``): K = 30, six RK4 substeps, a re-plan every second."""
    return load_case(small_case_file(tmp_path_factory.mktemp("small_case")))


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
