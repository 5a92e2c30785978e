"""The one vocabulary of solution methods: label, file-name slug, colour and legend text.

A :class:`Method` is a ``str`` (its label), so ``solutions["adam"]`` and
``solutions[Method.ADAM]`` are the same lookup; crosscheck, sweep, report,
plots and benchmarks all name methods through it.
"""

from __future__ import annotations

from enum import StrEnum


class Method(StrEnum):
    """A solution method: ``Method.IPOPT_WARM == "ipopt (warm)"``, ``.slug == "ipopt_warm"``."""

    ADAM = ("adam", "adam", "#d9641c", "--", "Adam (paper's method)")
    IPOPT_WARM = ("ipopt (warm)", "ipopt_warm", "#1f5fa8", "-", "Ipopt optimum (warm-started from Adam)")
    IPOPT_COLD = ("ipopt (cold)", "ipopt_cold", "#1f5fa8", "-", "Ipopt optimum (cold start)")

    def __new__(cls, label: str, slug: str, color: str, linestyle: str, legend: str):
        member = str.__new__(cls, label)
        member._value_ = label
        member.slug, member.color, member.linestyle, member.legend = slug, color, linestyle, legend
        return member

    @property
    def is_ipopt(self) -> bool:
        return self is not Method.ADAM


SWEEP_ORDER = (Method.IPOPT_COLD, Method.ADAM, Method.IPOPT_WARM)
"""The methods a sweep runs for each sample, in the order of its rows and figure panels."""
