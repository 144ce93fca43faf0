"""The collector in worker processes (``--workers``): the workers collect side by side, their shares fill the whole
buffer, their finished episodes reach the run in the in-process order, a ramp advance reaches their next rollout,
and a worker that fails or dies is one error, never a hang."""

from __future__ import annotations

import dataclasses
import os
import signal
from pathlib import Path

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


@pytest.mark.slow
@pytest.mark.parametrize("after", ["while the workers import", "while they collect"])
def test_ctrl_c_of_swingrl_train_stops_the_workers_without_a_traceback(tmp_path, after):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it: the workers ignore it from their start,
    the main process says one line and exits 130, and no worker outlives it."""
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    # Python leaves SIGINT ignored when it starts ignored (as under a shell's `&`): the handler a terminal gives
    wrapper = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
               "sys.argv = ['swingrl', *sys.argv[1:]]; runpy.run_module('swingrl.cli', run_name='__main__')")
    command = [sys.executable, "-c", wrapper, "train", "--method", "swingrl", "--workers", "2", "--num-envs", "4",
               "--num-steps", "8", "--validate-every", "0", "--no-progress", "--out", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # until the workers exist, or until the run is under way
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        if len(children) >= 3 and (after == "while the workers import" or (out / "tensorboard").exists()):
            break  # both workers and multiprocessing's resource tracker
        time.sleep(0.05)
    time.sleep(0.5 if after == "while the workers import" else 3.0)  # the workers import for seconds
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "swingrl train: interrupted" in err
    deadline = time.time() + 15
    while any(Path(f"/proc/{c}").exists() for c in children) and time.time() < deadline:
        time.sleep(0.1)
    assert not [c for c in children if Path(f"/proc/{c}").exists()], "a worker outlived the run"
