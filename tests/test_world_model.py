"""World model: shapes and masks, the estimator's anchoring semantics, the loss weights, training, artifacts."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from swingrl import spaces
from swingrl.agents.world_model import WorldModelConfig, WorldModelEstimator, estimate_batch
from swingrl.rl.world_model_network import WorldModel, complete_with_proprio_torch, load_artifact, save_artifact
from swingrl.eval.wm_eval import replay
from swingrl.rl.wm_train import (
    UpdateConfig,
    WorldModelTrainer,
    branch_rollout,
    chain_recurrent_states,
    make_batch,
    relative_survival,
    tail_weights,
    world_model_loss,
)
from swingrl.wm_data import CollectConfig, RecordedEpisode, collect_episodes

torch.set_num_threads(1)
SMALL = WorldModelConfig(hidden_size=16)


def synthetic_episode(rng: np.random.Generator, length: int = 40, delay: int = 2,
                      lost: tuple[int, ...] = (10, 11, 12, 13, 14, 25)) -> RecordedEpisode:
    """A random state trajectory seen through a delayed channel that drops the frames in ``lost``."""
    true_state = np.cumsum(0.1 * rng.standard_normal((length + 1, spaces.STATE_DIM)), axis=0) * spaces.STATE_SCALE
    frames = true_state + 0.02 * spaces.STATE_SCALE * rng.standard_normal(true_state.shape)
    frames[:, spaces.PROPRIO] = true_state[:, spaces.PROPRIO]
    capture = np.zeros(length + 1, dtype=int)
    for t in range(1, length + 1):
        k = t - delay
        capture[t] = k if k >= 0 and k not in lost else capture[t - 1]
    command = np.clip(0.1 * rng.standard_normal((length + 1, 3)), -spaces.ACTION_SCALE, spaces.ACTION_SCALE)
    command[-1] = 0.0
    context = np.tile([0.5, 6.0, 3.0, -1.0], (length + 1, 1)) + 0.1 * rng.standard_normal((length + 1, 4))
    return RecordedEpisode(packet=frames[capture], capture_step=capture, proprio=true_state[:, spaces.PROPRIO],
                         context=context, command=command, true_state=true_state)


def random_model(seed: int = 0) -> WorldModel:
    """A small model with head weights large enough that predictions differ visibly from the kinematic prior."""
    torch.manual_seed(seed)
    model = WorldModel(SMALL)
    with torch.no_grad():
        model.head.weight.normal_(0.0, 0.3)
    return model


@pytest.fixture(scope="module")
def real_episodes() -> list[RecordedEpisode]:
    """Two short L3 prior rollouts, truncated to 40 steps (fast, but real physics and channel)."""
    episodes = collect_episodes(CollectConfig(levels=("L3",), episodes=2), seed=0)
    return [RecordedEpisode(**{f.name: getattr(e, f.name)[:41] for f in dataclasses.fields(RecordedEpisode)})
            for e in episodes]


def test_torch_completion_matches_spaces():
    rng = np.random.default_rng(0)
    state, proprio = rng.standard_normal((4, 15)), rng.standard_normal((4, 5))
    expected = spaces.complete_with_proprio(state, proprio)
    got = complete_with_proprio_torch(torch.tensor(state), torch.tensor(proprio)).numpy()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_step_shapes_and_batch_masks():
    rng = np.random.default_rng(1)
    episodes = [synthetic_episode(rng, length=30), synthetic_episode(rng, length=18)]
    batch = make_batch(episodes, rng, rollout_steps=6, anchors_per_episode=5)
    b, horizon = 2, 31
    assert batch.frames.shape == (b, horizon, spaces.STATE_DIM) and batch.received.shape == (b, horizon)
    # received exactly at the capture steps seen; the padded tail of the short episode is never received
    for i, e in enumerate(episodes):
        assert set(np.flatnonzero(batch.received[i].numpy())) == set(e.capture_step.tolist())
    n = len(batch.branch_anchor)
    assert n == 10 and batch.branch_target.shape == (n, 6, spaces.STATE_DIM)
    assert bool(torch.all(batch.received[batch.branch_episode, batch.branch_anchor]))
    lengths = torch.tensor([e.length for e in episodes])[batch.branch_episode]
    expected_valid = batch.branch_anchor[:, None] + torch.arange(1, 7) <= lengths[:, None]
    assert torch.equal(batch.branch_valid, expected_valid)
    model = WorldModel(SMALL)
    prediction, log_sigma = branch_rollout(model, batch)
    assert prediction.shape == (n, 6, spaces.STATE_DIM) and log_sigma.shape == (n, 6, 10)
    # the end-effector entries of every prediction are the recorded proprioception
    torch.testing.assert_close(prediction[..., spaces.PROPRIO], batch.branch_next_proprio)
    hs, cs = chain_recurrent_states(model, batch, 7)
    assert hs.shape == cs.shape == (8, b, SMALL.hidden_size)


def test_truncated_chain_has_the_same_loss_and_no_gradient_through_the_chain():
    """``chain_gradient=False`` (stage 2's online update) changes the gradient, never the loss it reports."""
    rng = np.random.default_rng(1)
    batch = make_batch([synthetic_episode(rng, length=30), synthetic_episode(rng, length=18)], rng,
                       rollout_steps=6, anchors_per_episode=5)
    model = WorldModel(SMALL)
    losses, gradients = [], []
    for chain_gradient in (True, False):
        model.zero_grad()
        cfg = UpdateConfig(chain_gradient=chain_gradient)
        loss = world_model_loss(model, batch, cfg, torch.ones(7))[0]
        loss.backward()
        losses.append(float(loss))
        gradients.append(torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None]))
    assert losses[0] == pytest.approx(losses[1], rel=1e-6)
    assert not torch.allclose(gradients[0], gradients[1])  # the chain's share of the gradient is gone


def test_zero_age_passes_the_measurement_through_with_proprio_replacement():
    rng = np.random.default_rng(2)
    estimator = WorldModelEstimator(random_model())
    packet = rng.standard_normal(15) * spaces.STATE_SCALE
    for t in range(3):
        obs = {"packet": packet, "proprio": rng.standard_normal(5) * spaces.STATE_SCALE[spaces.PROPRIO],
               "observation_age": np.array([0.0]), "capture_step": np.array([float(t)]),
               "context": np.array([0.5, 6.0, 1.0, 0.0])}
        if t == 0:
            estimator.reset(obs)
        np.testing.assert_array_equal(estimator.estimate(obs), spaces.complete_with_proprio(packet, obs["proprio"]))
        estimator.record_command(np.array([0.1, 0.0, -0.02]))
        packet = rng.standard_normal(15) * spaces.STATE_SCALE


def test_estimator_follows_capture_order_and_reanchors():
    """The per-step NumPy estimator equals the training recurrence: chain in capture order, lost frames bridged
    by predictions, then an open-loop rollout from the newest packet (never from an older rollout)."""
    rng = np.random.default_rng(3)
    episode = synthetic_episode(rng)
    model = random_model()
    estimates = replay(WorldModelEstimator(model), episode)

    frames, received = episode.measurements()
    batch = make_batch([episode], rng, rollout_steps=1, anchors_per_episode=1)
    with torch.no_grad():
        hs, cs = chain_recurrent_states(model.double(), dataclasses.replace(
            batch, **{k: getattr(batch, k).double() for k in ("frames", "proprio", "context", "command")}),
            episode.length)
    commands = np.vstack([np.zeros((1, 3)), episode.command])  # commands[k + 1] = issued at k
    for t in range(episode.length + 1):
        c = episode.capture_step[t]
        if t == c:  # zero age: the measurement itself
            np.testing.assert_allclose(estimates[t], spaces.complete_with_proprio(frames[c], episode.proprio[t]))
            continue
        state = torch.tensor(frames[c])[None]
        recurrent = (hs[c], cs[c])
        with torch.no_grad():
            for k in range(c, t):
                state, _, recurrent = model(state, torch.tensor(commands[k + 1])[None], torch.tensor(commands[k])[None],
                                            torch.tensor(episode.context[k])[None], torch.tensor([k - c]),
                                            torch.tensor(episode.proprio[k + 1])[None], recurrent)
        np.testing.assert_allclose(estimates[t], state[0].numpy(), rtol=1e-5, atol=1e-9)  # batch inputs are float32
    # the first packet after the 5-frame burst (captured at 15, age 2) is a fresh anchor
    t = int(np.flatnonzero(episode.capture_step == 15)[0])
    assert episode.observation_age[t] == 2 and not received[10:15].any()


def test_estimating_a_step_again_uses_its_newest_proprioception():
    """The estimator keeps its open-loop rollout between calls; a second estimate() in the same step must not
    reuse the entry computed from that step's first proprioception."""
    rng = np.random.default_rng(5)
    episode = synthetic_episode(rng)
    model = random_model()
    twice, once = WorldModelEstimator(model), WorldModelEstimator(model)
    twice.reset(episode.observation(0))
    once.reset(episode.observation(0))
    for t in range(episode.length + 1):
        obs = episode.observation(t)
        if episode.observation_age[t] > 0:
            stale = dict(obs, proprio=obs["proprio"] + 0.05)
            assert not np.allclose(twice.estimate(stale), once.estimate(obs))
        np.testing.assert_array_equal(twice.estimate(obs), once.estimate(obs))
        twice.record_command(episode.command[t])
        once.record_command(episode.command[t])


def test_batched_estimates_equal_one_at_a_time_bit_for_bit():
    """A trainer's batched agent estimates its N simulations at once (estimate_batch): per estimator it must give
    the bits of its own estimate(), whatever the others' delays, losses and weight snapshots."""
    rng = np.random.default_rng(8)
    episodes = [synthetic_episode(rng, delay=d, lost=lost)
                for d, lost in ((0, ()), (1, (5, 6, 7)), (2, (10, 11, 12, 13, 14, 25)), (3, (2,)), (2, ()))]
    model, other = random_model(1), random_model(2)
    batched = [WorldModelEstimator(other if k == 3 else model) for k in range(len(episodes))]  # two snapshots
    alone = [WorldModelEstimator(other if k == 3 else model) for k in range(len(episodes))]
    for estimators in (batched, alone):
        for e, episode in zip(estimators, episodes):
            e.reset(episode.observation(0))
    steps = 0
    for t in range(episodes[0].length + 1):
        observations = [episode.observation(t) for episode in episodes]
        together = estimate_batch(batched, observations)
        for k, (e, obs) in enumerate(zip(alone, observations)):
            assert together[k].tobytes() == e.estimate(obs).tobytes(), (t, k)
            steps += episodes[k].observation_age[t] > 0
        for e, f, episode in zip(batched, alone, episodes):
            e.record_command(episode.command[t])
            f.record_command(episode.command[t])
    assert steps > 100  # most estimates rolled the model forward


def test_estimator_refreshes_its_weights_after_training():
    model = random_model()
    estimator = WorldModelEstimator(model)
    episode = synthetic_episode(np.random.default_rng(4))
    before = replay(estimator, episode)
    with torch.no_grad():
        model.head.bias.add_(0.1)
    model.weights_version += 1
    after = replay(estimator, episode)
    assert not np.allclose(before, after)
    np.testing.assert_allclose(after, replay(WorldModelEstimator(model), episode))


def test_tail_weights_follow_the_floor_and_sum_to_one():
    ages_seen = np.array([0] * 30 + [1] * 40 + [2] * 20 + [3] * 6 + [4] * 3 + [6] * 1)
    survival = relative_survival(ages_seen, max_age=8)
    assert survival[1] == pytest.approx(1.0) and survival[2] == pytest.approx(30 / 70)
    floor = 0.15
    ages = torch.arange(1, 13).repeat(3, 1)
    valid = torch.ones_like(ages, dtype=torch.float32)
    valid[2, 6:] = 0.0
    w = tail_weights(ages, valid, torch.tensor(survival, dtype=torch.float32), floor)
    assert float(w.sum()) == pytest.approx(1.0, abs=1e-6)
    assert torch.all(w[2, 6:] == 0)
    profile = np.maximum(floor, np.concatenate([survival[1:], np.zeros(12 - 8)]))  # beyond the profile: S = 0
    np.testing.assert_allclose(w[0].numpy() / w[0, 0].item(), profile / profile[0], rtol=1e-6)
    assert np.all(w[0, 4:].numpy() == pytest.approx(w[0, 0].item() * floor))  # S(5…) <= ρ: at the floor
    with pytest.raises(ValueError, match="older than 0"):
        relative_survival(np.zeros(10, dtype=int), max_age=4)


def test_a_few_hundred_steps_reduce_the_loss(real_episodes):
    torch.manual_seed(0)
    model = WorldModel(SMALL)
    ages = np.concatenate([e.observation_age for e in real_episodes])
    trainer = WorldModelTrainer(model, UpdateConfig(rollout_steps=6, anchors_per_episode=8, learning_rate=3e-3),
                                relative_survival(np.append(ages, [1, 2]), 6))
    rng = np.random.default_rng(0)
    batch = make_batch(real_episodes, rng, 6, 8)
    initial, _ = trainer.evaluate(batch)
    for _ in range(250):
        trainer.update(make_batch(real_episodes, rng, 6, 8))
    final, per_age = trainer.evaluate(batch)
    assert final < initial - 0.1 and np.all(np.isfinite(per_age))
    assert model.weights_version == 250


def test_save_load_round_trip_gives_identical_predictions(tmp_path):
    model = random_model(seed=5)
    episode = synthetic_episode(np.random.default_rng(5))
    save_artifact(tmp_path / "wm", model, {"note": "test"}, {"seed": 5})
    loaded, config = load_artifact(tmp_path / "wm")
    assert config["training"] == {"note": "test"}
    assert json.loads((tmp_path / "wm" / "metadata.json").read_text())["seed"] == 5
    np.testing.assert_array_equal(replay(WorldModelEstimator(model), episode),
                                  replay(WorldModelEstimator(loaded), episode))
    for key, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[key])
    assert loaded.numpy_snapshot().hidden_size == SMALL.hidden_size


def test_foreign_or_corrupt_artifacts_give_clear_errors(tmp_path):
    good = tmp_path / "wm"
    save_artifact(good, random_model(), {}, {})
    weights_file = good / "model.pt"
    weights = weights_file.read_bytes()

    damaged = {"garbage": b"definitely not a torch file", "truncated": weights[: len(weights) // 2],
               "one flipped byte": weights[:-100] + bytes([weights[-100] ^ 0xFF]) + weights[-99:]}
    for content in damaged.values():
        weights_file.write_bytes(content)
        with pytest.raises(ValueError, match="damaged or was replaced"):
            load_artifact(good)
    torch.save(WorldModel(SMALL).state_dict(), weights_file)  # a valid file, but not this artifact's
    with pytest.raises(ValueError, match="damaged or was replaced"):
        load_artifact(good)
    weights_file.write_bytes(weights)
    load_artifact(good)

    index = json.loads((good / "artifact.json").read_text())
    config = index["config"]
    (good / "artifact.json").write_text(json.dumps({**index, "config": {**config, "model": {**config["model"],
                                                                                          "hidden_size": 8}}}))
    with pytest.raises(ValueError, match="do not fit"):
        load_artifact(good)
    (good / "artifact.json").write_text(json.dumps({**index, "kind": "policy"}))
    with pytest.raises(ValueError, match="not a 'world-model' one"):
        load_artifact(good)
    (good / "artifact.json").write_text(json.dumps({**index, "format": "some-other-model"}))
    with pytest.raises(ValueError, match="is not a swingrl-artifact"):
        load_artifact(good)
    (good / "artifact.json").write_text("{ not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_artifact(good)
    (good / "artifact.json").write_text(json.dumps(index))
    (good / "normalisation.json").write_text(json.dumps({"state_scale": [1.0, 2.0]}))
    with pytest.raises(ValueError, match="state_scale"):
        load_artifact(good)
    with pytest.raises(FileNotFoundError):
        load_artifact(tmp_path / "missing")


def test_prior_wm_from_the_shipped_checkpoint_beats_hold_last_on_aged_packets():
    """On L4 (delay and bursty loss) the shipped model's estimate of the payload position, whenever the newest
    packet is old, is far closer to the truth than the packet itself (hold-last)."""
    from swingrl.agents.estimators import HoldLast
    from swingrl.agents.methods import make_agent
    from swingrl.rollout import play
    from swingrl.sim.env import HoistEnv

    env = HoistEnv("L4")
    for episode in (0, 1):
        agent = make_agent("prior-wm", "L4", env_config=env.config)  # no checkpoint given: checkpoints/wm_l4
        assert isinstance(agent.estimator, WorldModelEstimator)
        log = play(env, agent, episode, seed=0, max_steps=40)
        truth = log.column("state")[:-1]
        aged = np.array([o["observation_age"][0] > 0 for o in log.observations[:-1]])
        assert aged.sum() >= 20
        world_model = np.array([step.state_estimate for step in log.agent_steps])
        hold_last = np.array([HoldLast().estimate(o) for o in log.observations[:-1]])

        def position_rmse(estimate):
            error = (estimate - truth)[aged][:, spaces.PAYLOAD_OFFSET]
            return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))

        assert position_rmse(world_model) < 0.5 * position_rmse(hold_last)
        assert position_rmse(world_model) < 0.006  # m
        np.testing.assert_array_equal(world_model[~aged][:, spaces.PAYLOAD_OFFSET],
                                      hold_last[~aged][:, spaces.PAYLOAD_OFFSET])  # a fresh packet passes


def test_eval_checkpoints_option_is_checked_before_any_episode(tmp_path):
    from swingrl.eval.evaluate import EvalConfig, evaluate

    with pytest.raises(ValueError, match="not evaluated"):
        evaluate(EvalConfig(methods=("prior",), levels=("L0",), episodes=1, out=tmp_path,
                            checkpoints={"prior-wm": tmp_path}))
    with pytest.raises(FileNotFoundError):
        evaluate(EvalConfig(methods=("prior-wm",), levels=("L0",), episodes=1, out=tmp_path,
                            checkpoints={"prior-wm": tmp_path / "missing"}))
    assert not (tmp_path / "episodes.jsonl").exists()


def test_the_age_input_changes_the_prediction_in_torch_and_numpy():
    """The model reads the steps since the last measurement and the measured flag; both implementations agree."""
    model = random_model(seed=7).double()
    rng = np.random.default_rng(7)
    state = rng.standard_normal(15) * spaces.STATE_SCALE
    command, prev, context = rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.1, 0.1, 3), np.array([0.5, 6.0, 2.0, -1.0])
    proprio = rng.standard_normal(5) * spaces.STATE_SCALE[spaces.PROPRIO]
    x = model.network_input(*(torch.tensor(np.stack([v, v])) for v in (state, command, prev, context)),
                            torch.tensor([0, 3]))
    np.testing.assert_allclose(x[:, -2].numpy(), [0.0, 3 / model.normalisation.steps_scale])  # steps input
    np.testing.assert_array_equal(x[:, -1].numpy(), [1.0, 0.0])  # measured flag
    net = model.numpy_snapshot()
    torch_out, numpy_out = [], []
    for age in (0, 1, 4):
        with torch.no_grad():
            out, _, _ = model(*(torch.tensor(v)[None] for v in (state, command, prev, context)), torch.tensor([age]),
                              torch.tensor(proprio)[None], model.initial_recurrent_state(1))
        torch_out.append(out[0].numpy())
        numpy_out.append(net.step(state, command, prev, context, age, proprio, net.initial_recurrent_state())[0])
    np.testing.assert_allclose(numpy_out, torch_out, rtol=1e-5, atol=1e-9)
    for a, b in ((0, 1), (1, 2)):  # 0 vs 1: flag and steps; 1 vs 4: steps alone
        assert np.abs(torch_out[a] - torch_out[b])[spaces.CAMERA].max() > 1e-4
        assert np.abs(numpy_out[a] - numpy_out[b])[spaces.CAMERA].max() > 1e-4


def test_loss_matches_a_hand_computation_with_the_papers_weights():
    """Eq. (3) with λ = 0.25 and eq. (4) with ρ = 0.15 (paper Sec. IV-B), recomputed by hand in NumPy."""
    cfg = UpdateConfig(rollout_steps=4, anchors_per_episode=3)
    assert (cfg.nll_weight, cfg.tail_floor) == (0.25, 0.15)
    rng = np.random.default_rng(8)
    batch = make_batch([synthetic_episode(rng, length=30)], rng, cfg.rollout_steps, cfg.anchors_per_episode)
    model = random_model(seed=8)
    survival = torch.tensor([1.0, 1.0, 0.6, 0.3, 0.1])
    from swingrl.rl.wm_train import world_model_loss

    with torch.no_grad():
        loss, _, terms = world_model_loss(model, batch, cfg, survival)
        prediction, log_sigma = branch_rollout(model, batch)
    scale = spaces.STATE_SCALE[spaces.CAMERA]
    error = ((prediction - batch.branch_target).numpy()[..., spaces.CAMERA] / scale).astype(np.float64)
    log_sigma = log_sigma.numpy().astype(np.float64)
    a = np.abs(error)
    huber = np.where(a <= 1.0, 0.5 * a**2, a - 0.5).mean(-1)  # δ = 1
    nll = (0.5 * (error / np.exp(log_sigma)) ** 2 + log_sigma).mean(-1)
    h = np.arange(1, cfg.rollout_steps + 1)
    weights = np.maximum(0.15, survival.numpy()[h]) * batch.branch_valid.numpy()
    weights = weights / weights.sum()
    expected = np.sum(weights * (huber + 0.25 * nll))
    assert float(loss) == pytest.approx(expected, rel=1e-5)
    assert terms["huber"] == pytest.approx(np.sum(weights * huber), rel=1e-5)
    assert terms["nll"] == pytest.approx(np.sum(weights * nll), rel=1e-5)


def test_a_cached_dataset_is_reused_only_for_the_settings_that_collected_it(tmp_path, monkeypatch, real_episodes):
    from swingrl.rl import wm_train

    monkeypatch.setattr(wm_train, "collect_episodes", lambda cfg, seed, progress=None: real_episodes)
    cfg = wm_train.TrainWMConfig(dataset=str(tmp_path / "data.npz"), collect=CollectConfig(levels=("L3",), episodes=2))
    first = wm_train.load_or_collect(cfg, None)  # collected and saved
    again = wm_train.load_or_collect(cfg, None)  # read back from the cache
    assert [e.length for e in again] == [e.length for e in first]
    np.testing.assert_array_equal(again[0].true_state, first[0].true_state)
    with pytest.raises(ValueError, match="was collected with"):
        wm_train.load_or_collect(dataclasses.replace(cfg, collect=CollectConfig(levels=("L4",), episodes=2)), None)
    with pytest.raises(ValueError, match="was collected with"):
        wm_train.load_or_collect(dataclasses.replace(cfg, seed=1), None)
