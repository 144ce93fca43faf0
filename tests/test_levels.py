"""The ladder as data, and level variants: parsed specs, full record names, pairing with their level."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swingrl.levels import (LEVEL_SPEC_HELP, LEVELS, PAPER_LEVELS, get_level, level_digest, level_title, rig_level,
                            variant, with_channel, with_wind)
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.config import EnvConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv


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


# ---------------------------------------------------------------------------------------------- beyond the paper
def test_l6_storm_is_l4s_system_and_channel_in_turbulent_6_to_10_m_s_wind_marked_beyond_the_paper():
    storm, l4 = LEVELS["L6"], LEVELS["L4"]
    assert "beyond the paper" in storm.title and "L6 Storm (beyond the paper)" in LEVEL_SPEC_HELP
    assert storm.wind_speed == (6.0, 10.0) and storm.gusts and storm.turbulence == (0.10, 0.25)
    assert storm.replace(name="L4", family="L4", title=l4.title, wind_speed=l4.wind_speed, turbulence=(0.0, 0.0)) == l4
    assert all(LEVELS[name].turbulence == (0.0, 0.0) and LEVELS[name].horizon == 0.0 for name in PAPER_LEVELS)


@pytest.mark.parametrize("spec, name, check", [
    ("L6:turbulence=0", "L6:turbulence=0", lambda lv: lv.turbulence == (0.0, 0.0) and lv.wind_speed == (6.0, 10.0)),
    ("L6:turbulence=0.2", "L6:turbulence=0.2", lambda lv: lv.turbulence == (0.2, 0.2)),
    ("L6: turbulence = 0.05-0.15", "L6:turbulence=0.05-0.15", lambda lv: lv.turbulence == (0.05, 0.15)),
    ("L6:horizon=60", "L6:horizon=60", lambda lv: lv.horizon == 60.0 and lv.turbulence == (0.10, 0.25)),
    ("L4:turbulence=0.1-0.25,wind=6-10", "L4:wind=6-10,turbulence=0.1-0.25",
     lambda lv: lv.turbulence == (0.1, 0.25) and lv.wind_speed == (6.0, 10.0)),
    ("L5:horizon=60", "L5:horizon=60", lambda lv: lv.episode_steps(0.1, 300) == 600),
])
def test_turbulence_and_horizon_variants_parse_to_named_variants_of_their_family(spec, name, check):
    level = get_level(spec)
    assert level.name == name and level.family == name.split(":")[0] and check(level)
    assert get_level(level.name) == level
    assert level_digest(level) != level_digest(LEVELS[level.family])


@pytest.mark.parametrize("spec, message", [
    ("L6:turbulence=0.3-0.1", "0 <= LOW <= HIGH <= 0.5"),
    ("L6:turbulence=0.9", "0 <= LOW <= HIGH <= 0.5"),
    ("L6:turbulence=strong", "bad value 'strong' for turbulence"),
    ("L1:turbulence=0.2", "needs a mean wind"),
    ("L6:horizon=0", "horizon must be a time limit in seconds > 0"),
    ("L6:horizon=-5", "horizon must be"),
    ("L6:horizon=inf", "horizon must be"),
    ("L6:horizon=1min", "bad value '1min' for horizon"),
])
def test_bad_turbulence_and_horizon_specs_say_what_is_wrong(spec, message):
    with pytest.raises(ValueError, match=message):
        get_level(spec)


def test_a_horizon_must_be_whole_control_periods_and_both_envs_run_the_levels_horizon():
    with pytest.raises(ValueError, match="not a whole number of 0.1 s control periods"):
        get_level("L6:horizon=60.05").episode_steps(0.1, 300)
    level = get_level("L6:horizon=60")
    assert LEVELS["L6"].episode_steps(0.1, 300) == 300 and EnvConfig().for_level(LEVELS["L6"]) == EnvConfig()
    for env in (HoistEnv(level), HoistEnv(level, config=EnvConfig())):  # never silently cut to the env's 30 s
        env.reset(options={"episode": 0})
        assert env.config.episode_steps == 600 and env.core.horizon == 600 and env.scenario.wind_xy.shape == (601, 2)
    assert HoistVectorEnv(level, num_envs=2).core.horizon == 600 and HoistEnv("L6").core.horizon == 300
    with pytest.raises(ValueError, match=r"600 control steps, but the env runs 300.*for_level"):
        scenario_lib.sample(level, 0, horizon=300)  # a scenario cut to another horizon than its level's


def test_l6_and_its_turbulence_free_variant_share_physics_start_wind_and_channel_draws():
    for episode in (0, 7, 255):
        storm, calm = scenario_lib.sample("L6", episode), scenario_lib.sample("L6:turbulence=0", episode)
        assert storm.physical == calm.physical and storm.start == calm.start and storm.wind == calm.wind
        assert storm.channel == calm.channel
        for field in ("lost", "noise", "capture"):
            assert np.array_equal(getattr(storm.channel_draws, field), getattr(calm.channel_draws, field)), field
        assert storm.turbulence is not None and calm.turbulence is None
        assert not np.array_equal(storm.wind_xy, calm.wind_xy)
        # 60 s: the same episode for its first 30 s except the camera noise (drawn after the longer loss chain)
        long = scenario_lib.sample("L6:horizon=60", episode, horizon=600)
        assert long.physical == storm.physical and long.start == storm.start and long.wind == storm.wind
        assert long.channel == storm.channel and long.turbulence.intensity == storm.turbulence.intensity
        assert np.array_equal(long.wind_xy[:301], storm.wind_xy)
        assert np.array_equal(long.channel_draws.lost[:301], storm.channel_draws.lost)
    assert scenario_lib.sample("L6", 3).physical != scenario_lib.sample("L4", 3).physical  # L6 is its own family


RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
# Digests of the paper's levels without committed records here, as the records of `swingrl reproduce` carry them
# (gantry, iiwa14); fixed when the turbulence and horizon fields were added.
PAPER_DIGESTS = {"L5": ("68fe2ea4654e", "df2f1d26c1f6"), "L5:injected_loss=0.3": ("ead8477c6a47", "ae6df56c23dc"),
                 "L5:injected_loss=0.5": ("67dfb7de958a", "1d010cc69aa5"),
                 "L4:delay=1,loss=0.3": ("aaac90ee16fe", "0db13c697b77"),
                 "L4:delay=2,loss=0.5": ("a987fdb06858", "865845563bfb"),
                 "L4:wind=8-10": ("014a534a1501", "99921f606384")}


def test_the_digests_of_the_papers_levels_are_those_of_their_committed_records():
    stored = {}
    for folder, robot in (("table2", "gantry"), ("learned", "gantry"), ("arm", "iiwa14")):
        for line in (RESULTS / folder / "episodes.jsonl").read_text(encoding="utf-8").splitlines():
            record = json.loads(line)
            stored[(record["level"], robot)] = record["level_digest"]
    assert {level for level, _ in stored} == {"L0", "L1", "L2", "L3", "L4"}
    for (level, robot), digest in stored.items():
        assert level_digest(get_level(level), robot) == digest, (level, robot)
    for level, digests in PAPER_DIGESTS.items():
        assert (level_digest(get_level(level)), level_digest(get_level(level), "iiwa14")) == digests, level


def test_eval_help_lists_l6_and_the_new_fields_as_beyond_the_paper(capsys):
    from swingrl import cli

    with pytest.raises(SystemExit):
        cli.main(["eval", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "L6 Storm (beyond the paper)" in text
    assert "turbulence (beyond the paper:" in text and "horizon (beyond the paper:" in text


def test_table_headings_mark_every_level_beyond_the_paper():
    assert level_title("L4") == "L4 Strong gusts" and level_title("L4:wind=8-10") == "L4:wind=8-10"
    assert level_title("L6") == "L6 Storm (beyond the paper)"
    assert level_title("L6:horizon=60") == "L6:horizon=60 Storm (beyond the paper)"
    assert level_title("stage1") == "stage1"  # a level of no family here keeps its name
