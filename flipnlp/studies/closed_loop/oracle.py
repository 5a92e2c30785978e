"""Is a disturbed run landable at all? The planner's NLP asked once, generously, with the truth's constants.

The oracle judges the guidance, not the vehicle: a run that no start of :func:`oracle_verdict`
converges from is counted apart (``landable`` in the rows), because no guidance built on this
planner could have landed it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flipnlp.case import Case
from flipnlp.studies.closed_loop.flight import Plan
from flipnlp.studies.closed_loop.guidance import Attempt, Planner
from flipnlp.studies.closed_loop.truth import Truth

ORACLE_ITERATIONS = 500  # generous: the question is whether a solution exists, not how fast
ORACLE_LATER_GUESSES_S = (0.0, 5.0, 10.0)  # free-time starts: the nominal landing, and these much later [s]


def oracle_verdict(
    planner: Planner, x0: np.ndarray, landing_s: float, factors: np.ndarray, nominal: Plan
) -> bool | None:
    """Does the planner's NLP from ``x0`` at t = 0 with the :data:`ESTIMATED` ``factors`` have a solution?
    Tried with the fixed landing ``landing_s`` [s], then with a free one started from each of
    :data:`ORACLE_LATER_GUESSES_S` after it, :data:`ORACLE_ITERATIONS` Ipopt iterations each (Ipopt whoever
    re-plans in flight: the question is the problem's, not the guidance's).

    Returns ``None`` when no start converged, else whether the first that did needed a free landing time.
    """
    starts = [(False, 0.0)] + [(True, later) for later in ORACLE_LATER_GUESSES_S]
    for free_time, later in starts:
        attempt = Attempt(x0, 0.0, landing_s + later, factors, nominal, free_time=free_time,
                          max_iter=ORACLE_ITERATIONS, solver="ipopt")  # fmt: skip
        plan, _, _ = planner.solve(attempt)
        if plan is not None:
            return free_time
    return None


def landable(truth: Truth, planner: Planner, nominal: Plan) -> bool | None:
    """Could any guidance land this run? The planner's NLP from the truth's initial state at t = 0,
    given the truth's constant thrust and aerodynamic factors and steady wind (not its drift, gusts,
    I_sp, lag or misalignment), has a solution from one of :func:`oracle_verdict`'s starts (the
    nominal landing time fixed, or free from it and from later landings). ``planner`` and ``nominal`` are
    those of :func:`oracle_case`, without the guidance's own margins: a verdict that moved with them would
    move the share of landable draws landed.

    ``False`` means that no start converged: a local solver's verdict, very likely but not provably
    beyond the vehicle. ``None`` when the truth flies another aerodynamic model: the planner's
    cannot represent it.
    """
    if truth.case.disturbance.truth_aero:
        return None
    return oracle_verdict(planner, truth.problem.x0, nominal.end_s, known_estimate(truth.draw), nominal) is not None


def oracle_case(case: Case) -> Case:
    """``case`` without the guidance's margins, whose planner and nominal the oracle asks: no approach floor and no
    fuel reserve (the same built NLPs: both are per-solve bounds)."""
    bare = dataclasses.replace(case.guidance, approach_floor_mps=0.0, fuel_reserve_kg=0.0)
    return dataclasses.replace(case, guidance=bare)


def known_estimate(draw) -> np.ndarray:
    """The draw's constant thrust factor, aerodynamic factor and steady wind as an estimate
    (:data:`~flipnlp.studies.closed_loop.estimation.ESTIMATED`; the planner's own shape)."""
    return np.array([1.0 + draw.thrust_bias, 1.0 + draw.aero_factor, draw.wind_mps, 0.0, 0.0])
