"""Exact binomial bounds: against the binomial tail summed term by term (not scipy's beta), the closed forms
and the run counts the certification literature quotes; then where the studies report them."""

import math

import pytest

from flipnlp.errors import InputError
from flipnlp.studies.confidence import clopper_pearson, lower_bound, runs_to_show, upper_bound


def tail_at_least(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p), summed term by term (each term through logarithms: C(1109, 500)
    overflows a float)."""

    def log_term(j: int) -> float:
        log_comb = math.lgamma(n + 1) - math.lgamma(j + 1) - math.lgamma(n - j + 1)
        return log_comb + j * math.log(p) + (n - j) * math.log1p(-p)

    return math.fsum(math.exp(log_term(j)) for j in range(k, n + 1))


@pytest.mark.parametrize(("k", "n"), [(197, 200), (46, 48), (1, 10), (9, 10), (500, 1109)])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_the_lower_bound_is_the_rate_at_which_k_or_more_successes_have_probability_alpha(k, n, confidence):
    # Clopper-Pearson's definition: the lower bound L solves P(X >= k | L) = 1 - confidence; the upper U
    # solves P(X <= k | U) = 1 - confidence. 1e-9: scipy's beta quantile against an fsum of the tail
    lo, hi = lower_bound(k, n, confidence), upper_bound(k, n, confidence)
    assert tail_at_least(k, n, lo) == pytest.approx(1 - confidence, abs=1e-9)
    assert 1 - tail_at_least(k + 1, n, hi) == pytest.approx(1 - confidence, abs=1e-9)
    assert lo < k / n < hi


def test_closed_forms_at_the_ends():
    n, c = 200, 0.95
    assert lower_bound(n, n, c) == pytest.approx((1 - c) ** (1 / n), rel=1e-12)  # every run landed
    assert upper_bound(0, n, c) == pytest.approx(1 - (1 - c) ** (1 / n), rel=1e-12)
    assert lower_bound(0, n, c) == 0.0 and upper_bound(n, n, c) == 1.0
    lo, hi = clopper_pearson(n, n, c)  # two-sided: each end at (1 + c) / 2
    assert lo == pytest.approx(0.025 ** (1 / n), rel=1e-12) and hi == 1.0
    assert lo == pytest.approx(0.98172, abs=5e-6)  # "200/200 reads as at least 98.2 %" (#32)


def test_runs_needed_for_a_three_sigma_claim():
    # the numbers: 1109 failure-free runs at 95 %, 852 at 90 %, 1756 with one failure allowed
    assert runs_to_show(0.9973, 0.95) == 1109
    assert runs_to_show(0.9973, 0.90) == 852
    assert runs_to_show(0.9973, 0.95, failures=1) == 1756
    for failures, n in ((0, 1109), (1, 1756)):  # the fewest: one run less does not show it
        assert lower_bound(n - 1 - failures, n - 1, 0.95) < 0.9973 <= lower_bound(n - failures, n, 0.95)


@pytest.mark.parametrize("confidence", [0.0, 1.0, 1.5, float("nan")])
def test_a_confidence_outside_the_open_unit_interval_is_refused(confidence):
    with pytest.raises(InputError, match="`confidence`: must lie in"):
        clopper_pearson(1, 2, confidence)
    with pytest.raises(InputError, match="`successes`"):
        lower_bound(3, 2)
