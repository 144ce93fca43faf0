"""Every named episode range in one place, pairwise disjoint, and each consumer drawing from its own."""

from __future__ import annotations

import itertools

import numpy as np

from swingrl import episodes
from swingrl.episodes import (
    BENCHMARK,
    FRESH,
    PAIRED_EPISODES,
    RANGES,
    RL_TRAINING,
    TUNING,
    WM_TRAINING,
    paired_episodes,
    range_of,
)
from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv


def test_ranges_are_disjoint_and_named_once():
    for a, b in itertools.combinations(RANGES, 2):
        assert a.stop <= b.start or b.stop <= a.start, (a, b)
    assert len({r.name for r in RANGES}) == len(RANGES)
    assert {name for name, v in vars(episodes).items() if isinstance(v, episodes.EpisodeRange)} == {
        "BENCHMARK", "TUNING", "VALIDATION", "WM_TRAINING", "RL_TRAINING", "FRESH", "CAMERA_FRAMES"}
    # a named part of a range (the camera validation's frames) lies inside it, clear of the others' uses
    frames = episodes.CAMERA_FRAMES
    assert range_of(frames.start) is TUNING and range_of(frames.stop - 1) is TUNING
    assert 10_040 not in frames and 10_031 < frames.start  # the fault trials' and the hand tuning's episodes


def test_the_benchmark_is_the_paired_set():
    assert BENCHMARK.indices() == range(PAIRED_EPISODES) == paired_episodes("L1").indices
    assert range_of(0) is BENCHMARK and range_of(10_000) is TUNING and range_of(300) is None


def test_consumers_draw_from_their_ranges():
    from swingrl.wm_data import CollectConfig

    collect = CollectConfig()
    assert collect.first_episode in WM_TRAINING and collect.first_episode + collect.episodes - 1 in WM_TRAINING
    env = HoistEnv("L0")
    for seed in range(5):
        _, info = env.reset(seed=seed)
        assert info["episode_index"] in FRESH
    venv = HoistVectorEnv("L0", num_envs=3)
    venv.reset(seed=1)
    assert all(int(e) in FRESH for e in venv.episodes)
    trainer_env = HoistVectorEnv("L0", num_envs=2, episode_range=RL_TRAINING)
    trainer_env.reset(seed=2)
    for _ in range(60):  # through at least one autoreset
        trainer_env.step(np.tile([0.0, 0.0, -0.15], (2, 1)))
    assert all(int(e) in RL_TRAINING for e in trainer_env.episodes)
    draws = FRESH.draw(np.random.default_rng(0), size=1000)
    assert draws.min() >= FRESH.start and draws.max() < FRESH.stop
