"""What a count of successes says about a rate: exact (Clopper–Pearson) binomial confidence bounds.

A study of ``n`` independent draws with ``k`` successes (landings, verified optima) bounds the
success probability *under the modelled disturbance distribution*; it says nothing about effects
the model leaves out. The bounds are exact (conservative): they hold at their stated confidence for
every true rate, however small ``n`` is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flipnlp.errors import InputError


def check_confidence(confidence: float) -> None:
    """Refuse a confidence level outside (0, 1) (:class:`~flipnlp.errors.InputError`)."""
    if not 0 < confidence < 1:
        raise InputError(f"`confidence`: must lie in (0, 1), got {confidence}")


def _check(successes: int, trials: int, confidence: float) -> None:
    if not 0 <= successes <= trials:
        raise InputError(f"`successes`: must lie in 0..{trials}, got {successes}")
    check_confidence(confidence)


def lower_bound(successes: int, trials: int, confidence: float = 0.95) -> float:
    """The one-sided lower confidence bound of the success rate [-]: the rate is at least this with
    ``confidence`` (0 for no trials or no success)."""
    _check(successes, trials, confidence)
    if successes == 0:
        return 0.0
    from scipy.stats import beta

    return float(beta.ppf(1.0 - confidence, successes, trials - successes + 1))


def upper_bound(successes: int, trials: int, confidence: float = 0.95) -> float:
    """The one-sided upper confidence bound of the success rate [-] (1 when every trial succeeded)."""
    _check(successes, trials, confidence)
    return 1.0 - lower_bound(trials - successes, trials, confidence)


def clopper_pearson(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The exact two-sided interval ``(lo, hi)`` [-] holding the success rate with ``confidence``.

    Each end is a one-sided bound at ``(1 + confidence) / 2``: 197 of 200 at 95 % gives
    (0.957, 0.997).
    """
    check_confidence(confidence)
    one_sided = (1.0 + confidence) / 2.0
    return lower_bound(successes, trials, one_sided), upper_bound(successes, trials, one_sided)


def runs_to_show(target_rate: float, confidence: float = 0.95, failures: int = 0) -> int:
    """The fewest runs whose one-sided lower bound reaches ``target_rate`` when ``failures`` of them fail.

    The zero-failure case is the closed form ``ceil(ln(1 - confidence) / ln(target))``: 99.73 % at 95 %
    takes 1109 runs, at 90 % 852; allowing one failure, 1756.
    """
    if not 0 < target_rate < 1:
        raise InputError(f"`target_rate`: must lie in (0, 1), got {target_rate}")
    _check(0, failures, confidence)
    n = max(failures + 1, math.ceil(math.log(1.0 - confidence) / math.log(target_rate)))
    while lower_bound(n - failures, n, confidence) < target_rate:
        n += 1
    return n


@dataclass(frozen=True)
class SequentialPlan:
    """A study that stops as soon as its claim "rate >= ``target_rate``" is decided, planned before any run.

    The rate is looked at after each of ``looks`` runs (the first look is the fewest runs that could show
    the claim, then doubling, the last at the study's most runs); each look tests both directions at the
    one-sided ``level`` = 1 - (1 - ``confidence``) / len(``looks``). By the union bound the chance that the
    study ever states a wrong claim is at most 1 - ``confidence`` (conservative: Bonferroni over the looks).
    """

    target_rate: float
    confidence: float
    looks: tuple[int, ...]

    @property
    def level(self) -> float:
        return 1.0 - (1.0 - self.confidence) / len(self.looks)

    def verdict(self, successes: int, trials: int) -> str:
        """``"shown"`` (lower bound >= target), ``"refuted"`` (upper bound < target) or ``"undecided"``."""
        if lower_bound(successes, trials, self.level) >= self.target_rate:
            return "shown"
        if upper_bound(successes, trials, self.level) < self.target_rate:
            return "refuted"
        return "undecided"


def sequential_plan(target_rate: float, confidence: float, max_runs: int) -> SequentialPlan:
    """The looks of a study of at most ``max_runs`` that tries to show "rate >= ``target_rate``": the fewest
    looks ``m`` whose first look, the failure-free count at level 1 - (1 - ``confidence``) / m, leaves room
    for at most ``m`` looks when doubling to ``max_runs``.

    Raises
    ------
    InputError
        ``target_rate`` or ``confidence`` outside (0, 1), ``max_runs < 1``.
    """
    if max_runs < 1:
        raise InputError(f"`max_runs`: must be >= 1, got {max_runs}")
    check_confidence(confidence)
    count = 0
    while True:  # ends: doubling makes at most log2(max_runs) + 1 looks
        count += 1
        looks = [min(runs_to_show(target_rate, 1.0 - (1.0 - confidence) / count), max_runs)]
        while looks[-1] < max_runs:
            looks.append(min(2 * looks[-1], max_runs))
        if len(looks) <= count:  # fewer looks than planned for: each may spend more
            return SequentialPlan(target_rate, confidence, tuple(looks))
