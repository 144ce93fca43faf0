"""What the trainer must do, checked against the rule rather than against another run: the PPO surrogate with its
advantage normalisation and clip, the timeout bootstrap, the curriculum's strict-success gate and the episodes
validation plays."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from swingrl.agents.residual import PolicyConfig
from swingrl.rl.actor import ResidualActor
from swingrl.episodes import BENCHMARK, VALIDATION
from swingrl.rl import policy as P
from swingrl.rl import validation
from swingrl.rl.policy import CRITIC_DIM, Critic, critic_observation
from swingrl.rl.ppo import PPO, PPOConfig
from swingrl.rl.storage import RolloutBuffer
from swingrl.rl.train import TrainConfig, Trainer
from swingrl.rl.validation import Snapshot, validate
from swingrl.sim.core import EnvConfig

torch.set_num_threads(1)


# --- PPO: advantage normalisation and the clip --------------------------------------------------------------
def _buffer(actor: ResidualActor, critic: Critic) -> RolloutBuffer:
    """One-step episodes whose behaviour log-probabilities are off the actor's by ±0.6: ratios of 0.55–1.8 at the
    very first minibatch, so the clip binds there; rewards of mean 2, so normalising the advantages matters."""
    gen = torch.Generator().manual_seed(3)
    steps, envs, window = 4, 8, actor.cfg.window
    buf = RolloutBuffer(steps, envs, window)
    done = torch.ones(envs, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(steps):
            obs = torch.randn(envs, window, 25, generator=gen)
            critic_obs = torch.randn(envs, CRITIC_DIM, generator=gen)
            mean, log_std = actor(obs)
            raw = P.sample(mean, log_std, gen)
            offset = 1.2 * torch.rand(envs, generator=gen) - 0.6
            buf.insert(obs, critic_obs, raw, P.log_prob(raw, mean, log_std, actor.bound) - offset, critic(critic_obs),
                       2.0 + torch.randn(envs, generator=gen), done, ~done)
    buf.set_next_values(torch.zeros(envs), torch.zeros(steps, envs))
    return buf


def _update(normalise: bool, clip: float) -> tuple[dict, torch.Tensor, list[torch.Tensor]]:
    """One minibatch step of PPO on the fixed buffer: (stats, the surrogate computed by hand, parameters after)."""
    gen = torch.Generator().manual_seed(0)
    actor, critic = ResidualActor(PolicyConfig(), generator=gen), Critic(PolicyConfig(), generator=gen)
    with torch.no_grad():  # a non-trivial actor, not the near-zero initial one
        actor.mean_head.weight.normal_(0, 0.5, generator=gen)
    buf = _buffer(actor, critic)
    cfg = PPOConfig(num_epochs=1, num_minibatches=1, target_kl=None, value_clip=None, normalise_advantages=normalise,
                    clip=clip)
    with torch.no_grad():
        mean, log_std = actor(buf.actor_obs.flatten(0, 1))
        ratio = (P.log_prob(buf.raw_actions.flatten(0, 1), mean, log_std, actor.bound) - buf.log_probs.flatten()).exp()
    ppo = PPO(actor, critic, cfg)
    stats = ppo.update(buf, torch.Generator().manual_seed(1))
    advantages = buf.advantages.flatten()  # r − V: every episode ends after its step
    torch.testing.assert_close(advantages, (buf.rewards - buf.values).flatten())
    if normalise:
        advantages = (advantages - advantages.mean()) / (advantages.std(unbiased=False) + 1e-8)
    surrogate = torch.max(-advantages * ratio, -advantages * ratio.clamp(1 - clip, 1 + clip)).mean()
    return stats, surrogate, [p.detach().clone() for p in ppo.parameters]


SETTINGS = [(True, 0.2), (False, 0.2), (True, 0.05), (True, 1e9), (False, 1e9)]


def test_the_ppo_surrogate_normalises_the_advantages_and_clips_the_ratio_as_configured():
    results = {s: _update(*s) for s in SETTINGS}
    for setting, (stats, surrogate, _) in results.items():
        assert stats["minibatch_updates"] == 1.0
        assert stats["policy_loss"] == pytest.approx(float(surrogate), rel=1e-5, abs=1e-6), setting
    surrogates = [float(results[s][1]) for s in SETTINGS]
    assert min(abs(a - b) for k, a in enumerate(surrogates) for b in surrogates[k + 1:]) > 1e-3  # all differ
    params = {s: results[s][2] for s in SETTINGS}
    for a, b in ((True, 0.2), (False, 0.2)), ((True, 0.2), (True, 1e9)), ((True, 0.05), (True, 0.2)):
        assert not all(torch.equal(x, y) for x, y in zip(params[a], params[b])), (a, b)  # each setting changes it


# --- the trainer ---------------------------------------------------------------------------------------------
def _trainer(tmp_path, **changes) -> Trainer:
    """One group of simulations stepped in turn (the default), so a test can wrap its env's step
    (tests/test_collector.py tests the pipelined collector)."""
    cfg = TrainConfig(method="residual-rl", out=tmp_path / "run", num_envs=2, num_steps=10, stage_steps=(100, 100),
                      env=EnvConfig(episode_steps=4), threads=1, progress=False, validate_every=0,
                      validation_episodes=2, validate_in_background=False, pipeline=False)
    return Trainer(dataclasses.replace(cfg, **changes))


def test_a_timeout_bootstraps_from_the_critics_value_of_the_final_observation(tmp_path):
    """next_values at a truncated step: V(final observation of that episode), as its agent sees it; elsewhere the
    value of the next step's observation (V after the last step for the last)."""
    trainer = _trainer(tmp_path)
    env, step = trainer.env, trainer.env.step
    expected = {}

    def recording_step(actions):
        agents = copy.deepcopy(trainer.collector.groups[0].agents.agents)  # as when the trainer asks for final values
        obs, reward, terminated, truncated, infos = step(actions)
        t = trainer.buffer.step
        for i in np.flatnonzero(truncated):
            final = {k: v[i] for k, v in infos["final_obs"].items()}
            o = agents[i].prepare(final).actor_observation[None]
            critic_obs = critic_observation(o, infos["state"][i][None], final["observation_age"],
                                            trainer.curriculum.stage.asymmetric_critic)
            with torch.no_grad():
                expected[t, i] = float(trainer.critic(critic_obs)[0])
        return obs, reward, terminated, truncated, infos

    env.step = recording_step
    trainer.collect()
    buf = trainer.buffer
    assert buf.truncated.sum() >= 4 and not buf.terminated.any()  # 4-step episodes end by timeout
    assert set(expected) == {tuple(x) for x in buf.truncated.nonzero().tolist()}
    for (t, i), value in expected.items():
        assert float(buf.next_values[t, i]) == pytest.approx(value, abs=1e-6), (t, i)
    following = torch.cat([buf.values[1:], buf.next_values[-1:]])
    ongoing = ~buf.truncated
    torch.testing.assert_close(buf.next_values[ongoing], following[ongoing])
    # and not the value of the next episode's first observation, which the buffer holds at t + 1
    assert any(abs(v - float(buf.values[t + 1, i])) > 1e-4 for (t, i), v in expected.items() if t + 1 < buf.num_steps)


def test_the_curriculum_gate_counts_strict_successes_only(tmp_path):
    """A broad-only success (seated after a premature pin contact) is a failure for the gate (paper Sec. III-D)."""
    trainer = _trainer(tmp_path, num_steps=16)
    env, step = trainer.env, trainer.env.step
    told = []

    def step_with_outcomes(actions):  # each ended episode alternately broad-only and strict
        obs, reward, terminated, truncated, infos = step(actions)
        final = infos.get("final_info")
        for i in np.flatnonzero(terminated | truncated):
            strict = len(told) % 2 == 1
            final["success_broad"][i], final["success_strict"][i] = True, strict
            told.append(strict)
        return obs, reward, terminated, truncated, infos

    env.step = step_with_outcomes
    trainer.collect()
    assert len(told) >= 6 and not all(told) and any(told)
    assert trainer.curriculum.state_dict()["outcomes"] == told


def test_validation_plays_the_first_episodes_of_the_validation_range(tmp_path, monkeypatch):
    import swingrl.rollout

    played, play = [], swingrl.rollout.play

    def recording_play(env, agent, episode=None, seed=None, **kwargs):
        played.append((episode, seed))
        return play(env, agent, episode, seed, **kwargs)

    monkeypatch.setattr(swingrl.rollout, "play", recording_play)
    monkeypatch.setattr(validation, "play", recording_play, raising=False)  # were it imported at the top
    trainer = _trainer(tmp_path, validation_episodes=3)
    row = validate(Snapshot.of(trainer, world_model=False))
    assert row["episodes"] == 3
    assert [e for e, _ in played] == list(VALIDATION.indices(3))
    assert all(e in VALIDATION and e not in BENCHMARK for e, _ in played)
