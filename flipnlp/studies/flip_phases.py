"""The flip limit as a phase: hold, flip, land, the flip's duration free up to the limit (continuous time).

The node window (:mod:`flipnlp.transcription.flip_window`) holds the flip within a limit by pitch bounds at
whole nodes, so its flip ends up to one interval short of the limit. Here the one-phase case becomes four
phases over the same t_f and K (:mod:`flipnlp.phases`): **hold** keeps the pitch within the start band
``θ0 ± (band − margin)`` at its nodes, **flip** lasts at most the limit, **land** keeps it within the end band
``θf ± (band − margin)``. The flip's own nodes are unbounded, so the pitch leaves the start band after the
hold ends and has entered the end band by the flip's end (a one-interval **arrival** phase holds it in the
band at that node; after it the pitch is free, as in the report's measure): the dense flip lasts at most the
flip phase's duration, which is free up to the limit. Each phased solve starts from the window's optimum, resampled onto
its grid at the window's measured flip.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flipnlp.case import Case, validate
from flipnlp.problem import Problem, build_problem
from flipnlp.sections import Phase
from flipnlp.solution import resample
from flipnlp.solvers.nlp import FlipNlp, Guess, NlpResult
from flipnlp.transcription.flip_window import MARGIN_DEG
from flipnlp.verification import flip_span, resimulate_path

FLIP_SHARE = 2 / 9  # of K: the flip's intervals; arrival has one, hold and land the rest in their durations' ratio
SHORTEST_S = 0.05  # a phase's least duration [s], and the arrival's


def flip_phase_case(case: Case, limit_s: float, start_s: float, flip_s: float) -> Case:
    """``case`` (one phase, t_f fixed) as hold / flip / arrival / land with the flip at most ``limit_s``;
    ``start_s`` and ``flip_s`` guess when the flip starts and how long it takes [s]. The arrival is one
    interval of :data:`SHORTEST_S` whose two nodes lie in the end band; after it the pitch is free."""
    K, tf, v = case.time.nodes, case.time.final_time_s, case.vehicle
    flip = float(np.clip(flip_s, SHORTEST_S, limit_s))
    hold = float(np.clip(start_s, SHORTEST_S, tf - flip - 3 * SHORTEST_S))
    durations = (hold, flip, SHORTEST_S, tf - hold - flip - SHORTEST_S)
    flip_intervals = round(K * FLIP_SHARE)
    rest = K - flip_intervals - 1
    hold_intervals = int(np.clip(round(rest * hold / (hold + durations[3])), 1, rest - 1))
    counts = (hold_intervals, flip_intervals, 1, rest - hold_intervals)
    band = case.flip.pitch_band_deg - MARGIN_DEG
    theta0, thetaf = case.initial.pitch_deg, case.target.pitch_deg
    limits = {"hold": (tf, band, theta0), "flip": (limit_s, 0.0, thetaf), "arrival": (SHORTEST_S, band, thetaf),
              "land": (tf, 0.0, thetaf)}  # fmt: skip
    common = {"engines": 1.0, "isp_s": v.isp_s, "gimbal_max_deg": v.gimbal_max_deg, "gimbal_rate_max_degps": 0.0,
              "glide_slope_deg": 0.0, "duration_min_s": SHORTEST_S}  # fmt: skip
    phases = tuple(
        Phase(
            name=name,
            intervals=n,
            duration_s=d,
            duration_max_s=limits[name][0],
            tilt_max_deg=limits[name][1],
            tilt_about_deg=limits[name][2],
            **common,
        )
        for name, n, d in zip(limits, counts, durations, strict=True)
    )
    time = dataclasses.replace(case.time, final_time_min_s=tf, final_time_max_s=tf)
    unlimited = dataclasses.replace(case.flip, enforce=False)
    return validate(dataclasses.replace(case, phase=phases, time=time, flip=unlimited))


def solve_flip_phases(window: Problem, result: NlpResult, limit_s: float) -> tuple[Problem, FlipNlp, NlpResult]:
    """The flip limit ``limit_s`` [s] as a phase, warm-started from ``result`` (the node window's solve of
    ``window``): the phased problem, its NLP and its result."""
    s = window.scales
    t, path = resimulate_path(window, result.controls, result.final_time)
    span = flip_span(t * s.time_s, path[2], np.degrees(window.x0[2]), np.degrees(window.target[2]),
                     window.flip_band_deg)  # fmt: skip
    start_s, flip_s = (span[0], span[1] - span[0]) if span else (0.3 * window.case.time.final_time_s, limit_s)
    phased = build_problem(flip_phase_case(window.case, limit_s, start_s, flip_s))
    states, controls = resample(window.node_times(result.final_time), result.states, result.controls,
                                phased.node_times())  # fmt: skip
    guess = Guess(states, controls, phased.final_time)
    nlp = FlipNlp(phased)
    return phased, nlp, nlp.solve(guess)
