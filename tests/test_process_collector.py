"""The collector in worker processes (``--workers``): the workers collect side by side, their shares fill the whole
buffer, their finished episodes reach the run in the in-process order, a ramp advance reaches their next rollout,
and a worker that fails or dies is one error, never a hang."""

from __future__ import annotations

import dataclasses
import os
import signal

import pytest
import torch

from swingrl.rl.curriculum import PromotionGate
from swingrl.rl.process_collector import CollectorError
from swingrl.rl.train import TrainConfig, Trainer
from swingrl.sim.core import EnvConfig


def _trainer_config(tmp_path, **changes) -> TrainConfig:
    cfg = TrainConfig(method="swingrl", out=tmp_path / "run", num_envs=4, num_steps=12, stage_steps=(400, 400),
                      env=EnvConfig(episode_steps=5), threads=1, progress=False, validate_every=0,
                      validation_episodes=1, validate_in_background=False, workers=2)
    return dataclasses.replace(cfg, **changes)


def _trainer(tmp_path, **changes) -> Trainer:
    return Trainer(_trainer_config(tmp_path, **changes))


def test_the_workers_collect_side_by_side_and_fill_every_column(tmp_path):
    trainer = _trainer(tmp_path)
    try:
        trainer.collect()
        (a0, a1), (b0, b1) = trainer.collector.last_walls
        assert max(a0, b0) < min(a1, b1), "the two workers' rollouts did not overlap in time"
        buffer = trainer.buffer
        assert buffer.full and trainer.total_steps == 4 * 12
        for column in range(4):  # every simulation's share arrived, windows and critic inputs alike
            assert buffer.actor_obs[:, column].abs().sum() > 0 and buffer.critic_obs[:, column].abs().sum() > 0
        ended = buffer.terminated | buffer.truncated
        assert int(ended.sum()) == len(trainer.collector.recent) > 0  # every finished episode was recorded
        assert torch.all(buffer.next_values[buffer.truncated] != 0)  # a timeout bootstraps from its final value
    finally:
        trainer.close()


def test_finished_episodes_reach_the_curriculum_in_order_and_a_ramp_advance_the_next_rollout(tmp_path):
    """With a gate that advances on every episode, the advances are logged at the step counts of the in-process
    collector (base + t·N, in order); the episodes a worker starts in the next rollout take the new level."""
    trainer = _trainer(tmp_path, promotion=PromotionGate(window=1, threshold=0.0, increments=100))
    try:
        trainer.collect()
        steps = [h["step"] for h in trainer.curriculum.history]
        assert steps and steps == sorted(steps) and all(s % 4 == 0 and 0 <= s < 48 for s in steps)
        position = trainer.curriculum.position
        level = trainer.curriculum.level().name
        assert position > 0
        trainer.collect()
        workers = trainer.collector.state_dict()["workers"]
        levels = [lv["name"] for w in workers for g in w["collector"]["groups"] for lv in g["episode_levels"]]
        assert level in levels  # episodes begun in the second rollout run the level the first one advanced to
    finally:
        trainer.close()


def test_a_worker_that_dies_or_fails_is_one_error_not_a_hang(tmp_path):
    trainer = _trainer(tmp_path)
    try:
        with pytest.raises(CollectorError, match="failed: AttributeError") as failed:
            trainer.collector._all("no_such_call")
        assert "Traceback" in failed.value.detail
        os.kill(trainer.collector._workers[1].process.pid, signal.SIGKILL)
        with pytest.raises(CollectorError, match="collector worker 1 exited"):
            trainer.collect()
    finally:
        trainer.close()


def test_swingrl_train_says_a_worker_s_failure_in_one_line(tmp_path, monkeypatch, capsys):
    from swingrl.rl import process_collector, train

    def failing(self, buffer, num_steps):
        raise CollectorError("collector worker 1 failed: ValueError: bad", "Traceback (most recent call last): …")

    monkeypatch.setattr(process_collector.ProcessCollector, "collect", failing)
    cfg = dataclasses.replace(_trainer_config(tmp_path), max_iterations=1)
    assert train.main(cfg) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "collector worker 1 failed: ValueError: bad" in err and "--resume" in err
    assert (cfg.out / train.COLLECTOR_ERROR_FILE).read_text().startswith("Traceback")
