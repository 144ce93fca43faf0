"""The camera channel on the ladder (``LEVEL:cameras=N``, beyond the paper): the packet from what the plate
cameras see, losses where they see nothing, the level's delay, and the episode still a pure function of its key."""

from __future__ import annotations

import numpy as np
import pytest

from swingrl import spaces
from swingrl.agents.methods import make_agent
from swingrl.levels import LEVELS, get_level, level_digest
from swingrl.sim.env import HoistEnv

EPISODE = 10_000  # a tuning episode (never the benchmark's 0–255)


def _play(spec: str, steps: int = 80, method: str = "prior"):
    """(env, per-step (observation, true state)) of ``method`` for ``steps`` steps of a tuning episode."""
    env = HoistEnv(spec)
    obs, _ = env.reset(options={"episode": EPISODE})
    agent = make_agent(method, spec.partition(":")[0])
    agent.reset(obs)
    trace = [(obs, env.core.state[0].copy())]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(agent.act(obs))
        trace.append((obs, env.core.state[0].copy()))
        if terminated or truncated:
            break
    return env, trace


def test_the_camera_variants_parse_pair_with_their_level_and_leave_the_ladders_digests_alone():
    level = get_level("L4:cameras=2,blind=10")
    assert (level.name, level.family, level.cameras, level.blind) == ("L4:cameras=2,blind=10", "L4", 2, 10.0)
    assert level_digest(LEVELS["L4"]) == "22d9ff156ef4"  # the committed records' digest
    assert level_digest(level) != level_digest(LEVELS["L4"])
    for spec, says in (("L2:cameras=3", "observes the payload exactly"), ("L4:cameras=0", "1, 2 or 3"),
                       ("L4:blind=5", "give cameras= too"), ("L4:cameras=3,loss=0.2", "no loss=")):
        with pytest.raises(ValueError, match=says):
            get_level(spec)


def test_a_packet_is_the_pose_the_cameras_measured_delayed_by_the_levels_delay():
    env, trace = _play("L4:cameras=3")
    channel = env.core.camera_channels[0]
    assert not channel.lost.any()  # three cameras see the top tags throughout
    errors = []
    for t, (obs, _) in enumerate(trace):
        capture = int(obs["capture_step"][0])
        assert capture == max(t - channel.delay, 0) and int(obs["observation_age"][0]) == t - capture
        _, truth = trace[capture]
        packet = obs["packet"]
        errors.append(np.abs(packet[spaces.SWING_OFFSET] - truth[spaces.SWING_OFFSET]).max())
        assert abs(packet[spaces.HEIGHT_ERROR.start] - truth[spaces.HEIGHT_ERROR.start]) < 0.004
        assert np.abs(packet[spaces.PAYLOAD_OFFSET] - truth[spaces.PAYLOAD_OFFSET]).max() < 0.004
        assert abs(packet[spaces.TILT.start] - truth[spaces.TILT.start]) < 0.02
        np.testing.assert_array_equal(packet[spaces.PROPRIO], truth[spaces.PROPRIO])  # the robot's own rows
    assert np.median(errors) < 0.002


def test_rates_are_the_differences_of_consecutive_poses():
    env, trace = _play("L4:cameras=3")
    dt = env.config.control_dt
    rate_errors = []
    for t in range(3, len(trace)):
        obs, _ = trace[t]
        previous = trace[t - 1][0]
        if int(obs["capture_step"][0]) == int(previous["capture_step"][0]) + 1:  # two consecutive frames
            expected = (obs["packet"][spaces.SWING_OFFSET] - previous["packet"][spaces.SWING_OFFSET]) / dt
            np.testing.assert_allclose(obs["packet"][spaces.SWING_RATE], expected, atol=1e-9)
            truth = trace[int(obs["capture_step"][0])][1]
            rate_errors.append(np.abs(obs["packet"][spaces.SWING_RATE] - truth[spaces.SWING_RATE]).max())
    assert rate_errors and np.median(rate_errors) < 0.05  # a 0.1 s difference of mm-accurate poses


def test_a_blinded_single_camera_loses_every_frame_from_then_on_and_the_age_grows():
    env, trace = _play("L4:cameras=1,blind=2", steps=60)
    channel = env.core.camera_channels[0]
    blind = channel.blind_step
    assert blind == 20 and not channel.lost[:blind].any() and channel.lost[blind:len(trace)].all()
    last_seen = blind - 1
    for t, (obs, _) in enumerate(trace):
        if t - channel.delay > last_seen:
            assert int(obs["capture_step"][0]) == last_seen
            assert int(obs["observation_age"][0]) == t - last_seen


def test_a_camera_episode_is_a_pure_function_of_its_key_and_pairs_with_its_levels_physics():
    _, first = _play("L4:cameras=2", steps=40)
    _, again = _play("L4:cameras=2", steps=40)
    for (a, sa), (b, sb) in zip(first, again):
        np.testing.assert_array_equal(a["packet"], b["packet"])
        np.testing.assert_array_equal(sa, sb)
    statistical = HoistEnv("L4")
    cameras = HoistEnv("L4:cameras=2")
    for env in (statistical, cameras):
        env.reset(options={"episode": EPISODE})
    np.testing.assert_array_equal(statistical.core.context, cameras.core.context)  # cable, mass, wind: paired
    np.testing.assert_array_equal(statistical.core.state, cameras.core.state)  # the same start
