"""Shared fixtures: the shipped case 1 and its scaled problem; hypothesis made reproducible."""

import pytest
from hypothesis import settings

from flipnlp import build_problem, load_case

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
