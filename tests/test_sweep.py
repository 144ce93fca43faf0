"""`swingrl sweep`: one training run per seed, resumable, each publishing its final artifact for reproduce."""

from __future__ import annotations

import json

import pytest
import tyro

from swingrl.rl.sweep import SweepConfig, run_config, sweep
from swingrl.rl.train import OnlineWorldModelConfig, TrainConfig
from swingrl.sim.core import EnvConfig

TINY = TrainConfig(method="residual-rl", num_envs=2, num_steps=8, stage_steps=(16, 16),
                   env=EnvConfig(episode_steps=20), threads=1, progress=False, validate_every=0,
                   world_model=OnlineWorldModelConfig(batch_episodes=2, updates_per_iteration=1))


def test_each_seed_trains_and_publishes_its_artifact_and_a_rerun_skips_finished_runs(tmp_path):
    cfg = SweepConfig(seeds=(3, 4), out=tmp_path / "runs", train=TINY, publish=tmp_path / "seeds")
    published = sweep(cfg)
    assert published == {3: tmp_path / "seeds" / "residual_rl_s3", 4: tmp_path / "seeds" / "residual_rl_s4"}
    weights = {}
    for seed, folder in published.items():
        assert json.loads((folder / "metadata.json").read_text())["seed"] == seed
        assert not (folder / "checkpoint").exists()  # only the final artifact is published
        weights[seed] = (folder / "actor.pt").read_bytes()
        assert weights[seed] == (tmp_path / "runs" / f"residual-rl_s{seed}" / "policy" / "actor.pt").read_bytes()
    assert weights[3] != weights[4]  # the seed reached the run
    mtime = (tmp_path / "runs" / "residual-rl_s3" / "policy" / "actor.pt").stat().st_mtime_ns
    sweep(cfg)
    assert (tmp_path / "runs" / "residual-rl_s3" / "policy" / "actor.pt").stat().st_mtime_ns == mtime


def test_run_configs_resume_and_fill_in_the_seed(tmp_path):
    cfg = SweepConfig(seeds=(1,), out=tmp_path, train=TINY, init_from="runs/swingrl_s{seed}/checkpoint_at_stage2")
    run = run_config(cfg, 1)
    assert (run.seed, run.out, run.resume, str(run.init_from)) == (
        1, tmp_path / "residual-rl_s1", False, "runs/swingrl_s1/checkpoint_at_stage2")
    (tmp_path / "residual-rl_s1" / "checkpoint").mkdir(parents=True)
    assert run_config(cfg, 1).resume and run_config(cfg, 1).init_from is None


def test_cli_and_bad_input():
    cfg = tyro.cli(SweepConfig, args=["--seeds", "0", "1", "--train.method", "residual-rl", "--backend", "ray"])
    assert cfg.seeds == (0, 1) and cfg.train.method == "residual-rl" and cfg.backend == "ray"
    with pytest.raises(ValueError, match="no seeds"):
        sweep(SweepConfig(seeds=()))


def test_the_published_artifact_carries_the_runs_validation_log(tmp_path):
    import dataclasses

    validated = dataclasses.replace(TINY, validate_every=1, validation_episodes=1)
    published = sweep(SweepConfig(seeds=(3,), out=tmp_path / "runs", train=validated, publish=tmp_path / "seeds"))
    log = (published[3] / "validation.jsonl").read_text()
    assert log == (tmp_path / "runs" / "residual-rl_s3" / "validation.jsonl").read_text() and log.count("\n") == 2


def test_a_run_stopped_early_is_resumed_not_skipped(tmp_path):
    """--max-iterations writes a policy with finished: false; the next sweep without it trains on from the
    checkpoint to the end of the schedule instead of publishing the unfinished artifact."""
    import dataclasses

    capped = SweepConfig(seeds=(3,), out=tmp_path / "runs", train=dataclasses.replace(TINY, max_iterations=1))
    sweep(capped)
    metadata = tmp_path / "runs" / "residual-rl_s3" / "policy" / "metadata.json"
    assert json.loads(metadata.read_text())["finished"] is False
    sweep(dataclasses.replace(capped, train=TINY))
    assert json.loads(metadata.read_text())["finished"] is True
