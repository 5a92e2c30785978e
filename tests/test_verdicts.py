"""The closed loop's verdicts by hand: each touchdown clause on its own, and the summary's counts.

Every expectation here is worked out from the case's numbers (``cases/case1.toml``: target (-360, -1200) m,
(0, -0.1) m/s, 90°, 0 °/s; envelope 1 m, 0.5 m/s, 2°, 2 °/s; dry mass 120 t) or by counting the rows, never
read off the functions under test.
"""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from flipnlp.studies.closed_loop.study import METHODS, summarize, touchdown
from flipnlp.studies.closed_loop.truth import Truth, zero_draw
from flipnlp.studies.confidence import clopper_pearson

TARGET = np.array([-360.0, -1200.0, math.pi / 2, 0.0, -0.1, 0.0])  # SI, rad


@pytest.fixture(scope="module")
def truth(case1):
    return Truth(case1, zero_draw(case1))


def flight_ending(end: dict, middle: dict | None = None):
    """A three-segment flight (SI states): 500 m up, then 50 m above the pad (or ``middle``), then the target
    plus ``end``.

    ``end`` / ``middle``: offsets by state name (``x``, ``y``, ``theta`` [rad], ``vx``, ``vy``, ``omega``
    [rad/s]) or absolute ``mass`` [kg].
    """
    names = ("x", "y", "theta", "vx", "vy", "omega")

    def state(base, changes):
        x = np.append(base, [125_000.0, 0.0]).astype(float)
        for key, value in changes.items():
            if key == "mass":
                x[6] = value
            else:
                x[names.index(key)] += value
        return x

    start = state(TARGET + np.array([0.0, 500.0, 0.0, 0.0, -50.0, 0.0]), {"mass": 135_000.0})
    states = [start, state(TARGET, middle or {"y": 50.0}), state(TARGET, end)]
    return SimpleNamespace(states=states, segments={"t_end_s": [5.0, 12.0, 20.0]}, contact_s=20.0)


def test_the_exact_target_lands_and_reports_its_fuel(truth, case1):
    td = touchdown(truth, flight_ending({}), case1)
    assert td["landed"] and td["position_m"] == 0.0 and td["velocity_mps"] == 0.0
    assert td["pitch_deg"] == pytest.approx(0.0, abs=1e-13) and td["pitch_rate_degps"] == 0.0
    assert td["fuel_kg"] == 10_000.0 and td["final_mass_kg"] == 125_000.0 and td["landing_time_s"] == 20.0
    assert td["below_pad_m"] == 0.0


# Each clause alone, just outside and just inside its limit, with the error worked out by hand. The inclusive
# edge is tested where the arithmetic is exact: 1 m along x, 0.5 m/s along vx.
CLAUSES = [
    ("position_m", {"x": 1.01}, 1.01, {"x": -0.99}, 0.99),
    ("position_m", {"y": -0.6, "x": 0.81}, math.hypot(0.6, 0.81), {"y": 0.6, "x": 0.79}, math.hypot(0.6, 0.79)),
    ("velocity_mps", {"vy": -0.505}, 0.505, {"vy": 0.495}, 0.495),
    ("velocity_mps", {"vx": 0.3, "vy": 0.41}, math.hypot(0.3, 0.41), {"vx": -0.3, "vy": 0.39}, math.hypot(0.3, 0.39)),
    ("pitch_deg", {"theta": math.radians(-2.02)}, 2.02, {"theta": math.radians(1.98)}, 1.98),
    ("pitch_rate_degps", {"omega": math.radians(2.02)}, 2.02, {"omega": math.radians(-1.98)}, 1.98),
]


@pytest.mark.parametrize(("clause", "outside", "out_value", "inside", "in_value"), CLAUSES)
def test_each_touchdown_clause_alone_decides_the_landing(truth, case1, clause, outside, out_value, inside, in_value):
    limit = getattr(case1.touchdown, clause)
    assert in_value < limit < out_value
    out = touchdown(truth, flight_ending(outside), case1)
    assert out[clause] == pytest.approx(out_value, rel=1e-12) and not out["landed"]
    within = touchdown(truth, flight_ending(inside), case1)
    assert within[clause] == pytest.approx(in_value, rel=1e-12) and within["landed"]


def test_the_envelope_is_inclusive(truth, case1):
    assert case1.touchdown.position_m == 1.0 and case1.touchdown.velocity_mps == 0.5
    td = touchdown(truth, flight_ending({"x": 1.0, "vx": 0.5}), case1)
    assert td["position_m"] == 1.0 and td["velocity_mps"] == 0.5 and td["landed"]


def test_a_flight_below_the_pad_before_the_end_does_not_land(truth, case1):
    # the pad is the target height less [path] max_below_target_m (0 m): -1200 m; the middle state dips 1.2 m
    # under it (the envelope allows the touchdown position's 1 m), 0.8 m is allowed
    deep = touchdown(truth, flight_ending({}, middle={"y": -1.2}), case1)
    assert deep["below_pad_m"] == pytest.approx(1.2, abs=1e-9) and not deep["landed"]
    shallow = touchdown(truth, flight_ending({}, middle={"y": -0.8}), case1)
    assert shallow["below_pad_m"] == pytest.approx(0.8, abs=1e-9) and shallow["landed"]


def test_the_pad_is_the_target_height_less_the_allowed_depth(case1):
    # [path] max_below_target_m = 2 m: the pad is at -1202 m; 2.5 m under the target is 0.5 m under the pad (lands),
    # 3.2 m under it is 1.2 m under the pad (does not)
    deeper = dataclasses.replace(case1, path=dataclasses.replace(case1.path, max_below_target_m=2.0))
    truth = Truth(deeper, zero_draw(deeper))
    shallow = touchdown(truth, flight_ending({}, middle={"y": -2.5}), deeper)
    assert shallow["below_pad_m"] == pytest.approx(0.5, abs=1e-9) and shallow["landed"]
    deep = touchdown(truth, flight_ending({}, middle={"y": -3.2}), deeper)
    assert deep["below_pad_m"] == pytest.approx(1.2, abs=1e-9) and not deep["landed"]


def test_every_clause_is_inclusive_at_its_limit(truth, case1):
    """An error equal to its limit lands: the envelope set to the errors of a crafted end state."""
    end = {"theta": math.radians(1.5), "omega": math.radians(-1.25)}
    errors = touchdown(truth, flight_ending(end, middle={"y": -1.0}), case1)  # exactly 1 m under the pad
    assert errors["below_pad_m"] == 1.0 == case1.touchdown.position_m
    edge = dataclasses.replace(
        case1.touchdown, pitch_deg=errors["pitch_deg"], pitch_rate_degps=errors["pitch_rate_degps"]
    )
    at_limits = dataclasses.replace(case1, touchdown=edge)
    assert touchdown(truth, flight_ending(end, middle={"y": -1.0}), at_limits)["landed"]


def test_a_flight_that_burns_below_the_dry_mass_does_not_land(truth, case1):
    dry = case1.vehicle.mass_dry_kg
    assert not touchdown(truth, flight_ending({}, middle={"mass": dry - 1.0}), case1)["landed"]
    assert not touchdown(truth, flight_ending({"mass": dry - 1.0}), case1)["landed"]
    assert touchdown(truth, flight_ending({"mass": dry}), case1)["landed"]


def test_a_non_finite_flight_does_not_land(truth, case1):
    td = touchdown(truth, flight_ending({}, middle={"vx": math.nan}), case1)
    assert td["below_pad_m"] == math.inf and not td["landed"]


def row(method, run, landed, landable=True, **extra):
    base = {"id": f"{run:04d}/{method}", "run": run, "method": method, "landed": landed, "landable": landable}
    return {**base, **extra}


def errored(method, run):
    """A crashed run's row, as ``closedloop.fly_run`` writes it: no touchdown, no ``landable``."""
    return {"id": f"{run:04d}/{method}", "run": run, "method": method, "landed": False, "error": "error: boom"}


def test_summary_counts_landings_landable_draws_and_errors_by_hand(case1):
    m = "closed_loop"
    rows = [
        row(m, 0, True, position_m=0.2, velocity_mps=0.1, pitch_deg=0.5, fuel_kg=9000.0),
        row(m, 1, False, position_m=3.0, velocity_mps=0.9, pitch_deg=1.0, fuel_kg=9100.0),  # landable, missed
        row(m, 2, False, landable=False, position_m=40.0, velocity_mps=5.0, pitch_deg=9.0, fuel_kg=9200.0),
        row(m, 3, True, landable=False, position_m=0.4, velocity_mps=0.2, pitch_deg=0.1, fuel_kg=9300.0),
        errored(m, 4),
        row("open_loop", 0, False, position_m=30.0),
    ]
    s = summarize(rows, case1)
    assert set(s) == {"closed_loop", "open_loop"}  # methods without rows are left out
    c = s[m]
    assert c["runs"] == 5 and c["landed"] == 2 and c["landing_rate"] == 2 / 5
    assert c["errors"] == 1
    assert c["landable"] == 2  # runs 0 and 1 (the errored run has no verdict)
    assert c["landed_landable"] == 1  # run 0: run 3 landed, but was not judged landable
    # percentiles over the four rows that have a touchdown: by hand, numpy's linear interpolation
    assert c["position_m"]["p50"] == pytest.approx((0.4 + 3.0) / 2) and c["position_m"]["max"] == 40.0
    assert c["position_m"]["p95"] == pytest.approx(3.0 + 0.85 * (40.0 - 3.0))
    assert c["velocity_mps"]["p50"] == pytest.approx((0.2 + 0.9) / 2) and c["velocity_mps"]["max"] == 5.0
    assert c["pitch_deg"]["p50"] == pytest.approx((0.5 + 1.0) / 2) and c["pitch_deg"]["max"] == 9.0
    assert c["fuel_kg"]["p50"] == pytest.approx(9150.0)
    assert s["open_loop"]["landed"] == 0 and s["open_loop"]["landing_rate"] == 0.0
    # the intervals count the same rows: 2 of 5 runs, 1 of the 2 landable ones (tests/test_confidence.py)
    assert c["landing_rate_ci"] == clopper_pearson(2, 5, 0.95) and c["confidence"] == 0.95
    assert c["landable_rate_ci"] == clopper_pearson(1, 2, 0.95)
    assert summarize(rows, case1, confidence=0.9)[m]["landing_rate_ci"] == clopper_pearson(2, 5, 0.9)


def test_flights_that_ended_in_the_air_are_listed_and_shown(case1):
    """Runs whose path never reached the pad are listed in ``in_air`` and counted in the table's landed cell."""
    from rich.console import Console

    from flipnlp.report import closed_loop_table

    m = "closed_loop"
    rows = [row(m, 0, True, contact=True), row(m, 1, True, contact=True), row(m, 2, False, contact=False)]
    rows += [row("lqr", 0, True, contact=True)]
    s = summarize(rows, case1)
    assert s[m]["landed"] == 2 and s[m]["in_air"] == [2] and s["lqr"]["in_air"] == []
    console = Console(width=400, record=True)
    console.print(closed_loop_table(s, case1, runs=3, seed=2000))
    text = console.export_text()
    assert "2/3 (1 in air)" in text and "1/1 (" not in text


def test_a_flight_in_the_air_lands_only_without_a_terminal_descent(truth, case1):
    """Hovering 0.3 m above the pad at the target's state, within every limit of the envelope: with the case's
    terminal descent (8 s) it has not landed, it never reached the ground; without one (``descent_hold_s = 0``)
    it is judged there, its height the position error."""
    from flipnlp.case import with_settings

    hovering = flight_ending({"y": 0.3})
    hovering.contact_s = None
    without = with_settings(case1, ["guidance.descent_hold_s=0", "guidance.handover_below_gate=false"])
    for case, landed in ((case1, False), (without, True)):
        td = touchdown(truth, hovering, case)
        assert td["position_m"] == pytest.approx(0.3, rel=1e-12) and td["velocity_mps"] == 0.0
        assert not td["contact"] and td["landed"] is landed


def test_an_errored_or_failed_row_never_counts_as_landed(case1):
    rows = [errored(m, 0) for m in METHODS] + [row(m, 1, False) for m in METHODS]
    s = summarize(rows, case1)
    for method in METHODS:
        assert s[method]["landed"] == 0 and s[method]["landing_rate"] == 0.0 and s[method]["errors"] == 1
        assert s[method]["landed_landable"] == 0 and s[method]["landable"] == 1
        assert s[method]["position_m"] == {"p50": None, "p95": None, "max": None}


def test_without_oracle_verdicts_the_landable_counts_are_unknown(case1):
    s = summarize([row("lqr", 0, True, landable=None), row("lqr", 1, False, landable=None)], case1)
    assert s["lqr"]["landable_rate_ci"] is None
    assert s["lqr"]["landable"] is None and s["lqr"]["landed_landable"] is None and s["lqr"]["landed"] == 1


def test_resolve_statistics_are_those_of_every_resolve_of_the_replanning_methods(case1):
    times, charged = [[0.01, 0.02, 0.03], [0.04, 0.05]], [[0.1, 0.2, 0.3], [0.4, 0.5]]
    rows = [
        row("closed_loop", i, True, resolve_times_s=t, resolve_charged_s=c, failed_replans=i, late_replans=2 * i)
        for i, (t, c) in enumerate(zip(times, charged, strict=True))
    ]
    rows += [row("lqr", 0, True), errored("closed_loop", 2)]  # a crashed run has no re-solve counts
    s = summarize(rows, case1)
    walls = s["closed_loop"]["resolve_time_s"]
    assert walls["p50"] == pytest.approx(0.03) and walls["max"] == 0.05
    assert walls["p95"] == pytest.approx(0.04 + 0.8 * 0.01)  # the 95th of five: 0.8 of the way from 4th to 5th
    assert s["closed_loop"]["resolve_charged_s"] == {"p50": pytest.approx(0.3), "p95": pytest.approx(0.48), "max": 0.5}
    assert s["closed_loop"]["failed_resolves"] == 1 and s["closed_loop"]["late_resolves"] == 2
    assert s["closed_loop"]["replan_interval_s"] == case1.guidance.replan_every_s
    assert "resolve_time_s" not in s["lqr"]  # LQR never re-solves


def test_landing_rate_per_bin_counts_its_rows_and_carries_their_interval():
    from flipnlp.plots.closed_loop import landing_rates

    values = [(-0.029, True), (-0.025, False), (0.015, True), (0.025, True), (0.028, True)]  # bins of 1 %
    rows = [{"method": "closed_loop", "landed": landed, "thrust_bias": v} for v, landed in values]
    rows.append({"method": "lqr", "landed": False, "thrust_bias": 0.015})  # another method's row: not counted
    centres, rates, (lo, hi) = landing_rates(rows, "closed_loop", "thrust_bias", 0.03, bins=6, confidence=0.9)
    assert centres == pytest.approx([-0.025, -0.015, -0.005, 0.005, 0.015, 0.025])
    assert rates[[0, 4, 5]] == pytest.approx([0.5, 1.0, 1.0]) and np.isnan(rates[[1, 2, 3]]).all()
    for i, (k, n) in {0: (1, 2), 4: (1, 1), 5: (2, 2)}.items():
        assert (lo[i], hi[i]) == clopper_pearson(k, n, 0.9)
    assert np.isnan(lo[1]) and np.isnan(hi[1])


def test_the_summary_ellipses_are_those_of_the_rows_signed_touchdown_errors(case1):
    from flipnlp.studies.closed_loop.study import TOUCHDOWN_COMPONENTS
    from flipnlp.studies.ellipses import dispersion_ellipse

    signed = [(0.1, 0.0, 0.02, -0.1), (-0.3, 0.0, 0.05, -0.2), (0.2, 0.1, -0.01, -0.05), (0.0, -0.2, 0.03, 0.0)]
    named = [dict(zip(TOUCHDOWN_COMPONENTS, errors, strict=True)) for errors in signed]
    rows = [row("closed_loop", i, True, **errors) for i, errors in enumerate(named)]
    rows.append(errored("closed_loop", 9))  # no touchdown: not in the ellipse
    ellipses = summarize(rows, case1)["closed_loop"]["touchdown_ellipses"]
    points = np.array(signed)
    assert ellipses["position_m"] == dispersion_ellipse(points[:, :2], 0.9973)
    assert ellipses["velocity_mps"] == dispersion_ellipse(points[:, 2:], 0.9973)
    assert ellipses["velocity_mps"]["samples"] == 4
