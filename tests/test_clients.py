"""Standard wrappers and RL libraries on top of the envs: Gymnasium's episode statistics, SB3's checker and PPO.

``info["episode"]`` is the key these clients reserve for episode statistics; the env reports its episode index
as ``info["episode_index"]`` so that both can live in one info dict.
"""

import gymnasium as gym
import numpy as np
import pytest

import swingrl  # noqa: F401  (registers the environments)
from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv

from helpers import calm

DESCEND = np.array([0.0, 0.0, -0.05])  # straight down: every episode ends well before the 300-step timeout


def test_single_env_under_record_episode_statistics():
    env = gym.wrappers.RecordEpisodeStatistics(gym.make("SwingRL/Hoist-L1-v0"))
    _, info = env.reset(seed=0, options={"episode": 3})
    assert info["episode_index"] == 3 and "episode" not in info
    rewards, done = [], False
    while not done:
        _, reward, terminated, truncated, info = env.step(DESCEND)
        rewards.append(reward)
        done = terminated or truncated
    assert info["episode_index"] == 3
    stats = info["episode"]
    assert stats["l"] == len(rewards) < 300
    assert stats["r"] == pytest.approx(sum(rewards))
    assert "success_strict" in info


def test_single_env_episode_index_of_a_scenario():
    env = HoistEnv("L1")
    _, info = env.reset(options={"scenario": calm("L1", episode=5)})
    assert info["episode_index"] == 5


def test_vector_env_under_vector_record_episode_statistics():
    num_envs = 3
    env = gym.wrappers.vector.RecordEpisodeStatistics(HoistVectorEnv("L1", num_envs=num_envs))
    episodes = [0, 1, 2]
    _, infos = env.reset(seed=0, options={"episodes": episodes})
    np.testing.assert_array_equal(infos["episode_index"], episodes)
    returns, lengths = np.zeros(num_envs), np.zeros(num_envs, dtype=int)
    ended = np.zeros(num_envs, dtype=bool)
    for _ in range(300):
        _, reward, terminated, truncated, infos = env.step(np.tile(DESCEND, (num_envs, 1)))
        returns[~ended] += reward[~ended]
        lengths[~ended] += 1
        done = terminated | truncated
        if done.any():
            first = done & ~ended
            stats, mask = infos["episode"], infos["_episode"]
            np.testing.assert_array_equal(mask, done)
            np.testing.assert_array_equal(stats["l"][first], lengths[first])
            np.testing.assert_allclose(stats["r"][first], returns[first])
            np.testing.assert_array_equal(infos["final_info"]["episode_index"][first], np.asarray(episodes)[first])
            ended |= done
        if ended.all():
            break
    assert ended.all()
    assert env.episode_count >= num_envs and all(n in env.length_queue for n in lengths)


def test_sb3_check_env():
    env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env_checker.check_env(HoistEnv("L1"), warn=True)


def test_sb3_ppo_learns_512_steps_on_l1():
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = gym.make("SwingRL/Hoist-L1-v0")
        model = sb3.PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu",
                        verbose=0)
        model.learn(512)
    finally:
        torch.set_num_threads(threads)
    assert model.num_timesteps == 512 and len(model.ep_info_buffer) > 0
    for ep_info in model.ep_info_buffer:  # SB3's Monitor wrote its statistics beside the env's info
        assert {"r", "l", "t"} <= set(ep_info)
