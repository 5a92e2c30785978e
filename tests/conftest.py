"""Shared fixtures: the shipped case 1 and its scaled problem; hypothesis made reproducible; a fresh code cache."""

import os

import pytest
from hypothesis import settings

from flipnlp import build_problem, load_case

from helpers import small_case_file

# Property-based tests draw the same examples on every machine and every run (derandomised), and keep no
# example database in the working directory, so no run's inputs depend on an earlier run.
settings.register_profile("flipnlp", derandomize=True, database=None, deadline=None)
settings.load_profile("flipnlp")


THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pytest_configure(config):
    """With pytest-xdist's workers on every core, each worker (and what it starts) computes on one thread: two
    processes each running a multi-threaded BLAS or torch on two cores slow each other down several times over.
    Set before the workers start, so they inherit it; results move in the last digits at most, as on another CPU."""
    if getattr(config.option, "numprocesses", None):
        for name in THREAD_VARIABLES:
            os.environ.setdefault(name, "1")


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
def fresh_code_cache(tmp_path_factory):
    """Compiled libraries go to a directory made for this run of the suite (inherited by CLI subprocesses): no
    test relies on a cache left by an earlier run, and the run compiles each structure once. Under pytest-xdist
    the workers share it (the parent of their base temporary directories is the run's; concurrent builders of one
    library are safe, ``flipnlp.solvers.codegen``); pytest's own retention removes it with the run's other files."""
    root = tmp_path_factory.getbasetemp()
    cache = (root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root) / "flipnlp-cache"
    cache.mkdir(exist_ok=True)
    previous = os.environ.get("FLIPNLP_CACHE_DIR")
    os.environ["FLIPNLP_CACHE_DIR"] = str(cache)
    yield str(cache)
    if previous is None:
        del os.environ["FLIPNLP_CACHE_DIR"]
    else:
        os.environ["FLIPNLP_CACHE_DIR"] = previous
