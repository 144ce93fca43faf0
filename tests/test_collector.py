"""The pipelined rollout collector: its physics overlaps the other group's decisions, its results do not depend on
the threads' timing, and its rollouts carry what the serial one's carry (every simulation, every timeout's value)."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest
import torch

from swingrl.rl.train import TrainConfig, Trainer
from swingrl.sim.core import EnvConfig

BUFFER_FIELDS = ("actor_obs", "critic_obs", "raw_actions", "log_probs", "values", "rewards", "terminated",
                 "truncated", "next_values")


def _trainer(tmp_path, **changes) -> Trainer:
    cfg = TrainConfig(method="swingrl", out=tmp_path / "run", num_envs=4, num_steps=12, stage_steps=(24, 400),
                      env=EnvConfig(episode_steps=5), threads=1, progress=False, validate_every=0,
                      validation_episodes=1, validate_in_background=False, pipeline=True)
    return Trainer(dataclasses.replace(cfg, **changes))


def _buffer(trainer: Trainer) -> dict[str, torch.Tensor]:
    return {name: getattr(trainer.buffer, name).clone() for name in BUFFER_FIELDS}


def test_the_physics_of_one_group_runs_while_the_other_group_decides(tmp_path):
    """Group 0's step waits until group 1's agents have prepared their next step: only a collector that steps one
    group while it decides the other gets past it (a serial one would wait for ever: here, the timeout)."""
    trainer = _trainer(tmp_path, num_steps=3)
    first, second = trainer.collector.groups
    decided = threading.Event()
    overlapped = []
    step, prepare = first.env.step, second.agents.prepare

    def waiting_step(actions):
        overlapped.append(decided.wait(timeout=20))
        decided.clear()
        return step(actions)

    def prepare_and_tell(obs):
        out = prepare(obs)
        decided.set()
        return out

    first.env.step, second.agents.prepare = waiting_step, prepare_and_tell
    trainer.collect()
    assert overlapped == [True, True, True]


def test_a_pipelined_rollout_does_not_depend_on_the_threads_timing(tmp_path):
    """The same rollout (every buffer entry, bit for bit) when the physics is slowed at random, group by group."""
    runs = []
    for delays in (None, np.random.default_rng(0)):
        trainer = _trainer(tmp_path / str(len(runs)))
        if delays is not None:
            for group in trainer.collector.groups:
                def slowed(actions, step=group.env.step):
                    time.sleep(float(delays.uniform(0.0, 0.01)))
                    return step(actions)
                group.env.step = slowed
        for _ in range(3):  # stage 1 ends after two rollouts: the third runs stage 2 with the world model
            trainer.iterate()
        runs.append((_buffer(trainer), {k: v.clone() for k, v in trainer.actor.state_dict().items()}))
    (buffer_a, actor_a), (buffer_b, actor_b) = runs
    for name in BUFFER_FIELDS:
        assert torch.equal(buffer_a[name], buffer_b[name]), name
    assert all(torch.equal(actor_a[k], actor_b[k]) for k in actor_a)


def test_every_simulation_and_every_timeout_is_in_a_pipelined_rollout(tmp_path):
    trainer = _trainer(tmp_path)
    assert [g.ids for g in trainer.collector.groups] == [range(0, 2), range(2, 4)]
    trainer.collect()
    buf = trainer.buffer
    assert buf.full and buf.truncated[:, :2].any() and buf.truncated[:, 2:].any()  # 5-step episodes time out
    assert torch.all(buf.rewards != 0.0)  # every step of every simulation was written (a step's reward is never 0)
    following = torch.cat([buf.values[1:], buf.next_values[-1:]])
    # a timeout's next value is its final observation's, not the next episode's first: in both groups
    assert not torch.equal(buf.next_values[buf.truncated], following[buf.truncated])
    torch.testing.assert_close(buf.next_values[~buf.truncated], following[~buf.truncated])
    assert trainer.total_steps == 4 * 12


def test_a_pipelined_checkpoint_refuses_a_serial_resume(tmp_path):
    trainer = _trainer(tmp_path)
    trainer.iterate()
    trainer.save_checkpoint(tmp_path / "ckpt")
    serial = _trainer(tmp_path, pipeline=False)
    with pytest.raises(Exception, match="pipeline"):
        serial.load_checkpoint(tmp_path / "ckpt")


def test_a_pipelined_run_follows_the_curriculum_in_every_group(tmp_path):
    """The gate advances the ramp every two episodes; each group's env takes every new level between its steps."""
    from swingrl.rl.curriculum import PromotionGate

    trainer = _trainer(tmp_path, promotion=PromotionGate(window=2, threshold=0.0))
    start = trainer.curriculum.level()
    trainer.collect()
    assert trainer.curriculum.position > 0.0 and trainer.curriculum.level() != start
    assert all(group.env.level == trainer.curriculum.level() for group in trainer.collector.groups)
    later = [lv for group in trainer.collector.groups for lv in group.episode_levels]
    assert any(lv != start for lv in later)  # episodes started after a change play the new level
