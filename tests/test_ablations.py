"""The case files fly the realistic closed loop; each labelled ablation switches one named part of it off."""

import dataclasses

import pytest

from flipnlp.case import load_case
from flipnlp.errors import InputError
from flipnlp.studies.closed_loop.ablations import (
    ABLATIONS,
    GUIDANCE_MODEL_KEYS,
    NAVIGATION_KEYS,
    TRUTH_PHYSICS_KEYS,
    realism_text,
    with_ablations,
)


def test_the_case_files_ship_latency_navigation_and_case_1_the_truths_physics():
    one, two = load_case(1), load_case(2)
    for case in (one, two):
        assert case.guidance.latency_intervals == 1 and case.guidance.predict
        assert case.disturbance.nav_position_m == 0.5 and case.disturbance.nav_velocity_mps == 0.05
        assert case.disturbance.nav_position_bias_m == 0.3  # a bias, not only white noise
    assert one.truth.throttle_time_constant_s == 0.2 and one.truth.density_scale_height_m == 8500.0
    assert realism_text(one) == "navigation errors, truth physics"
    assert realism_text(two) == "navigation errors, the planner’s physics"  # #29's case-2 study: no truth physics


@pytest.mark.parametrize(
    ("name", "sections"),
    [
        ("perfect-navigation", {"disturbance": NAVIGATION_KEYS}),
        ("planner-truth", {"truth": TRUTH_PHYSICS_KEYS, "guidance": GUIDANCE_MODEL_KEYS}),
        ("zero-latency", {"guidance": ("latency_intervals",)}),
    ],
)
def test_an_ablation_zeroes_its_keys_and_leaves_every_other_key(name, sections):
    case = load_case(1)
    ablated = with_ablations(case, [name])
    for section in ("disturbance", "truth", "guidance"):
        before, after = dataclasses.asdict(getattr(case, section)), dataclasses.asdict(getattr(ablated, section))
        zeroed = set(sections.get(section, ()))
        if zeroed:  # each ablation switches off something the case file has on
            assert all(after[key] == 0 for key in zeroed) and any(before[key] != 0 for key in zeroed)
        assert {k: v for k, v in after.items() if k not in zeroed} == {
            k: v for k, v in before.items() if k not in zeroed
        }


def test_the_title_names_what_was_flown():
    both = with_ablations(load_case(1), ["perfect-navigation", "planner-truth"])
    assert realism_text(both) == "perfect navigation, the planner’s physics"
    assert realism_text(with_ablations(load_case(1), ["perfect-navigation"])) == "perfect navigation, truth physics"
    assert set(ABLATIONS) == {"zero-latency", "perfect-navigation", "planner-truth"}


def test_an_unknown_ablation_is_refused_by_name():
    with pytest.raises(InputError, match="--ablation: unknown 'calm'"):
        with_ablations(load_case(1), ["calm"])
