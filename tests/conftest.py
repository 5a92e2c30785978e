"""Shared fixtures: the shipped case 1 and its scaled problem."""

import pytest

from flipnlp import build_problem, load_case


@pytest.fixture(scope="session")
def case1():
    return load_case(1)


@pytest.fixture(scope="session")
def problem1(case1):
    return build_problem(case1)
