"""The gimbal trim: the servo's offset estimated from the encoder, by hand and in a flight."""

import dataclasses
import math

import numpy as np
import pytest

from flipnlp.case import with_settings
from flipnlp.errors import InputError
from flipnlp.studies.closed_loop.flight import Flight, fly
from flipnlp.studies.closed_loop.guidance import fly_closed_loop
from flipnlp.studies.closed_loop.nominal import nominal_plan, planner_problem
from flipnlp.studies.closed_loop.trim import GimbalTrim
from flipnlp.studies.closed_loop.truth import Truth, zero_draw

MISALIGNMENT_DEG = 0.3


def test_the_first_update_is_the_scalar_kalman_step_of_a_linear_lag(small_case):
    """A linear servo (no slew limit) held at a command c for dt from the reading d0 reaches
    c + e + (d0 - c - e) exp(-dt / T_d): the reading's surprise is e (1 - exp(-dt / T_d)) = e s, and one Kalman
    step from the prior variance P gives e P s^2 / (P s^2 + R). The exponential is the lag's exact solution,
    not the trim's RK4 (ten steps per time constant: about 2e-6 of the answer here, hence 1e-5)."""
    problem = planner_problem(small_case)
    tau = problem.params.gimbal_time_constant
    trim = GimbalTrim(problem, prior_deg=0.5, noise_deg=0.02)
    e, d0, c = math.radians(MISALIGNMENT_DEG), math.radians(1.0), math.radians(-2.0)
    dt = 0.25 / problem.scales.time_s
    s = 1.0 - math.exp(-dt / tau)
    read_after = c + e + (d0 - c - e) * math.exp(-dt / tau)
    offset = trim.update(d0, [(dt, np.array([0.7, c]))], read_after)
    P, R = math.radians(0.5) ** 2, math.radians(0.02) ** 2
    assert math.isclose(offset, e * P * s**2 / (P * s**2 + R), rel_tol=1e-5)
    assert np.allclose(trim.sent(np.array([0.7, c])), [0.7, c - offset], rtol=0, atol=1e-15)


def test_the_trim_off_leaves_commands_alone(small_case):
    trim = GimbalTrim(planner_problem(small_case), prior_deg=0.0, noise_deg=0.05)
    assert trim.update(0.0, [(0.1, np.array([0.5, 0.01]))], 0.02) == 0.0
    command = np.array([0.5, 0.01])
    assert trim.sent(command) is command


def misaligned_truth(case):
    return Truth(case, dataclasses.replace(zero_draw(case), gimbal_misalignment_deg=MISALIGNMENT_DEG))


def test_a_flight_sends_its_commands_less_the_offset_and_the_gimbal_reaches_them(small_case):
    """In the truth the servo drives towards the command sent plus e; sent = meant - ê with ê -> e, so the
    truth's gimbal ends where the commands meant put it, and the recorded segments carry the command sent."""
    plan, planner = nominal_plan(small_case)
    truth = misaligned_truth(small_case)
    trim = GimbalTrim(planner.problem, prior_deg=MISALIGNMENT_DEG, noise_deg=0.02)
    flight, z = Flight("trim"), truth.z0
    t = 0.0
    for _ in range(6):
        before, used = float(z[7]), trim.offset
        z, meant = fly(truth, flight, z, t, t + 1.0, plan, trim=trim)
        trim.update(before, meant, float(z[7]))
        t += 1.0
    assert abs(math.degrees(trim.offset) - MISALIGNMENT_DEG) < 1e-3  # the encoder is exact; a constant offset
    sent = np.radians(flight.segments["gimbal_cmd_deg"][-1])
    assert math.isclose(sent, float(plan.command(t - 1e-3)[1]) - used, abs_tol=1e-12)
    assert math.isclose(float(meant[-1][1][1]), float(plan.command(t - 1e-3)[1]), abs_tol=1e-15)


def test_the_trim_takes_out_the_descents_standing_tilt(small_case):
    """A calm flight with a 0.3° misalignment, re-planning without estimation, the gate and the terminal descent on:
    without the trim nothing explains the offset's force and torque (the re-plans' model has none, the descent's
    LQR no integral action): the descent that sinks at once reaches the ground off the pad and tilted, and so does
    case 1's, which hovers until calm, after its longest hover (the standing tilt keeps it outside the calm); with the
    trim both reach the ground on the pad's centre and upright. The same draw, only the trim and the descent differ."""
    base = ["guidance.gate_height_m=1.0", "guidance.descent_hold_s=6", "guidance.gimbal_trim_prior_deg=0.3"]
    for calm in (0.0, 0.5):
        case = with_settings(small_case, [*base, f"guidance.descent_calm_fraction={calm}"])
        plan, planner = nominal_plan(case)
        (pad_x, _, upright), si = planner.problem.target[:3], planner.problem.scales.state_si
        ends = {}
        for trim in (False, True):
            flight = fly_closed_loop(misaligned_truth(case), planner, plan, estimate=False, reserve=0.0, trim=trim)
            ends[trim] = flight.contact_s, flight.states[-1]
        off = {trim: (abs(end[0] - pad_x * si[0]), abs(end[2] - upright * si[2])) for trim, (_, end) in ends.items()}
        assert ends[True][0] is not None and ends[False][0] is not None
        assert off[True][0] < 0.05 and off[True][1] < math.radians(0.1)  # here 7 mm and 0.003°
        # without: 3.9 m and 7.4° (at once), 3.6 m and 4.8° (hovering 4 s first, down 8.6 s later)
        assert off[False][0] > 1.0 and off[False][1] > math.radians(2.0)
        assert ends[False][0] > ends[True][0] + (4.0 if calm else 0.0)


def test_bad_trim_settings_name_their_key(small_case):
    for setting, key in (("gimbal_trim_prior_deg=-0.1", "prior"), ("gimbal_trim_noise_deg=0", "noise")):
        with pytest.raises(InputError, match=rf"guidance\.gimbal_trim_{key}_deg"):
            with_settings(small_case, [f"guidance.{setting}"])
