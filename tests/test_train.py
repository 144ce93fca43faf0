"""The residual PPO trainer: batched agent, curriculum, an end-to-end smoke run, exact resume."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from swingrl.agents.base import Agent
from swingrl.agents.estimators import HoldLast
from swingrl.agents.prior import AntiSwingPrior, apply_gate
from swingrl.agents.prior import GateConfig as PriorGate
from swingrl.agents.residual import PolicyConfig, ResidualPolicy, validate_residual_bound
from swingrl.rl.actor import ResidualActor, numpy_actor
from swingrl.rl.batched_agent import BatchedAgent
from swingrl.rl.curriculum import STAGE1, STAGE2, Curriculum, PromotionGate, stage_level
from swingrl.rl.train import OnlineWorldModelConfig, TrainConfig, Trainer, TrainingError, stage_start_dir, train
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.vector import HoistVectorEnv

SHORT = EnvConfig(episode_steps=40)  # short episodes: timeouts (truncation) and many finished episodes


def _tiny(tmp_path, **changes) -> TrainConfig:
    base = TrainConfig(out=tmp_path / "run", num_envs=4, num_steps=24, stage_steps=(96, 192), env=SHORT,
                       threads=1, progress=False, validate_every=2, validation_episodes=1,
                       validate_in_background=False,
                       world_model=OnlineWorldModelConfig(batch_episodes=2, updates_per_iteration=1))
    return dataclasses.replace(base, **changes)


def test_batched_agent_without_residual_matches_sequential_agents_bit_for_bit():
    n, steps = 3, 60
    venv = HoistVectorEnv("L3", n, config=SHORT)
    obs, _ = venv.reset(seed=5, options={"episodes": [10, 11, 12]})
    batched = BatchedAgent(lambda: Agent(HoldLast(), AntiSwingPrior()), n, window=8)
    batched.restart(np.arange(n), obs)
    played, actions = [list() for _ in range(n)], []
    for _ in range(steps):  # crosses the 40-step timeout: same-step autoreset
        batched.prepare(obs)
        a = batched.finish(None)
        actions.append(a)
        episodes = venv.episodes.copy()
        obs, _, term, trunc, _ = venv.step(a)
        for i in range(n):
            played[i].append((episodes[i], a[i]))
        if np.any(term | trunc):
            batched.restart(np.flatnonzero(term | trunc), obs)
    env = HoistEnv("L3", config=SHORT)
    for i in range(n):  # replay each simulation's episodes with its own sequential agent
        k = 0
        while k < steps:
            episode = played[i][k][0]
            o, _ = env.reset(seed=5, options={"episode": int(episode)})
            agent = Agent(HoldLast(), AntiSwingPrior())
            agent.reset(o)
            done = False
            while not done and k < steps:
                a = agent.act(o)
                assert np.array_equal(a, played[i][k][1])
                o, _, term, trunc, _ = env.step(a)
                done, k = term or trunc, k + 1


def test_batched_policy_equals_the_deployed_per_simulation_policy():
    torch.manual_seed(0)
    actor = ResidualActor(PolicyConfig())
    with torch.no_grad():  # a non-trivial actor, not the near-zero initial one
        actor.mean_head.weight.normal_(0, 0.5)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(12, 3, 25)) * 0.1
    batched = BatchedAgent(lambda: Agent(HoldLast(), AntiSwingPrior()), 3, window=8)
    singles = [ResidualPolicy(numpy_actor(actor)) for _ in range(3)]
    for s in singles:
        s.reset()
    batched.window.restart([0, 1, 2])
    for t in range(12):
        windows = batched.window.push(obs[t])
        together = actor.deterministic(torch.from_numpy(windows)).numpy()
        one_by_one = np.stack([singles[i].act(obs[t, i]).velocity for i in range(3)])
        np.testing.assert_allclose(together, one_by_one, rtol=0, atol=1e-6)


def test_the_vertical_residual_modulates_the_descent_but_never_reverses_it():
    gate, cfg = PriorGate(), PolicyConfig()
    validate_residual_bound(cfg, gate.descent_speed)
    with pytest.raises(ValueError, match="could reverse the descent"):
        validate_residual_bound(PolicyConfig(residual_bound=(0.1, 0.1, 0.05)), gate.descent_speed)
    actor = ResidualActor(cfg)
    with torch.no_grad():
        actor.mean_head.bias.fill_(50.0)  # saturated residual: +bound on every axis
    a_res = actor.deterministic(torch.zeros(1, cfg.window, 25))[0].double().numpy()
    assert np.all(np.abs(a_res) <= np.array(cfg.residual_bound) + 1e-7) and a_res[2] > 0.0
    state = np.zeros(15)
    state[4] = 0.15  # far above the pins: the gate lets the full descent through
    u_base = np.array([0.0, 0.0, -gate.descent_speed])
    z = apply_gate(gate, u_base + a_res, state, prev_action=np.array([0.0, 0.0, -0.04]))[2]
    assert -gate.descent_speed < z < 0.0  # slower, still down
    state[4] = gate.pin_top_height + 0.5 * gate.hover_height  # hovering above the pins, unaligned
    state[6] = 0.02
    z = apply_gate(gate, u_base - a_res, state, prev_action=np.zeros(3))[2]
    assert z == 0.0  # no residual bypasses the descent gate


def test_stage_rows_give_the_schedule_table_at_their_ramp_ends():
    start, end = stage_level(STAGE1, 0.0), stage_level(STAGE1, 1.0)
    assert start.cable_length == (0.5, 0.5) and start.payload_mass == (6.15, 6.15)
    assert start.wind_speed == (0.0, 0.5) and start.start_offset == (0.0, 0.010)
    assert end.cable_length == (0.4, 0.6) and end.payload_mass == (5.5, 7.0) and end.wind_speed == (0.0, 10.0)
    assert end.start_offset[1] == pytest.approx(0.12) and end.channel.loss_rate == (0.0, 0.0)
    assert end.channel.delays == (0,)
    s2a, s2b = stage_level(STAGE2, 0.0), stage_level(STAGE2, 1.0)
    assert s2a.channel.delays == (0,) and s2a.channel.loss_rate == (0.0, 0.0) and s2a.wind_speed == (4.0, 8.0)
    assert s2b.channel.delays == (0, 1, 2) and s2b.channel.loss_rate == (0.5, 0.5)
    assert STAGE1.steps == 1_200_000 and STAGE2.steps == 800_000
    assert not STAGE1.world_model and STAGE2.world_model and STAGE2.asymmetric_critic


def test_the_gate_advances_only_on_enough_recent_successes_and_logs_each_advance():
    cur = Curriculum((STAGE1, STAGE2), PromotionGate(window=4, threshold=0.75, increments=4))
    for ok in (True, True, False, True):  # 3/4 = 0.75 passes on the 4th episode
        advanced = cur.record_episode(ok, total_steps=10)
    assert advanced and cur.position == 0.25 and cur.history[-1]["event"] == "advance"
    for ok in (True, False, False, True, True):  # the window restarts after an advance; 2/4 then 2/4 fail
        assert not cur.record_episode(ok, total_steps=20)
    assert cur.position == 0.25 and len(cur.history) == 1
    assert cur.add_steps(STAGE1.steps, total_steps=30) and cur.stage is STAGE2 and cur.position == 0.0


def test_a_smoke_run_switches_stage_trains_the_world_model_online_and_writes_a_policy(tmp_path):
    cfg = _tiny(tmp_path)
    trainer = Trainer(cfg)
    version = trainer.world_model.weights_version
    wm_losses, stages = [], set()
    while not trainer.curriculum.finished:
        stats = trainer.iterate()
        stages.add(trainer.curriculum.stage.name)
        if "wm_loss" in stats:
            wm_losses.append(stats["wm_loss"])
    assert stages == {"stage2"} or "stage2" in stages
    assert trainer.total_steps == 96 + 192 and wm_losses and trainer.world_model.weights_version > version
    assert trainer.curriculum.history[0]["event"] == "stage end"
    assert np.all(np.isfinite(trainer.buffer.next_values.numpy()))
    assert trainer.buffer.truncated.any()  # 40-step episodes time out inside a rollout


def test_resume_after_a_kill_gives_the_run_an_uninterrupted_one_gives(tmp_path):
    """A run killed after an iteration it had not checkpointed yet resumes from its last checkpoint, replays that
    iteration, and ends with the uninterrupted run's weights and the same validation log, without duplicate rows.
    The killed run validates in the background worker, the straight one in its own process: same rows."""
    straight = _tiny(tmp_path, out=tmp_path / "straight", validate_every=1)
    train(straight)  # 3 iterations: 1 in stage 1, 2 in stage 2
    killed = _tiny(tmp_path, out=tmp_path / "killed", validate_every=1, max_iterations=1, validate_in_background=True)
    train(killed)
    shutil.copytree(killed.out / "checkpoint", tmp_path / "after_iteration_1")
    train(dataclasses.replace(killed, resume=True, max_iterations=2))  # iteration 2 logs and checkpoints …
    shutil.rmtree(killed.out / "checkpoint")  # … and the kill -9 came just before that checkpoint was written
    shutil.copytree(tmp_path / "after_iteration_1", killed.out / "checkpoint")
    train(dataclasses.replace(killed, resume=True, max_iterations=None))
    a = torch.load(straight.out / "checkpoint" / "trainer.pt", weights_only=True)
    b = torch.load(killed.out / "checkpoint" / "trainer.pt", weights_only=True)
    for part in ("actor", "critic"):
        for name, value in a["ppo"][part].items():
            assert torch.equal(value, b["ppo"][part][name]), f"{part}.{name} differs after resume"
    for name, value in a["world_model"].items():
        assert torch.equal(value, b["world_model"][name])
    rows = [json.loads(line) for line in (killed.out / "validation.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert rows == [json.loads(line) for line in (straight.out / "validation.jsonl").read_text().splitlines()]


def test_a_validation_still_out_at_a_checkpoint_is_done_again_after_a_kill(tmp_path, monkeypatch):
    """A checkpoint does not wait for the background validation: it keeps the snapshots still out, and a resume
    submits again those whose rows the log lacks, so no row is lost or repeated."""
    from swingrl.rl import validation

    straight = _tiny(tmp_path, out=tmp_path / "straight", validate_every=1)
    train(straight)
    killed = _tiny(tmp_path, out=tmp_path / "killed", validate_every=1, max_iterations=2)
    finished = validation.Validator.finished
    monkeypatch.setattr(validation.Validator, "finished", lambda self, wait=False: finished(self, wait=True) if wait else [])
    train(killed)  # no row came back before its checkpoints: they hold both validations as outstanding
    monkeypatch.undo()
    (killed.out / "validation.jsonl").write_text("")  # the kill -9 came before the rows were written
    train(dataclasses.replace(killed, resume=True, max_iterations=None))
    rows = (killed.out / "validation.jsonl").read_text()
    assert [json.loads(r)["iteration"] for r in rows.splitlines()] == [1, 2, 3]
    assert rows == (straight.out / "validation.jsonl").read_text()


def test_the_background_validator_reports_a_failing_validation_and_a_dead_worker(tmp_path):
    from swingrl.rl.validation import Snapshot, ValidationError, Validator

    snapshot = Snapshot.of(Trainer(_tiny(tmp_path)), world_model=False)
    validator = Validator(background=True)
    try:
        validator.submit(snapshot)
        validator.submit(dataclasses.replace(snapshot, level="L9"))  # raises in the worker
        with pytest.raises(ValidationError, match="validation failed in the worker: ValueError: unknown level 'L9'"):
            validator.finished(wait=True)
        assert validator.rows[0]["episodes"] == 1  # the good row came back before the failure was raised
        validator.worker.kill()
        with pytest.raises(ValidationError, match="worker process died"):
            validator.submit(snapshot)
            validator.finished(wait=True)
    finally:
        validator.close()


def test_training_refuses_to_overwrite_a_run_and_a_mismatched_resume(tmp_path):
    cfg = _tiny(tmp_path, max_iterations=1)
    train(cfg)
    with pytest.raises(TrainingError, match="already holds a run"):
        train(cfg)
    with pytest.raises(TrainingError, match="num-envs"):
        train(dataclasses.replace(cfg, resume=True, num_envs=2))
    with pytest.raises(TrainingError, match="ppo"):  # a resumed run keeps its optimiser: no new learning rate
        train(dataclasses.replace(cfg, resume=True, ppo=dataclasses.replace(cfg.ppo, learning_rate=1e-3)))
    from swingrl import artifacts

    index_file, state_file = cfg.out / "checkpoint" / "artifact.json", cfg.out / "checkpoint" / "state.pt"
    index = json.loads(index_file.read_text())
    index_file.write_text(json.dumps({**index, "config": {**index["config"], "format": 99}}))
    with pytest.raises(TrainingError, match="format 99"):
        train(dataclasses.replace(cfg, resume=True))
    state = torch.load(state_file, weights_only=True)
    torch.save({k: v for k, v in state.items() if k != "curriculum"}, state_file)  # as another writer would, …
    index["weights"]["state"]["sha256"] = artifacts.sha256(state_file)  # … with its index naming its checksum
    index_file.write_text(json.dumps(index))
    with pytest.raises(TrainingError, match="incomplete .missing curriculum"):
        train(dataclasses.replace(cfg, resume=True))
    state_file.write_bytes(b"garbage")
    with pytest.raises(TrainingError, match="damaged"):
        train(dataclasses.replace(cfg, resume=True))
    shutil.rmtree(cfg.out / "checkpoint")
    with pytest.raises(TrainingError, match="no checkpoint"):
        train(dataclasses.replace(cfg, resume=True))


def test_residual_rl_starts_stage_2_from_the_shared_stage_1_checkpoint(tmp_path):
    source = _tiny(tmp_path, out=tmp_path / "swingrl", max_iterations=1)  # stage 1 is one iteration: ends there
    train(source)
    kept = source.out / stage_start_dir("stage2")  # written by the run itself when stage 2 began
    stage1 = torch.load(kept / "trainer.pt", weights_only=True)["ppo"]["actor"]
    fork = _tiny(tmp_path, out=tmp_path / "residual", method="residual-rl", init_from=kept,
                 max_iterations=1)
    trainer = Trainer(fork)
    info = trainer.start_from_stage_checkpoint(fork.init_from)
    assert info["method"] == "swingrl" and info["steps"] == 96 and trainer.curriculum.stage.name == "stage2"
    assert all(torch.equal(v, trainer.actor.state_dict()[k]) for k, v in stage1.items())
    assert trainer.world_model is None and type(trainer.collector.groups[0].agents.agents[0].estimator).__name__ == "HoldLast"
    policy = train(dataclasses.replace(fork, max_iterations=2))
    metadata = json.loads((policy / "metadata.json").read_text())
    assert metadata["init_from"]["method"] == "swingrl" and metadata["steps"] == 96 + 96
    with pytest.raises(TrainingError, match="not written at the start of a later stage"):
        Trainer(fork).start_from_stage_checkpoint(fork.out / "checkpoint")  # taken inside stage 2
    with pytest.raises(TrainingError, match="--resume continues this run"):
        train(dataclasses.replace(fork, resume=True))
    with pytest.raises(TrainingError, match="--seed 5 differs"):  # the checkpoint's RNG streams are seed 0's
        Trainer(dataclasses.replace(fork, seed=5)).start_from_stage_checkpoint(kept)


def test_bad_settings_fail_before_any_training(tmp_path):
    with pytest.raises(TrainingError, match="--validation-level: unknown level 'L7'"):
        Trainer(_tiny(tmp_path, validation_level="L7"))
    with pytest.raises(TrainingError, match="update-threads"):
        Trainer(_tiny(tmp_path, update_threads=0))
    with pytest.raises(TrainingError, match="num-minibatches must be in"):
        Trainer(_tiny(tmp_path, ppo=dataclasses.replace(TrainConfig().ppo, num_minibatches=10_000)))


def test_a_trained_policy_artifact_plays_as_the_learned_methods(tmp_path):
    from swingrl.agents.methods import make_agent
    from swingrl.rollout import play

    policy = train(_tiny(tmp_path, max_iterations=2))  # into stage 2: the artifact holds the world model too
    metadata = json.loads((policy / "metadata.json").read_text())
    assert metadata["steps"] == 192 and metadata["final_stage"] == "stage2" and metadata["git_commit"]
    assert {"versions", "command", "gate_history"} <= set(metadata)
    log = (tmp_path / "run" / "validation.jsonl").read_text()
    assert log and (policy / "validation.jsonl").read_text() == log  # the artifact carries its validation log
    env = HoistEnv("L3", config=SHORT)
    logs = {m: play(env, make_agent(m, "L3", policy, SHORT), 7, 0) for m in ("swingrl", "swingrl-no-wm")}
    for log in logs.values():
        assert log.length > 0 and all(np.all(np.abs(s.residual.velocity) <= np.array([0.1, 0.1, 0.03])) for s in log.agent_steps)
    assert type(make_agent("swingrl", "L3", policy, SHORT).estimator).__name__ == "WorldModelEstimator"
    # w/o residual: the prior alone on the policy's own world model, step for step the same as prior + that model.
    from swingrl.agents.base import Agent
    from swingrl.agents.prior import AntiSwingPrior
    from swingrl.agents.residual import load_policy
    from swingrl.agents.world_model import WorldModelEstimator

    no_residual = make_agent("swingrl-no-residual", "L3", policy, SHORT)
    assert no_residual.residual is None
    own_model = WorldModelEstimator(load_policy(policy)[1], control_dt=SHORT.control_dt)
    a, b = play(env, no_residual, 7, 0), play(env, Agent(own_model, AntiSwingPrior(env=SHORT)), 7, 0)
    assert a.length == b.length
    assert all(np.array_equal(x.action, y.action) for x, y in zip(a.agent_steps, b.agent_steps))
    residual_only = train(_tiny(tmp_path, out=tmp_path / "hl", method="residual-rl", max_iterations=1))
    # A row's name says how its policy was trained: a policy loads only as the methods its training makes it.
    for wrong in ("swingrl", "swingrl-no-wm", "swingrl-no-residual", "swingrl-no-curriculum"):
        with pytest.raises(ValueError, match=f"trained as residual-rl, not {wrong}; evaluate it with --methods "
                                             "residual-rl"):
            make_agent(wrong, "L3", residual_only, SHORT)
    with pytest.raises(ValueError, match="trained as swingrl / swingrl-no-wm / swingrl-no-residual, not "
                                         "swingrl-no-curriculum"):
        make_agent("swingrl-no-curriculum", "L3", policy, SHORT)
    flat = train(_tiny(tmp_path, out=tmp_path / "flat", curriculum=False, max_iterations=1))
    assert play(env, make_agent("swingrl-no-curriculum", "L3", flat, SHORT), 7, 0).length > 0
    with pytest.raises(ValueError, match="trained as swingrl-no-curriculum, not swingrl"):
        make_agent("swingrl", "L3", flat, SHORT)
    scales = json.loads((policy / "normalisation.json").read_text())
    assert scales["world_model"]["steps_scale"] == 10.0  # the online world model's scales travel with it
    (policy / "normalisation.json").write_text(json.dumps({**scales, "observation_scale": [1.0] * 25}))
    with pytest.raises(ValueError, match="other actor observation scales"):
        make_agent("swingrl", "L3", policy, SHORT)
    (policy / "actor.pt").write_bytes(b"damaged")
    with pytest.raises(ValueError, match="SHA-256|damaged|does not match"):
        make_agent("swingrl", "L3", policy, SHORT)
