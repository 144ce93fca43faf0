"""Camera channel: loss statistics, exact delay, observation age per eq. (1)."""

import dataclasses

import numpy as np
import pytest

from swingrl.levels import get_level, with_channel
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.channel import capture_steps, gilbert_elliott_losses
from swingrl.sim.env import HoistEnv


@pytest.mark.parametrize("rate", [0.03, 0.3, 0.5])
def test_loss_fraction_matches_configured_rate(rate):
    lost = gilbert_elliott_losses(np.random.default_rng(1), 20_000, rate, mean_burst_length=3.0)
    assert abs(lost.mean() - rate) <= 0.02


def test_losses_are_bursty_with_the_configured_mean_burst_length():
    lost = gilbert_elliott_losses(np.random.default_rng(2), 50_000, 0.3, mean_burst_length=3.0)
    edges = np.diff(np.r_[0, lost.astype(int), 0])
    bursts = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert abs(bursts.mean() - 3.0) < 0.2


def test_invalid_loss_settings_raise():
    with pytest.raises(ValueError, match="loss_rate"):
        gilbert_elliott_losses(np.random.default_rng(0), 10, 1.2, 3.0)
    with pytest.raises(ValueError, match="burst"):
        gilbert_elliott_losses(np.random.default_rng(0), 10, 0.3, 0.5)


def _noiseless(level):
    return level.replace(channel=dataclasses.replace(level.channel, noise=0.0))


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_delay_is_exact_without_loss(delay):
    level = _noiseless(with_channel(get_level("L3"), delay=delay, loss_rate=0.0))
    env = HoistEnv(level)
    obs, info = env.reset(seed=0, options={"episode": 4})
    states, packets, ages = [info["state"]], [obs["packet"]], [obs["observation_age"][0]]
    for _ in range(15):
        obs, _, _, _, info = env.step(np.array([0.05, 0.0, 0.0]))
        states.append(info["state"]); packets.append(obs["packet"]); ages.append(obs["observation_age"][0])
    for t in range(delay, len(states)):
        np.testing.assert_array_equal(packets[t], states[t - delay])
        assert ages[t] == delay


def test_observation_age_follows_eq1_under_loss():
    level = with_channel(get_level("L4"), delay=1, loss_rate=0.5)
    env = HoistEnv(level)
    obs, _ = env.reset(seed=3, options={"episode": 7})
    lost = env.scenario.channel_draws.lost
    d = 1
    age_prev = obs["observation_age"][0]
    assert age_prev == 0 and obs["capture_step"][0] == 0  # initialisation: the reset frame is held
    saw_long_gap = False
    for t in range(1, 120):
        obs, _, term, trunc, _ = env.step(np.zeros(3))
        age = obs["observation_age"][0]
        expected = d if not lost[t - d] else age_prev + 1
        assert age == expected
        assert obs["capture_step"][0] == t - age
        saw_long_gap |= age >= d + 3
        age_prev = age
        if term or trunc:
            break
    assert saw_long_gap


@pytest.mark.parametrize("delay", [0, 1, 2, 5])
def test_capture_steps_follow_the_eq1_recursion(delay):
    lost = gilbert_elliott_losses(np.random.default_rng(delay), 400, 0.4, mean_burst_length=3.0)
    lost[0] = False
    capture = capture_steps(lost, delay)
    age = 0  # tau_0 = 0: the reset frame is held
    for t in range(len(lost)):
        if t > 0:
            age = delay if t >= delay and not lost[t - delay] else age + 1
        assert capture[t] == t - age
    assert np.all(np.diff(capture) >= 0)  # never goes back in time


def test_camera_noise_only_on_camera_entries():
    scen = scenario_lib.sample("L3", 0)
    noise = scen.channel_draws.noise
    assert np.all(noise[:, 10:] == 0.0)
    assert np.std(noise[:, :10]) > 0.0


def test_received_packets_carry_the_camera_noise_of_their_frame():
    """packet = true state at its capture step + that frame's noise: std ≈ level noise × STATE_SCALE, camera only."""
    from swingrl import spaces

    level = with_channel(get_level("L3"), delay=1, loss_rate=0.0)
    env = HoistEnv(level)
    obs, info = env.reset(seed=0, options={"episode": 2})
    states, errors = [info["state"]], []
    for _ in range(60):
        obs, _, term, trunc, info = env.step(np.array([0.02, 0.0, 0.0]))
        states.append(info["state"])
        errors.append((obs["packet"] - states[int(obs["capture_step"][0])]) / spaces.STATE_SCALE)
        if term or trunc:
            break
    errors = np.array(errors)
    np.testing.assert_array_equal(errors[:, spaces.PROPRIO], 0.0)
    assert np.std(errors[:, spaces.CAMERA]) == pytest.approx(level.channel.noise, rel=0.25)
