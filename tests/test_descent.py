"""The terminal descent: the plans' gate above the pad, and the sink to ground contact from there.

Small settings (``conftest.small_case``: K = 30 with six RK4 substeps, VM evaluation); the expected contact
time and speed are worked out by hand from the case's numbers.
"""

import dataclasses
import math

import numpy as np
import pytest

from flipnlp import FlipNlp
from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.problem import approach_floor, hover_throttle, upright_nodes
from flipnlp.studies.closed_loop.estimation import NOMINAL_ESTIMATE
from flipnlp.studies.closed_loop.flight import Flight
from flipnlp.studies.closed_loop.guidance import Attempt, Planner
from flipnlp.studies.closed_loop.lqr import descend, is_calm
from flipnlp.studies.closed_loop.navigation import Navigation
from flipnlp.studies.closed_loop.nominal import nominal_plan, planner_problem
from flipnlp.studies.closed_loop.study import RunSpec, fly_methods, touchdown
from flipnlp.studies.closed_loop.truth import Truth, zero_draw

from helpers import small_problem

GATE = ["guidance.gate_height_m=0.5", "guidance.gate_speed_mps=0.3", "guidance.descent_hold_s=4"]
AT_ONCE = [  # the descent of 2026-12-24: it sinks at once, its LQR weighing position to 1 m and the gimbal to 2 deg
    "guidance.descent_calm_fraction=0",
    "guidance.descent_position_m=1",
    "guidance.descent_gimbal_deg=2",
]
CALM = [  # case 1's since 2026-12-25: a hover (at most 4 s) until within half the envelope, position to 0.5 m, the
    "guidance.descent_calm_fraction=0.5",  # gimbal to 0.5 deg
    "guidance.descent_hover_max_s=4",
    "guidance.descent_position_m=0.5",
    "guidance.descent_gimbal_deg=0.5",
]


def hand_contact(case, height_m: float, speed_mps: float, mass_kg: float) -> tuple[float, float, float]:
    """Contact time [s], sink speed [m/s] and the speed's largest drift [m/s] of a sink at constant speed whose
    thrust holds each re-plan interval's starting weight: within an interval the mass burns at ``mdot =
    weight / (g0 I_sp)``, so the net acceleration grows to ``g mdot dt / m`` and the speed drifts by at most
    ``g mdot dt t / (2 m)`` by time t (drag at 0.3 m/s is 1e-5 g)."""
    g, dt = case.environment.gravity_mps2, case.guidance.replan_every_s
    t = height_m / speed_mps
    drift = g * (mass_kg * g / (9.80665 * case.vehicle.isp_s)) / mass_kg * dt * t / 2
    return t, speed_mps, drift


def test_the_plans_end_at_the_gate(small_case):
    case = with_settings(small_case, GATE)
    plan, planner = nominal_plan(case)
    s = planner.problem.scales
    pad = small_case.target.position_m[1]
    assert plan.states[1, -1] * s.length_m == pytest.approx(pad + 0.5, abs=1e-6)  # 0.5 m above the pad
    assert plan.states[4, -1] * s.velocity_mps == pytest.approx(-0.3, abs=1e-6)  # sinking at 0.3 m/s
    assert plan.states[2, -1] == pytest.approx(math.pi / 2, abs=1e-6)  # upright


def sink_from_the_gate(case, pitch_deg: float = 0.0, rate_degps: float = 0.0) -> tuple[Flight, np.ndarray]:
    """The terminal descent flown in the calm truth from the gate of ``case``'s planner, ``pitch_deg`` from
    upright and turning at ``rate_degps``, navigation perfect: the flight and its start (9,)."""
    truth, problem = Truth(case, zero_draw(case)), planner_problem(case)
    z = truth.z0.copy()
    z[:8] = problem.x0
    rate = math.radians(rate_degps) / problem.scales.state_si[5]
    pitch = math.pi / 2 + math.radians(pitch_deg)
    z[[0, 1, 2, 3, 4, 5, 7]] = [*problem.target[:2], pitch, 0.0, problem.target[4], rate, 0.0]
    flight, navigation = Flight("closed_loop"), Navigation(truth, problem, case.guidance)
    descend(truth, flight, navigation, problem, (z, z[:8].copy(), math.nan), NOMINAL_ESTIMATE, 0.0)
    return flight, z


@pytest.mark.parametrize("hold_s", [4.0, 0.5])
def test_from_the_gate_the_descent_sinks_to_contact_at_the_gates_speed(small_case, hold_s):
    """From 0.5 m at 0.3 m/s contact comes after 1.67 s: within one leg of a 4 s hold, or after the second leg
    of a 0.5 s hold (each leg one whole 1 s interval): the descent sinks on leg after leg to the ground."""
    case = with_settings(small_case, [*GATE, f"guidance.descent_hold_s={hold_s}"])
    flight, z = sink_from_the_gate(case)
    assert flight.contact_s is not None
    t_hand, speed_hand, drift = hand_contact(case, 0.5, 0.3, z[6] * planner_problem(case).scales.mass_kg)
    end = flight.states[-1]
    # the truth (DOP853) and the nominal (RK4, one interval) differ by rounding: the feedback stays at zero
    assert -end[4] == pytest.approx(speed_hand, abs=drift)  # drift 0.02 m/s at the small case's 1 s interval
    assert flight.contact_s == pytest.approx(t_hand, abs=t_hand * drift / (speed_hand - drift))
    assert abs(end[3]) < 1e-3 and abs(math.degrees(end[2]) - 90.0) < 1e-2


@pytest.mark.parametrize(
    ("weights", "sideways_range"),
    [
        (AT_ONCE, (0.0, 0.1)),
        (CALM, (0.1, 0.15)),
        ([*AT_ONCE, "guidance.descent_velocity_mps=0.5", "guidance.descent_gimbal_deg=0.5"], (0.2, 0.5)),
    ],
)
def test_the_descents_own_weights_take_out_the_gates_allowed_tilt(small_case, weights, sideways_range):
    """From the upright stretch's worst allowed gate state (1° off, 1 °/s: calm at half the envelope, so no
    hover), sinking 0.5 m at 0.3 m/s, one command per 0.25 s, without the slew limit: the descent's weights of
    2026-12-24 (velocity 0.1 m/s, gimbal 2°) leave 0.06 m/s sideways at contact (measured), case 1's gentler
    ones (gimbal 0.5°, position 0.5 m) 0.12 m/s, the ``[lqr]`` baseline's (0.5 m/s, 0.5°) 0.29 m/s."""
    settings = [*GATE, "guidance.replan_every_s=0.25", *weights]
    flight, _ = sink_from_the_gate(with_settings(small_case, settings), 1.0, 1.0)
    sideways = abs(flight.states[-1][3])
    assert flight.contact_s is not None
    assert sideways_range[0] < sideways < sideways_range[1]


SWING = [  # a 1 m gate, one command per 0.25 s, and the gimbal servo's 20 deg/s slew limit in the truth and the planner
    "guidance.gate_height_m=1.0",
    "guidance.gate_speed_mps=0.3",
    "guidance.descent_hold_s=6",
    "guidance.replan_every_s=0.25",
    "truth.gimbal_rate_max_degps=20",
    "guidance.gimbal_rate_max_degps=20",
]


def test_calm_reads_the_fraction_of_the_touchdown_envelope(small_case):
    """With the fraction 0.5 of case 1's envelope (2 deg, 2 deg/s, 0.5 m/s): 1 deg, 1 deg/s, 0.25 m/s sideways."""
    problem = planner_problem(with_settings(small_case, ["guidance.descent_calm_fraction=0.5"]))
    s = problem.scales.state_si
    upright = np.concatenate([problem.target, [problem.x0[6], 0.0]])

    def moved(index: int, si: float) -> np.ndarray:
        x = upright.copy()
        x[index] += si / s[index]
        return x

    assert is_calm(problem, upright)
    assert is_calm(problem, moved(4, -5.0))  # the sink rate is not the calm's business
    for index, limit in ((2, math.radians(1.0)), (5, math.radians(1.0)), (3, 0.25)):
        assert is_calm(problem, moved(index, 0.99 * limit)) and is_calm(problem, moved(index, -0.99 * limit))
        assert not is_calm(problem, moved(index, 1.01 * limit)) and not is_calm(problem, moved(index, -1.01 * limit))


def test_a_swinging_handover_hovers_until_calm_and_then_lands(small_case):
    """Handed over at the gate 1 deg off upright and turning at 4 deg/s, in the calm truth with the slew limit:
    sinking at once (:data:`AT_ONCE`) the descent touches down turning at 5.9 deg/s (measured), outside the
    2 deg/s envelope; hovering until calm (:data:`CALM`, case 1's longest hover of 4 s) it sinks only once the
    turn is out and touches down inside it (measured after 7.2 s: 0.40 m/s, 0.1 deg, 0.6 deg/s, 0.7 m off the
    pad; the hover swings out to 1.4 m and is coming back when its 4 s are up)."""
    td = small_case.touchdown
    old, _ = sink_from_the_gate(with_settings(small_case, [*SWING, *AT_ONCE]), 1.0, 4.0)
    flight, _ = sink_from_the_gate(with_settings(small_case, [*SWING, *CALM]), 1.0, 4.0)
    assert old.contact_s is not None and abs(math.degrees(old.states[-1][5])) > 2 * td.pitch_rate_degps
    assert flight.contact_s is not None
    end = flight.states[-1]
    assert math.hypot(end[3], end[4]) < td.velocity_mps and abs(math.degrees(end[5])) < td.pitch_rate_degps
    assert abs(math.degrees(end[2]) - 90.0) < td.pitch_deg and abs(end[0] - small_case.target.position_m[0]) < 1.0
    pad = small_case.target.position_m[1]
    states = np.array(flight.states)
    turning = np.abs(np.degrees(states[:, 5])) > 1.0  # outside the calm: the hover holds the gate's height
    assert turning.any() and np.all(states[turning, 1] > pad + 0.6)


def test_without_disturbances_the_closed_loop_touches_down_after_its_gate(small_case):
    case = with_settings(small_case, [*GATE, "guidance.tracking=always"])  # the shipped guidance
    flights = fly_methods(RunSpec(0, case, zero_draw(case), methods=("closed_loop",)))
    flight = flights["closed_loop"]
    landing = touchdown(flights["truth"], flight, case)
    t_hand, speed_hand, drift = hand_contact(case, 0.5, 0.3, flight.states[-1][6])
    final_s = case.time.final_time_s
    assert landing["contact"] and landing["landed"]
    # the last plan ends at the gate to 1e-8 m and m/s (measured); from there the sink slows by up to 0.03 m/s
    # (measured 0.021): the throttle holds the weight with the estimator's thrust factor, a few 1e-4 from the
    # calm truth's 1, and the proportional feedback leaves part of that offset
    assert -flight.states[-1][4] == pytest.approx(speed_hand, abs=drift + 0.03)
    assert final_s + t_hand - 0.01 < flight.contact_s < final_s + t_hand * speed_hand / (speed_hand - drift - 0.03)


def test_a_flight_low_on_its_plan_hands_over_at_the_gate(small_case, monkeypatch):
    """A truth 1 % short of thrust and no estimate: the re-plans cannot see why the vehicle sinks below them,
    and the last plan flown out meets the ground before its end at 0.53 m/s (measured), outside the envelope.
    With ``guidance.handover_below_gate`` the descent takes over at the first interval's end whose height is
    at the gate or below it (19 s, 0.1 m below the 0.5 m gate, sinking at 0.50 m/s: measured) and lands
    (0.27 m/s)."""
    import flipnlp.studies.closed_loop.guidance as guidance

    handovers, real = [], guidance.descend

    def spy(truth, flight, navigation, problem, start, factors, t_s):
        handovers.append((t_s, (start[1][1] - problem.target[1]) * problem.scales.length_m))
        return real(truth, flight, navigation, problem, start, factors, t_s)

    monkeypatch.setattr(guidance, "descend", spy)
    short = [*GATE, "guidance.estimate=false", "guidance.thrust_reserve=0"]
    final_s, td = small_case.time.final_time_s, small_case.touchdown
    verdicts = {}
    for handover in (False, True):
        case = with_settings(small_case, [*short, f"guidance.handover_below_gate={str(handover).lower()}"])
        draw = dataclasses.replace(zero_draw(case), thrust_bias=-0.01)
        flights = fly_methods(RunSpec(0, case, draw, methods=("closed_loop",)))
        verdicts[handover] = flights["closed_loop"].contact_s, touchdown(flights["truth"], flights["closed_loop"], case)
    contact_s, landing = verdicts[False]
    assert contact_s < final_s and landing["velocity_mps"] > td.velocity_mps  # into the ground on the last plan
    ((handover_s, height_m),) = handovers  # one descent: the flight with the handover
    assert handover_s < final_s - case.guidance.replan_every_s + 1e-9 and -0.5 < height_m <= 0.0
    contact_s, landing = verdicts[True]
    assert contact_s > handover_s and landing["landed"] and landing["velocity_mps"] < 0.6 * td.velocity_mps


def test_a_gate_speed_must_be_positive(small_case):
    with pytest.raises(InputError, match=r"guidance\.gate_speed_mps"):
        with_settings(small_case, ["guidance.gate_speed_mps=0"])
    with pytest.raises(InputError, match=r"guidance\.descent_hold_s"):
        with_settings(small_case, ["guidance.descent_hold_s=-1"])
    for setting in ("descent_calm_fraction=1.5", "descent_hover_max_s=-1", "descent_position_m=0"):
        with pytest.raises(InputError, match=rf"guidance\.{setting.split('=')[0]}"):
            with_settings(small_case, [f"guidance.{setting}"])
    with pytest.raises(InputError, match=r"guidance\.handover_below_gate: needs guidance\.descent_hold_s > 0"):
        with_settings(small_case, ["guidance.handover_below_gate=true"])  # the small case has no descent


def test_a_throttle_band_makes_the_plans_reach_the_gate_in_a_steady_sink(small_case):
    """With ``guidance.gate_throttle_band`` a re-plan's throttle over the upright stretch holds the weight at the
    previous plan's end within the band (so that a lagging engine need not jump when the descent takes over);
    the fuel optimum without it cuts the throttle there."""
    band = 0.02
    settings = [*GATE, "guidance.upright_final_s=2"]  # three of the small case's 0.67 s intervals
    nominal, planner = nominal_plan(with_settings(small_case, settings))
    banded = Planner(
        planner.nlp,
        planner.problem,
        with_settings(small_case, [*settings, f"guidance.gate_throttle_band={band}"]).guidance,
        planner.free_nlp,
    )
    first = upright_nodes(planner.problem)
    hover = hover_throttle(planner.problem, nominal.states[6, -1])
    assert first < planner.problem.nodes
    assert np.max(np.abs(nominal.controls[0, first:] - hover)) > 2 * band
    attempt = Attempt(nominal.states[:, 0], 0.0, nominal.end_s, NOMINAL_ESTIMATE, nominal)
    plan, status, _ = banded.solve(attempt)
    assert plan is not None, status
    assert np.max(np.abs(plan.controls[0, first:] - hover)) <= band + 1e-8  # Ipopt's bound tolerance


def test_under_a_reserve_below_the_band_the_steady_end_collapses_onto_the_cap():
    """The band's bounds are per solve: the weight's throttle ± band over the upright stretch, the rest of the
    plan at the vehicle's bounds; a throttle cap below the band leaves the stretch at the cap, not an empty box."""
    problem = small_problem()
    mass, band = problem.x0[6], 0.05
    steady = dataclasses.replace(problem, upright=(3.0 / problem.scales.time_s, 0.1, 0.1), steady_end=(mass, band))
    nlp, hover = FlipNlp(steady), hover_throttle(steady, mass)
    first = upright_nodes(steady)
    for cap, expected in ((0.95, (hover - band, hover + band)), (hover - 2 * band, (hover - 2 * band,) * 2)):
        lo, hi = (nlp.unflatten(b)["U"][0] for b in nlp.bounds(steady, throttle_cap=cap))
        np.testing.assert_allclose([lo[first:], hi[first:]], np.repeat(np.array(expected)[:, None], 30 - first, 1))
        assert lo[first - 1] == steady.throttle_bounds[0] and hi[first - 1] == min(cap, steady.throttle_bounds[1])


def test_the_approach_floor_bounds_each_fixed_time_node_by_hand():
    """``approach_floor = (rate, longest)``: node k's height stays above the target's + rate x min(time left,
    longest), never above what the start reaches sinking at the slowest allowed rate, the start itself free; the
    fixed-time NLP bounds its heights so, the free-time one (whose landing time is unknown) does not."""
    problem = small_problem()  # K = 30, t_f 20 s
    s = problem.scales
    rate, longest = 0.5 / s.velocity_mps, 3.0 / s.time_s  # 0.5 m/s over the last 3 s: 1.5 m above the target
    x0 = problem.x0.copy()
    x0[1] = problem.target[1] + 1.0 / s.length_m  # start 1 m above the target: below the floor's flat 1.5 m
    floored = dataclasses.replace(problem, approach_floor=(rate, longest), x0=x0)
    floor = approach_floor(floored)
    T, K, sink = floored.final_time, floored.nodes, floored.vertical_speed_max
    assert floor[0] == -math.inf
    for k in range(1, K + 1):
        t = T * k / K
        line = floored.target[1] + rate * min(T - t, longest)
        assert floor[k] == pytest.approx(min(line, x0[1] + sink * t), abs=1e-12)
    assert floor[1] < x0[1] and floor[K // 2] == pytest.approx(x0[1] + sink * T / 2)  # the start's reach binds
    fixed, free = FlipNlp(floored), FlipNlp(floored, free_time=True)
    lo_fixed, lo_free = (nlp.unflatten(nlp.bounds(floored)[0])["X"][1] for nlp in (fixed, free))
    np.testing.assert_allclose(lo_fixed, np.maximum(floor, floored.height_min))
    np.testing.assert_allclose(lo_free, floored.height_min)
    assert np.all(approach_floor(problem) == -math.inf)  # off by default


def test_the_oracle_asks_the_planner_without_the_guidances_margins(small_case):
    """The landable oracle's planner and nominal have neither the approach floor nor the fuel reserve (a verdict
    that moved with the guidance's margins would move the share of landable draws landed); the NLPs are shared."""
    from flipnlp.studies.closed_loop.oracle import oracle_case

    margins = ["guidance.approach_floor_mps=0.5", "guidance.approach_floor_s=3", "guidance.fuel_reserve_kg=1400"]
    case = with_settings(small_case, margins)
    (_, planner), (bare_nominal, bare) = nominal_plan(case), nominal_plan(oracle_case(case))
    p, s = planner.problem, planner.problem.scales
    dry = small_case.vehicle.mass_dry_kg
    assert p.mass_bounds[0] * s.mass_kg == pytest.approx(dry + 1400.0, abs=1e-6)
    assert p.approach_floor == pytest.approx((0.5 / s.velocity_mps, 3.0 / s.time_s))
    assert bare.problem.mass_bounds[0] * s.mass_kg == pytest.approx(dry, abs=1e-6)
    assert np.all(approach_floor(bare.problem) == -math.inf) and bare.nlp is planner.nlp
    margin_free, _ = nominal_plan(small_case)  # the oracle's nominal is the case's without the margins
    np.testing.assert_allclose(bare_nominal.states, margin_free.states, rtol=0, atol=1e-12)
