"""The PPO learning core: squashed Gaussian, observation groups, GAE, storage, and the update itself."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from swingrl import spaces
from swingrl.rl import actor as residual
from swingrl.agents.prior import GateConfig, apply_gate
from swingrl.agents.residual import PolicyConfig, validate_residual_bound
from swingrl.rl.actor import ResidualActor, normalise_actor
from swingrl.rl import policy as P
from swingrl.rl.policy import (
    CRITIC_AGE,
    CRITIC_DIM,
    CRITIC_FRESH,
    CRITIC_LATEST_OBS,
    CRITIC_PRIVILEGED,
    CRITIC_TRUE_STATE,
    Critic,
    critic_observation,
)
from swingrl.rl.ppo import PPO, PPOConfig
from swingrl.rl.storage import RolloutBuffer, gae, next_values_from

torch.set_num_threads(1)


# --- squashed Gaussian ---------------------------------------------------------------------------------
def test_log_prob_1d_is_a_density_of_the_squashed_action():
    """∫ p(a) da ≈ 1 over (−bound, bound), and log p matches log N(u) − log|da/du| by finite differences."""
    bound = torch.tensor([0.03], dtype=torch.float64)
    mean, log_std = torch.tensor([[0.7]], dtype=torch.float64), torch.tensor([[-0.3]], dtype=torch.float64)
    a = torch.linspace(-1, 1, 200_001, dtype=torch.float64)[1:-1] * bound  # open interval
    u = torch.atanh(a / bound).unsqueeze(-1)
    density = P.log_prob(u, mean.expand_as(u), log_std.expand_as(u), bound).exp()
    assert float(torch.trapezoid(density, a)) == pytest.approx(1.0, abs=2e-4)

    u = torch.linspace(-4, 4, 41, dtype=torch.float64).unsqueeze(-1)
    h = 1e-6
    da_du = (residual.squash(u + h, bound) - residual.squash(u - h, bound)) / (2 * h)
    normal = torch.distributions.Normal(mean, log_std.exp())
    expected = normal.log_prob(u).squeeze(-1) - torch.log(da_du.squeeze(-1))
    got = P.log_prob(u, mean.expand_as(u), log_std.expand_as(u), bound)
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)


def test_log_prob_3d_factorises_and_is_finite_at_extremes():
    bound = torch.tensor(PolicyConfig().residual_bound, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    mean = torch.randn(64, 3, generator=gen, dtype=torch.float64)
    log_std = torch.full((64, 3), -1.0, dtype=torch.float64)
    raw = P.sample(mean, log_std, gen)
    per_axis = sum(P.log_prob(raw[:, i:i + 1], mean[:, i:i + 1], log_std[:, i:i + 1], bound[i:i + 1])
                   for i in range(3))
    torch.testing.assert_close(P.log_prob(raw, mean, log_std, bound), per_axis)

    extreme = torch.tensor([[50.0, -50.0, 50.0], [-50.0, 50.0, -50.0]], dtype=torch.float32)
    lp = P.log_prob(extreme, torch.zeros(2, 3), torch.zeros(2, 3), bound.float())
    assert torch.isfinite(lp).all()
    # log(1 − tanh²(±50)) ≈ 2 log 2 − 100: the safe form, not log(0)
    torch.testing.assert_close(P.log_one_minus_tanh_sq(extreme), torch.full_like(extreme, 2 * math.log(2) - 100))
    squashed = residual.squash(extreme, bound.float())
    assert (squashed.abs() <= bound.float()).all()


def test_sample_uses_only_the_generator():
    mean, log_std = torch.zeros(4, 3), torch.full((4, 3), -1.0)
    first = P.sample(mean, log_std, torch.Generator().manual_seed(3))
    torch.manual_seed(123)  # the global RNG must not matter
    again = P.sample(mean, log_std, torch.Generator().manual_seed(3))
    assert torch.equal(first, again)
    assert not torch.equal(first, P.sample(mean, log_std, torch.Generator().manual_seed(4)))


# --- actor bounds, observation groups ------------------------------------------------------------------
def test_residual_is_bounded_for_extreme_inputs_and_starts_near_zero():
    cfg = PolicyConfig()
    actor = ResidualActor(cfg, generator=torch.Generator().manual_seed(0))
    bound = torch.tensor(cfg.residual_bound)
    window = torch.zeros(5, cfg.window, spaces.OBS_DIM)
    start = actor.deterministic(window)
    assert (start.abs() < 0.05 * bound).all()  # residual learning starts from the prior
    with torch.no_grad():  # force the mean far past the tanh saturation
        actor.mean_head.bias.copy_(torch.tensor([1e4, -1e4, 1e4]))
    extreme = torch.cat([torch.full((2, cfg.window, spaces.OBS_DIM), 1e6),
                         torch.full((2, cfg.window, spaces.OBS_DIM), -1e6),
                         torch.randn(2, cfg.window, spaces.OBS_DIM, generator=torch.Generator().manual_seed(1))])
    a_res = actor.deterministic(extreme)
    assert torch.isfinite(a_res).all() and (a_res.abs() <= bound).all()
    mean, log_std = actor(extreme)
    assert log_std.shape == mean.shape == (6, 3)


def test_vertical_bound_must_stay_below_descent_speed():
    v0 = GateConfig().descent_speed
    validate_residual_bound(PolicyConfig(), v0)  # default 0.03 < 0.04
    with pytest.raises(ValueError, match="reverse"):
        validate_residual_bound(PolicyConfig(residual_bound=(0.1, 0.1, 0.05)), v0)
    with pytest.raises(ValueError, match="reverse"):
        validate_residual_bound(PolicyConfig(residual_bound=(0.1, 0.1, v0)), v0)
    # the reason: u_base,z + a_res,z stays inside (−2 v0, 0), where G clips to [−max_descent, 0]
    u_z = -v0 + np.array([-1, 1]) * PolicyConfig().residual_bound[2]
    assert (u_z < 0).all() and (u_z > -GateConfig().max_descent).all()


def test_gate_keeps_the_descent_with_any_bounded_residual():
    """a = G(u_base + a_res): with |a_res,z| < bound_z < v0 an enabled descent stays a descent; a held one stays held."""
    gate, bound_z = GateConfig(), PolicyConfig().residual_bound[2]
    u_base = np.array([0.0, 0.0, -gate.descent_speed])
    free = np.zeros(spaces.STATE_DIM)
    free[spaces.HEIGHT_ERROR] = gate.pin_top_height + 0.2  # far above the pins: descent factor 1
    held = np.zeros(spaces.STATE_DIM)
    held[spaces.HEIGHT_ERROR] = gate.pin_top_height + gate.hover_height  # at the hover height …
    held[spaces.PAYLOAD_OFFSET] = [0.01, 0.0]  # … and misaligned: descent factor 0
    prev = np.array([0.0, 0.0, -gate.descent_speed])
    for a_z in np.linspace(-bound_z, bound_z, 7):
        residual = np.array([0.1, -0.1, a_z])
        assert apply_gate(gate, u_base + residual, free, prev)[2] < 0
        assert apply_gate(gate, u_base + residual, held, np.zeros(3))[2] == 0
    # a vertical residual at or above v0 could stall the descent where it is enabled
    assert apply_gate(gate, u_base + np.array([0, 0, gate.descent_speed]), free, prev)[2] == 0


def test_critic_group_layout_and_symmetric_zero_fill():
    gen = torch.Generator().manual_seed(0)
    obs_si = torch.randn(4, spaces.OBS_DIM, generator=gen, dtype=torch.float64).numpy() * spaces.OBS_SCALE
    state_si = torch.randn(4, spaces.STATE_DIM, generator=gen, dtype=torch.float64).numpy() * spaces.STATE_SCALE
    age = torch.tensor([0.0, 1.0, 2.0, 5.0])
    sym = critic_observation(obs_si, state_si, age, asymmetric=False)
    asym = critic_observation(obs_si, state_si, age, asymmetric=True)
    assert sym.shape == asym.shape == (4, CRITIC_DIM) and CRITIC_DIM == 25 + 15 + 1 + 1
    # built in NumPy float32, it must give the torch float32 normalisation's bits (the rollout's values depend on it)
    assert torch.equal(sym[:, CRITIC_LATEST_OBS], normalise_actor(obs_si))
    assert torch.equal(asym[:, CRITIC_LATEST_OBS], normalise_actor(obs_si))
    assert (sym[:, CRITIC_PRIVILEGED] == 0).all()
    state_f32 = torch.as_tensor(state_si, dtype=torch.float32)
    assert torch.equal(asym[:, CRITIC_TRUE_STATE], state_f32 / torch.as_tensor(spaces.STATE_SCALE, dtype=torch.float32))
    torch.testing.assert_close(asym[:, CRITIC_TRUE_STATE], torch.as_tensor(state_si / spaces.STATE_SCALE).float())
    assert torch.equal(asym[:, CRITIC_AGE].squeeze(-1), age / P.AGE_SCALE)
    assert asym[:, CRITIC_FRESH].squeeze(-1).tolist() == [1.0, 0.0, 0.0, 0.0]


# --- GAE and storage -----------------------------------------------------------------------------------
def test_gae_matches_a_hand_computation_with_termination_and_truncation():
    g, lam = 0.9, 0.8
    # env 0: step 1 terminates (no bootstrap); env 1: step 1 is truncated (bootstraps from V(final obs) = 7)
    rewards = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    values = torch.tensor([[0.5, 1.5], [2.5, 3.5], [4.5, 5.5]])
    terminated = torch.tensor([[False, False], [True, False], [False, False]])
    truncated = torch.tensor([[False, False], [False, True], [False, False]])
    last = torch.tensor([10.0, 20.0])
    final = torch.zeros(3, 2)
    final[1, 1] = 7.0
    next_values = next_values_from(values, last, truncated, final)
    assert next_values.tolist() == [[2.5, 3.5], [4.5, 7.0], [10.0, 20.0]]

    adv, ret = gae(rewards, values, next_values, terminated, terminated | truncated, g, lam)
    # env 0
    d2 = 5.0 + g * 10.0 - 4.5
    d1 = 3.0 - 2.5  # terminated: no γ V term
    d0 = 1.0 + g * 2.5 - 0.5
    a0 = [d0 + g * lam * d1, d1, d2]  # the episode boundary cuts A at step 1
    # env 1
    e2 = 6.0 + g * 20.0 - 5.5
    e1 = 4.0 + g * 7.0 - 3.5  # truncated: bootstraps from V(final obs), not from values[2]
    e0 = 2.0 + g * 3.5 - 1.5
    a1 = [e0 + g * lam * e1, e1, e2]
    expected = torch.tensor([a0, a1]).T
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + values)

    buf = RolloutBuffer(num_steps=3, num_envs=2, window=1)  # the same through the buffer
    for t in range(3):
        buf.insert(torch.zeros(2, 1, spaces.OBS_DIM), torch.zeros(2, CRITIC_DIM), torch.zeros(2, 3), torch.zeros(2),
                   values[t], rewards[t], terminated[t], truncated[t])
    assert buf.full
    with pytest.raises(RuntimeError):
        buf.insert(*[torch.zeros(0)] * 8)
    buf.set_next_values(last, final)
    buf.compute_returns(g, lam)
    torch.testing.assert_close(buf.advantages, expected)
    torch.testing.assert_close(buf.returns, expected + values)


def test_minibatches_cover_every_sample_once():
    buf = RolloutBuffer(num_steps=5, num_envs=3, window=2)
    seen = torch.cat(list(buf.minibatches(4, torch.Generator().manual_seed(0))))
    assert sorted(seen.tolist()) == list(range(15))
    buf.actor_obs[:] = torch.arange(15.0).reshape(5, 3, 1, 1)
    assert buf.batch(torch.tensor([4, 7])).actor_obs[:, 0, 0].tolist() == [4.0, 7.0]  # flat index = t·N + n


# --- PPO -----------------------------------------------------------------------------------------------
TARGET = torch.tensor([0.06, -0.05, 0.02])  # the best residual of the bandit (inside the bound)


def bandit_rollout(actor, critic, num_steps, num_envs, generator) -> RolloutBuffer:
    """One-step episodes with reward −‖a − a*‖² / 0.01, a constant observation window per environment."""
    window = actor.cfg.window
    buf = RolloutBuffer(num_steps, num_envs, window)
    obs = torch.linspace(-1, 1, spaces.OBS_DIM).expand(num_envs, window, spaces.OBS_DIM)
    critic_obs = torch.zeros(num_envs, CRITIC_DIM)
    critic_obs[:, CRITIC_LATEST_OBS] = obs[:, -1]
    done = torch.ones(num_envs, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(num_steps):
            mean, log_std = actor(obs)
            raw = P.sample(mean, log_std, generator)
            reward = -(residual.squash(raw, actor.bound) - TARGET).square().sum(-1) / 0.01
            buf.insert(obs, critic_obs, raw, P.log_prob(raw, mean, log_std, actor.bound), critic(critic_obs),
                       reward, done, ~done)
    buf.set_next_values(torch.zeros(num_envs), torch.zeros(num_steps, num_envs))  # every episode terminates
    return buf


def make(seed: int, cfg: PPOConfig = PPOConfig()) -> PPO:
    gen = torch.Generator().manual_seed(seed)
    return PPO(ResidualActor(PolicyConfig(), generator=gen), Critic(PolicyConfig(), generator=gen), cfg)


def test_ppo_learns_the_bandit_optimum():
    ppo = make(0, PPOConfig(learning_rate=3e-3, num_epochs=4, target_kl=None))
    gen = torch.Generator().manual_seed(1)
    obs = torch.linspace(-1, 1, spaces.OBS_DIM).expand(1, PolicyConfig().window, spaces.OBS_DIM)
    start = float((ppo.actor.deterministic(obs) - TARGET).norm())
    returns = []
    for _ in range(25):
        buf = bandit_rollout(ppo.actor, ppo.critic, 8, 32, gen)
        returns.append(float(buf.rewards.mean()))
        stats = ppo.update(buf, gen)
        assert all(math.isfinite(stats[k]) for k in ("policy_loss", "value_loss", "approx_kl", "entropy"))
    end = float((ppo.actor.deterministic(obs) - TARGET).norm())
    assert end < 0.25 * start, (start, end)
    assert np.mean(returns[-3:]) > 0.5 * np.mean(returns[:3])  # rewards are negative: closer to 0 is better


def _params(ppo: PPO) -> list[torch.Tensor]:
    return [p.detach().clone() for p in ppo.parameters]


def test_update_is_deterministic_given_the_generator():
    base = make(0)
    buf = bandit_rollout(base.actor, base.critic, 8, 16, torch.Generator().manual_seed(5))
    results = []
    for i, seed in enumerate((7, 7, 8)):
        ppo = make(99)  # different initial weights, then the same state loaded
        ppo.load_state_dict(copy.deepcopy(base.state_dict()))
        torch.manual_seed(1000 + i)  # the global RNG must not matter
        stats = ppo.update(copy.deepcopy(buf), torch.Generator().manual_seed(seed))
        results.append((_params(ppo), stats))
    (p1, s1), (p2, s2), (p3, _) = results
    assert all(torch.equal(a, b) for a, b in zip(p1, p2)) and s1 == s2
    assert not all(torch.equal(a, b) for a, b in zip(p1, p3))  # another shuffle gives another update
    assert not all(torch.equal(a, b) for a, b in zip(p1, _params(base)))  # it did update


def test_state_dict_resume_gives_the_same_next_update():
    gen = torch.Generator().manual_seed(11)
    run = make(0)
    run.update(bandit_rollout(run.actor, run.critic, 8, 16, gen), gen)  # Adam moments are now non-zero
    saved, saved_gen = copy.deepcopy(run.state_dict()), gen.get_state()
    buf = bandit_rollout(run.actor, run.critic, 8, 16, gen)
    after_saved_gen = gen.get_state()
    stats = run.update(copy.deepcopy(buf), gen)

    resumed = make(42)  # fresh objects, other weights, fresh optimiser
    resumed.load_state_dict(saved)
    gen2 = torch.Generator()
    gen2.set_state(saved_gen)
    buf2 = bandit_rollout(resumed.actor, resumed.critic, 8, 16, gen2)
    assert torch.equal(buf2.raw_actions, buf.raw_actions) and torch.equal(gen2.get_state(), after_saved_gen)
    stats2 = resumed.update(buf2, gen2)
    assert stats2 == stats
    assert all(torch.equal(a, b) for a, b in zip(_params(run), _params(resumed)))
    exp = resumed.optimizer.state_dict()["state"][0]["exp_avg"]
    assert torch.equal(exp, run.optimizer.state_dict()["state"][0]["exp_avg"])


def test_target_kl_stops_the_epochs():
    ppo = make(0, PPOConfig(learning_rate=1e-2, num_epochs=20, target_kl=1e-4))
    gen = torch.Generator().manual_seed(2)
    stats = ppo.update(bandit_rollout(ppo.actor, ppo.critic, 8, 16, gen), gen)
    assert stats["early_stopped"] == 1.0 and stats["minibatch_updates"] < 20 * 4


def test_the_numpy_actor_is_the_torch_actor_and_survives_an_artifact_without_torch(tmp_path):
    from swingrl import artifacts
    from swingrl.agents.residual import NumpyActor

    actor = ResidualActor(PolicyConfig(window=4), generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        actor.mean_head.bias.fill_(0.3)
    window = torch.randn(3, 4, spaces.OBS_DIM, generator=torch.Generator().manual_seed(1))
    numpy_actor = residual.numpy_actor(actor)
    artifacts.save(tmp_path / "a", "policy", {"actor": actor.state_dict()}, {}, {})
    stored = artifacts.load(tmp_path / "a", "policy")  # NumPy arrays, read without torch
    reloaded = NumpyActor(actor.cfg, stored.weights["actor"])
    assert np.array_equal(reloaded.deterministic(window.numpy()), numpy_actor.deterministic(window.numpy()))
    with pytest.raises(ValueError, match="do not fit its config"):
        NumpyActor(PolicyConfig(window=4, hidden_size=32), stored.weights["actor"])
    np.testing.assert_allclose(numpy_actor.deterministic(window.numpy()), actor.deterministic(window).numpy(),
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(numpy_actor.deterministic(window[1].numpy()), actor.deterministic(window)[1].numpy(),
                               rtol=0, atol=1e-6)


def test_the_deployed_window_normalises_exactly_as_the_actor_group():
    """ObservationWindow divides in NumPy (no torch call per control step); it must give normalise_actor's bits."""
    from swingrl.agents.residual import ObservationWindow

    obs_si = np.random.default_rng(0).standard_normal((3, spaces.OBS_DIM)) * spaces.OBS_SCALE * 3.0
    window = ObservationWindow(3, 4).push(obs_si)
    np.testing.assert_array_equal(window[:, -1], normalise_actor(obs_si).numpy())
    with pytest.raises(ValueError, match="25 entries"):
        ObservationWindow(1, 4).push(np.zeros((1, 24)))
