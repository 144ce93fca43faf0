"""The trainer's folder as safe as the evaluation's: checkpoints of data with checksums, no code from a checkpoint
folder ever runs, one run per --out, a kill while checkpointing recovered; one γ; agents assembled in one place."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from swingrl import artifacts, cli
from swingrl.agents.methods import assemble
from swingrl.agents.world_model import WorldModelConfig
from swingrl.rl.world_model_network import WorldModel
from swingrl.levels import LEVELS, Level
from swingrl.rl import checkpoint
from swingrl.rl.curriculum import STAGE2, stage_level
from swingrl.rl.train import CHECKPOINT_DIR, OnlineWorldModelConfig, TrainConfig, Trainer, TrainingError, train
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv

SHORT = EnvConfig(episode_steps=40)
SMALL_CLI = ["--num-envs", "2", "--num-steps", "8", "--threads", "1", "--no-progress"]


def _tiny(out, **changes) -> TrainConfig:
    base = TrainConfig(out=out, num_envs=4, num_steps=24, stage_steps=(96, 192), env=SHORT, threads=1, progress=False,
                       validate_every=1, validation_episodes=1, validate_in_background=False,
                       world_model=OnlineWorldModelConfig(batch_episodes=2, updates_per_iteration=1))
    return dataclasses.replace(base, **changes)


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swingrl train: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A run's checkpoints after iterations 1 and 2 (the second inside stage 2, with the world model)."""
    base = tmp_path_factory.mktemp("run")
    cfg = _tiny(base / "run", max_iterations=1)
    train(cfg)
    shutil.copytree(cfg.out / CHECKPOINT_DIR, base / "iteration1")
    train(dataclasses.replace(cfg, resume=True, max_iterations=2))
    shutil.copytree(cfg.out / CHECKPOINT_DIR, base / "iteration2")
    return cfg, base / "iteration1", base / "iteration2"


def _run_with(tmp_path, run, folders: dict) -> TrainConfig:
    """A copy of the run's OUT (its logs) with the checkpoint folders replaced by ``folders`` (name -> source)."""
    cfg, _, _ = run
    out = tmp_path / "copy"
    shutil.copytree(cfg.out, out, ignore=shutil.ignore_patterns(CHECKPOINT_DIR, ".lock"))
    for name, source in folders.items():
        shutil.copytree(source, out / name)
    return dataclasses.replace(cfg, out=out)


def _iterations(policy) -> int:
    return json.loads((policy / "metadata.json").read_text())["iterations"]


# ------------------------------------------------------------------------------------------------- data only
def test_a_checkpoint_is_data_with_a_checksum_per_file(run):
    cfg, _, later = run
    assert sorted(p.name for p in later.iterdir()) == ["artifact.json", "metadata.json", "state.pt", "trainer.pt"]
    index = json.loads((later / "artifact.json").read_text())
    assert index["kind"] == checkpoint.KIND and index["config"]["format"] == 4
    assert {e["file"]: e["sha256"] for e in index["weights"].values()} == {
        f: artifacts.sha256(later / f) for f in ("state.pt", "trainer.pt")}
    state = torch.load(later / "state.pt", weights_only=True)  # plain containers and tensors only
    assert state["collector"]["groups"][0]["agents"]["agents"][0]["estimator"]["weights_version"] >= 0  # stage 2: world-model estimators
    assert checkpoint.config_from_dict(TrainConfig, index["config"]["training"]) == dataclasses.replace(
        cfg, resume=True, max_iterations=2)


def test_configs_and_levels_come_back_from_their_dicts():
    cfg = TrainConfig(method="residual-rl", stage_steps=(10, 20), init_from=Path("x/checkpoint_at_stage2"),
                      env=EnvConfig(control_dt=0.05, end_effector="iiwa14"), max_iterations=3)
    assert checkpoint.config_from_dict(TrainConfig, json.loads(json.dumps(checkpoint.config_to_dict(cfg)))) == cfg
    for level in (LEVELS["L4"], stage_level(STAGE2, 0.3)):
        assert checkpoint.config_from_dict(Level, json.loads(json.dumps(checkpoint.config_to_dict(level)))) == level
    with pytest.raises(ValueError, match="TrainConfig has no field gate"):
        checkpoint.config_from_dict(TrainConfig, {"gate": {}})
    with pytest.raises(TypeError, match="plain data only"):
        checkpoint.to_plain({"level": LEVELS["L0"]})


def test_an_agent_continues_bit_for_bit_from_its_state_with_an_older_world_model_snapshot():
    """A world-model estimator whose episode began before the model's last update keeps that episode's weights:
    its state holds them (the model's own are newer), and an agent loaded from it acts as the original does."""
    torch.manual_seed(0)
    model = WorldModel(WorldModelConfig(hidden_size=16))
    env = HoistEnv("L3", config=SHORT)
    agent = assemble(SHORT, model)
    obs, _ = env.reset(seed=0, options={"episode": 3})
    agent.reset(obs)
    for _ in range(7):
        obs, *_ = env.step(agent.act(obs))
    with torch.no_grad():  # the model trains on: the running episode keeps the weights it began with
        model.head.bias.add_(0.05)
    model.weights_version += 1
    saved = agent.state_dict()
    assert saved["estimator"]["snapshot"] is not None
    buffer = io.BytesIO()
    torch.save(checkpoint.to_plain(saved), buffer)
    buffer.seek(0)
    loaded = assemble(SHORT, model)
    loaded.load_state_dict(checkpoint.from_plain(torch.load(buffer, weights_only=True)))
    for _ in range(12):
        a, b = agent.act(obs), loaded.act(obs)
        assert np.array_equal(a, b)
        obs, *_ = env.step(a)
    fresh = assemble(SHORT, model).state_dict()["estimator"]
    assert fresh["snapshot"] is None and fresh["weights_version"] == 1  # the current weights: a reference only


def test_the_world_model_is_rebuilt_from_an_artifacts_parts_in_one_place():
    model = WorldModel(WorldModelConfig(hidden_size=8))
    stored = json.loads(json.dumps({"config": dataclasses.asdict(model.config),
                                    "normalisation": dataclasses.asdict(model.normalisation)}))
    again = WorldModel.from_parts(stored["config"], stored["normalisation"], model.state_dict())
    assert all(torch.equal(v, again.state_dict()[k]) for k, v in model.state_dict().items())
    assert again.normalisation == model.normalisation and not again.training
    with pytest.raises(ValueError, match="unexpected fields"):
        WorldModel.from_parts({**stored["config"], "layers": 2}, None, model.state_dict())
    with pytest.raises(ValueError, match="do not fit"):
        WorldModel.from_parts({**stored["config"], "hidden_size": 9}, None, model.state_dict())


def test_assemble_gives_every_piece_the_envs_control_period():
    env = EnvConfig(control_dt=0.05)
    agent = assemble(env, WorldModel(WorldModelConfig(hidden_size=8, control_dt=0.05)))
    assert agent.controller.control_dt == 0.05 and agent.residual is None
    with pytest.raises(ValueError, match="control period of 0.1 s, but the env steps every 0.05 s"):
        assemble(env, WorldModel(WorldModelConfig(hidden_size=8)))
    assert type(assemble(env).estimator).__name__ == "HoldLast"


# ------------------------------------------------------------------------------------------------- checksums, no code
def test_a_flipped_bit_in_a_tensor_file_is_refused_in_one_line(tmp_path, run, capsys):
    cfg = _run_with(tmp_path, run, {CHECKPOINT_DIR: run[2]})
    weights = cfg.out / CHECKPOINT_DIR / "trainer.pt"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 1
    weights.write_bytes(bytes(data))
    assert cli.main(["train", "--out", str(cfg.out), *SMALL_CLI, "--resume"]) == 2  # checked before the settings
    assert "trainer.pt does not match the SHA-256 recorded in artifact.json" in _one_line(capsys)


class _Planted:
    """Unpickling this creates the marker file: what a hostile checkpoint folder would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _planted_folders(tmp_path, marker) -> list:
    legacy = tmp_path / "legacy"  # a format-2 layout: a pickle of live objects beside the tensors
    legacy.mkdir()
    (legacy / "state.pkl").write_bytes(pickle.dumps({"format": 2, "config": _Planted(marker)}))
    torch.save({"ppo": _Planted(marker)}, legacy / "trainer.pt")
    indexed = tmp_path / "indexed"  # a well-formed index whose checksums match the hostile files
    checkpoint.write(indexed, {"format": 3, "training": checkpoint.config_to_dict(_tiny(tmp_path))},
                     {"ppo": _Planted(marker)}, {"total_steps": _Planted(marker)}, {})
    return [legacy, indexed]


@pytest.mark.parametrize("how", ["--resume", "--init-from"])
def test_no_code_in_a_checkpoint_folder_runs(tmp_path, capsys, how):
    marker = tmp_path / "marker"
    for k, folder in enumerate(_planted_folders(tmp_path, marker)):
        out = tmp_path / f"out{k}"
        if how == "--resume":
            out.mkdir()
            folder.rename(out / CHECKPOINT_DIR)
            args = ["--resume"]
        else:
            args = ["--init-from", str(folder)]
        assert cli.main(["train", "--out", str(out), *SMALL_CLI, *args]) == 2
        line = _one_line(capsys)
        assert ("older swingrl" in line or "not a readable torch state dict" in line), line
        assert not marker.exists()
    assert pickle.loads(pickle.dumps(_Planted(marker))) == 0 and marker.exists()  # the plant was live


def test_init_from_a_file_or_a_missing_path_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    for path, says in ((tmp_path / "file", "is a file, not a checkpoint folder"),
                       (tmp_path / "nope", "does not exist")):
        assert cli.main(["train", "--out", str(tmp_path / "out"), *SMALL_CLI, "--init-from", str(path)]) == 2
        assert says in _one_line(capsys)


# ------------------------------------------------------------------------------------------------- one run per --out
def test_a_second_run_into_the_same_out_is_refused_while_the_first_holds_it(tmp_path, capsys):
    from swingrl.runfiles import locked

    out = tmp_path / "out"
    out.mkdir()
    with locked(out, "swingrl train"):  # as a running `swingrl train` holds it
        assert cli.main(["train", "--out", str(out), *SMALL_CLI, "--max-iterations", "1"]) == 2
        assert "another `swingrl train` is writing to" in _one_line(capsys)
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # nothing was written: only the holder's lock
    assert not any(out.iterdir())  # and the lock went with its holder


# ------------------------------------------------------------------------------------------------- a kill mid-write
def test_a_kill_between_the_renames_leaves_the_old_and_a_complete_new_checkpoint(tmp_path, monkeypatch):
    folder = tmp_path / "checkpoint"
    config = {"format": 3, "training": {}}
    checkpoint.write(folder, config, {"x": torch.zeros(1)}, {"step": 1}, {})
    rename = type(folder).rename

    def killed_at_the_second(self, target):
        if self.name.endswith(".tmp"):
            raise KeyboardInterrupt  # the kill
        return rename(self, target)

    monkeypatch.setattr(type(folder), "rename", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.write(folder, config, {"x": torch.ones(1)}, {"step": 2}, {})
    monkeypatch.undo()
    assert not folder.exists() and checkpoint.complete(tmp_path / "checkpoint.old")
    assert checkpoint.complete(tmp_path / "checkpoint.tmp") and checkpoint.resumable(folder)
    assert "from checkpoint.tmp" in checkpoint.recover(folder)
    assert checkpoint.read(folder).weights["state"] == {"step": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]


def test_resume_takes_the_newer_complete_checkpoint_a_kill_left(tmp_path, run, capsys):
    _, first, second = run
    cfg = _run_with(tmp_path, run, {"checkpoint.old": first, "checkpoint.tmp": second})
    policy = train(dataclasses.replace(cfg, resume=True, max_iterations=1))  # no iteration runs after either
    assert _iterations(policy) == 2 and "recovered" in capsys.readouterr().err
    assert sorted(p.name for p in cfg.out.glob("checkpoint*")) == ["checkpoint", "checkpoint_at_stage2"]


def test_resume_falls_back_to_the_old_checkpoint_when_the_new_one_is_partial(tmp_path, run):
    _, first, second = run
    cfg = _run_with(tmp_path, run, {"checkpoint.old": first, "checkpoint.tmp": second})
    damaged = cfg.out / "checkpoint.tmp" / "state.pt"
    damaged.write_bytes(damaged.read_bytes()[:100])  # cut short: its checksum no longer matches the index
    policy = train(dataclasses.replace(cfg, resume=True, max_iterations=1))
    assert _iterations(policy) == 1


def test_a_plain_start_never_overwrites_an_unfinished_run(tmp_path, run, capsys):
    _, first, second = run
    cfg = _run_with(tmp_path, run, {"checkpoint.old": first, "checkpoint.tmp": second})
    log = (cfg.out / "validation.jsonl").read_text()
    with pytest.raises(TrainingError, match="already holds a run; pass --resume"):
        train(cfg)  # the surviving checkpoint is recovered, then kept
    assert checkpoint.complete(cfg.out / CHECKPOINT_DIR) and (cfg.out / "validation.jsonl").read_text() == log
    only_partial = _run_with(tmp_path / "partial", run, {"checkpoint.tmp": second})
    shutil.rmtree(only_partial.out / "checkpoint_at_stage2")
    (only_partial.out / "checkpoint.tmp" / "artifact.json").unlink()  # killed while writing its first checkpoint
    with pytest.raises(TrainingError, match="holds checkpoint.tmp, validation.jsonl, tensorboard of a run with no"):
        train(only_partial)
    with pytest.raises(TrainingError, match=r"no checkpoint to resume in .* \(checkpoint.tmp: incomplete\)"):
        train(dataclasses.replace(only_partial, resume=True))


# ------------------------------------------------------------------------------------------------- settings
def test_one_gamma(tmp_path, capsys):
    with pytest.raises(TrainingError, match="--ppo.gamma 0.995 differs from --env.reward.discount 0.99"):
        Trainer(_tiny(tmp_path, ppo=dataclasses.replace(TrainConfig().ppo, gamma=0.995)))
    assert cli.main(["train", "--out", str(tmp_path / "out"), *SMALL_CLI, "--ppo.gamma", "0.995"]) == 2
    assert "differs from --env.reward.discount" in _one_line(capsys)
    assert not (tmp_path / "out").exists()
    both = _tiny(tmp_path, ppo=dataclasses.replace(TrainConfig().ppo, gamma=0.995),
                 env=dataclasses.replace(SHORT, reward=dataclasses.replace(SHORT.reward, discount=0.995)))
    assert Trainer(both).cfg.env.reward.discount == 0.995
    low = dataclasses.replace(both, ppo=dataclasses.replace(both.ppo, gamma=0.98),
                              env=dataclasses.replace(SHORT, reward=dataclasses.replace(SHORT.reward, discount=0.98)))
    with pytest.raises(TrainingError, match="waiting would pay"):  # (1 − 0.98)·1 > the 0.015 time cost
        Trainer(low)


@pytest.mark.parametrize("count", ["-1", "0"])
def test_max_iterations_below_one_is_refused(tmp_path, capsys, count):
    assert cli.main(["train", "--out", str(tmp_path / "out"), *SMALL_CLI, "--max-iterations", count]) == 2
    assert f"--max-iterations must be >= 1 (or None: the whole schedule), got {count}" in _one_line(capsys)


# ------------------------------------------------------------------------------------------------- validation worker
def test_a_worker_whose_trainer_is_gone_ends_without_a_traceback(tmp_path):
    """The worker finishes the snapshot it is playing after the trainer has gone (Ctrl-C, a failed run): its
    answer meets a closed pipe, and it ends quietly instead of printing a BrokenPipeError into the log."""
    from swingrl.rl.validation import Snapshot

    snapshot = Snapshot.of(Trainer(_tiny(tmp_path)), world_model=False)
    read_end, write_end = os.pipe()
    worker = subprocess.Popen([sys.executable, "-m", "swingrl.rl.validation", str(write_end)], stdin=subprocess.PIPE,
                              stderr=subprocess.PIPE, pass_fds=(write_end,))
    os.close(write_end)
    os.close(read_end)  # the trainer is gone before the answer
    _, err = worker.communicate(pickle.dumps(snapshot), timeout=120)
    assert worker.returncode == 0 and b"Traceback" not in err, err.decode()


def test_a_snapshot_survives_a_checkpoint_as_data(tmp_path):
    from swingrl.rl.validation import Snapshot

    trainer = Trainer(_tiny(tmp_path))
    snapshot = Snapshot.of(trainer, world_model=True)
    buffer = io.BytesIO()
    torch.save(checkpoint.to_plain(snapshot.state_dict()), buffer)
    buffer.seek(0)
    again = Snapshot.from_state_dict(checkpoint.from_plain(torch.load(buffer, weights_only=True)))
    assert again.env == snapshot.env and again.world_model["config"] == snapshot.world_model["config"]
    assert all(np.array_equal(v, again.actor[k]) for k, v in snapshot.actor.items())


# ------------------------------------------------------------------------------------------------- eval records
def test_adopted_records_carry_the_robot_in_their_digest_as_the_evaluation_requires(tmp_path):
    from swingrl.eval.evaluate import EvalConfig, _episode_sets, _stored, adopt_records
    from swingrl.eval.metrics import RECORDS_FILE, EpisodeRecord, load_records
    from swingrl.levels import level_digest

    cfg = EvalConfig(methods=("pid",), levels=("L0",), episodes=2, out=tmp_path / "out", robot="iiwa14")
    level = _episode_sets(cfg)[0].level
    source = tmp_path / "source"
    source.mkdir()
    lines = [EpisodeRecord("pid", "L0", episode, cfg.seed, True, True, None, 50, 0.1, 0.2, 5.0,
                           level_digest(level, robot)).to_json() for episode, robot in ((0, "gantry"), (1, "iiwa14"))]
    (source / RECORDS_FILE).write_text("".join(json.dumps(line) + "\n" for line in lines))
    assert adopt_records(cfg, [source]) == 1  # the arm's record only
    stored = _stored(cfg.out / RECORDS_FILE, load_records, _episode_sets(cfg), "iiwa14")  # evaluate() accepts them
    assert [r.episode for r in stored.values()] == [1]
