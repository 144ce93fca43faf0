"""The ladder as data, and level variants: parsed specs, full record names, pairing with their level."""

from __future__ import annotations

import pytest

from swingrl.levels import LEVELS, get_level, level_digest, rig_level, variant, with_channel, with_wind
from swingrl.sim import scenario as scenario_lib


def test_real_channel_levels_lose_half_their_frames_with_a_per_episode_delay():
    for name in ("L3", "L4"):  # paper Sec. IV-A: delay in {0, 100, 200} ms, bursty loss rate 0.5
        channel = LEVELS[name].channel
        assert channel.delays == (0, 1, 2) and channel.loss_rate == (0.5, 0.5) and channel.noise == 0.02
    assert LEVELS["L5"].channel.loss_rate == (0.03, 0.03)
    draws = [scenario_lib.sample("L4", i).channel for i in range(60)]
    assert {c.delay for c in draws} == {0, 1, 2} and all(c.loss_rate == 0.5 for c in draws)


@pytest.mark.parametrize("spec, name, check", [
    ("L4:loss=0.3", "L4:loss=0.3", lambda lv: lv.channel.loss_rate == (0.3, 0.3)),
    ("l4: delay=2 , loss=0.3", "L4:delay=2,loss=0.3",
     lambda lv: lv.channel.delays == (2,) and lv.channel.loss_rate == (0.3, 0.3)),
    ("L4:wind=6-8", "L4:wind=6-8", lambda lv: lv.wind_speed == (6.0, 8.0) and lv.gusts),
    ("L5:injected_loss=0.3", "L5:injected_loss=0.3",
     lambda lv: abs(lv.channel.loss_rate[0] - (1 - 0.97 * 0.7)) < 1e-12),
])
def test_variant_specs_parse_to_named_variants_of_their_family(spec, name, check):
    level = get_level(spec)
    assert level.name == name and level.family == name.split(":")[0] and check(level)
    assert get_level(level.name) == level  # the canonical name parses back to the same level
    assert level_digest(level) != level_digest(LEVELS[level.family])


def test_helpers_build_the_same_variants_as_specs():
    assert with_channel(LEVELS["L4"], delay=2, loss_rate=0.3) == get_level("L4:loss=0.3,delay=2")
    assert with_wind(LEVELS["L4"], 6, 8) == get_level("L4:wind=6-8")
    assert rig_level(0.3) == get_level("L5:injected_loss=0.3") and rig_level(0.0) is LEVELS["L5"]
    assert variant(get_level("L4:wind=6-8"), delay=1).name == "L4:delay=1,wind=6-8"


@pytest.mark.parametrize("spec, message", [
    ("L9", "unknown level 'L9'.*L0, L1, L2, L3, L4, L5"),
    ("L4:foo=1", "unknown field 'foo'"),
    ("L4:loss", "not FIELD=VALUE"),
    ("L4:loss=x", "bad value 'x' for loss"),
    ("L4:loss=1.5", r"loss must lie in \[0, 1\)"),
    ("L4:wind=5", "bad value '5' for wind"),
    ("L4:wind=8-6", "0 <= LOW <= HIGH"),
    ("L4:delay=-1", "delay must be"),
    ("L4:loss=0.1,loss=0.2", "given twice"),
    ("L3:injected_loss=0.2", "L5 only"),
])
def test_bad_specs_say_what_is_wrong(spec, message):
    with pytest.raises(ValueError, match=message):
        get_level(spec)


@pytest.mark.parametrize("spec", ["L4:loss=0.3", "L4:delay=2,loss=0.3", "L4:wind=6-8"])
def test_a_variant_keeps_the_physical_draws_of_its_level(spec):
    for episode in (0, 7, 255):
        base, var = scenario_lib.sample("L4", episode), scenario_lib.sample(spec, episode)
        assert var.physical == base.physical and var.start == base.start
        if "wind" not in spec:
            assert var.wind == base.wind
        else:  # the wind band changes the speed, but the draw behind it is the same (paired)
            assert var.wind.direction == base.wind.direction
    assert scenario_lib.sample("L4", 3).physical != scenario_lib.sample("L4", 4).physical


def test_the_mean_wind_of_a_variant_is_its_levels_when_the_band_is_unchanged():
    for episode in (0, 7):
        assert scenario_lib.sample("L4:loss=0.3", episode).wind.mean_speed == \
            scenario_lib.sample("L4", episode).wind.mean_speed
