"""swingrl.rollout.play: the one episode loop, and the record, trace and world-model views of its log."""

from __future__ import annotations

import math

import numpy as np

from swingrl import spaces
from swingrl.agents.methods import make_agent
from swingrl.eval.evaluate import run_episode
from swingrl.eval.metrics import EpisodeRecord, EpisodeTrace
from swingrl.rollout import play
from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv
from swingrl.wm_data import recorded_episode


def test_record_and_trace_views_equal_the_evaluation_harness():
    env = HoistEnv("L2")
    for method, episode in (("pid", 1), ("prior", 4)):
        log = play(env, make_agent(method, "L2"), episode, seed=0)
        record, trace = run_episode(env, make_agent(method, "L2"), method, episode, 0, trace=True)
        assert EpisodeRecord.from_log(log, method) == record
        assert EpisodeTrace.from_log(log, method) == trace
        # what the record must hold, from the log's own columns (not from the function under test)
        final = log.infos[-1]
        assert (record.steps, record.episode, record.seed) == (log.length, episode, 0)
        assert (record.success_strict, record.success_broad, record.failure) == (
            final["success_strict"], final["success_broad"], final["failure"])
        assert record.swing_energy_sum == math.fsum(log.column("swing_energy")[1:])
        assert record.swing_angle_sum == math.fsum(log.column("swing_angle")[1:])
        assert trace.swing_energy == tuple(log.column("swing_energy")) and len(trace.swing_angle) == log.length + 1
        seated = round(log.length * env.config.control_dt, 9)
        assert record.time_to_seat == (seated if final["success_broad"] else None)


def test_log_holds_every_step_and_the_world_model_view_clips_commands():
    env = HoistEnv("L3")
    agent = make_agent("prior", "L3")
    log = play(env, agent, 2, seed=0, max_steps=25)
    assert log.length == 25 and len(log.observations) == len(log.infos) == 26 and len(log.actions) == 25
    assert not (log.terminated or log.truncated)
    assert all(step.action is action for step, action in zip(log.agent_steps, log.actions))
    assert set(log.observations[0]) == set(spaces.OBSERVATION_KEYS)
    assert [info["step"] for info in log.infos] == list(range(26))
    data = recorded_episode(log)
    np.testing.assert_array_equal(data.command[:-1], np.clip(log.actions, -spaces.ACTION_SCALE, spaces.ACTION_SCALE))
    assert not data.command[-1].any()
    np.testing.assert_array_equal(data.true_state, log.column("state"))
    np.testing.assert_array_equal(data.observation(7)["packet"], log.observations[7]["packet"])


def test_both_envs_build_the_same_info():
    env, venv = HoistEnv("L1"), HoistVectorEnv("L1", num_envs=2)
    _, info = env.reset(seed=0, options={"episode": 3})
    _, infos = venv.reset(seed=0, options={"episodes": [3, 4]})
    assert set(info) == set(infos)
    _, _, _, _, info = env.step(np.zeros(3))
    _, _, _, _, infos = venv.step(np.zeros((2, 3)))
    for key, value in info.items():
        np.testing.assert_array_equal(value, infos[key][0])
