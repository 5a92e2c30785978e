"""The one vocabulary of methods: label, file-name slug, colour, dash and legend text of every method any
command reports.

A :class:`Method` (an open-loop solver) and a :class:`GuidanceMethod` (a closed-loop method) are each a ``str``
(its label), so ``solutions["adam"]`` and ``solutions[Method.ADAM]`` are the same lookup, and a row's
``"method": "lqr"`` is ``GuidanceMethod.LQR``; crosscheck, sweep, the closed loop, report, plots and
benchmarks all name methods through them.
"""

from __future__ import annotations

from enum import StrEnum


class Method(StrEnum):
    """A solution method: ``Method.IPOPT_WARM == "ipopt (warm)"``, ``.slug == "ipopt_warm"``."""

    ADAM = ("adam", "adam", "#d9641c", "--", "Adam (paper's method)")
    IPOPT_WARM = ("ipopt (warm)", "ipopt_warm", "#1f5fa8", "-", "Ipopt optimum (warm-started from Adam)")
    IPOPT_COLD = ("ipopt (cold)", "ipopt_cold", "#1f5fa8", "-", "Ipopt optimum (cold start)")
    IPOPT_REFINED = ("ipopt (refined)", "ipopt_refined", "#2e7d4f", "-", "Ipopt optimum on the refined grid")
    PTR = ("ptr", "ptr", "#8e44ad", "-.", "PTR (successive convexification, Clarabel)")

    def __new__(cls, label: str, slug: str, color: str, linestyle: str, legend: str):
        member = str.__new__(cls, label)
        member._value_ = label
        member.slug, member.color, member.linestyle, member.legend = slug, color, linestyle, legend
        return member

    @property
    def is_ipopt(self) -> bool:
        return self.slug.startswith("ipopt")


PTR_STARTS = ("cold", "warm", "ipopt")
"""Where PTR starts: the library's cold guess, Ipopt's warm start (Adam's solution or a file), Ipopt's optimum."""

SWEEP_ORDER = (Method.IPOPT_COLD, Method.ADAM, Method.IPOPT_WARM)
"""The methods a sweep runs for each sample, in the order of its rows and figure panels."""


class GuidanceMethod(StrEnum):
    """A closed-loop method: ``GuidanceMethod.LQR == "lqr"`` (also its slug), whether it re-solves the NLP in
    flight, its colour, dash and legend."""

    OPEN_LOOP = ("open_loop", False, "#c0392b", "--", "open loop (nominal optimum played back)")
    LQR = ("lqr", False, "#7f8c8d", ":", "LQR tracking of the nominal optimum")
    CLOSED_LOOP_NAIVE = ("closed_loop_naive", True, "#e67e22", "-.", "re-planning, no estimation or reserve")
    CLOSED_LOOP = ("closed_loop", True, "#1f4e79", "-", "re-planning + estimation + reserve")

    def __new__(cls, label: str, replans: bool, color: str, linestyle: str, legend: str):
        member = str.__new__(cls, label)
        member._value_ = label
        member.slug, member.replans = label, replans
        member.color, member.linestyle, member.legend = color, linestyle, legend
        return member
