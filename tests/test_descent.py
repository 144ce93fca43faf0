"""swingrl-descent (beyond the paper): a learned descent command that G obeys only inside its safety envelope, the
actor that carries it, and the curriculum's stage 3 that trains it from the swingrl artifact to L6 Storm."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from swingrl import spaces
from swingrl.agents.base import Agent
from swingrl.agents.estimators import HoldLast
from swingrl.agents.methods import SHIPPED_CHECKPOINTS, make_agent, reported_as
from swingrl.agents.prior import AntiSwingPrior, DescentEnvelope, Gate, GateConfig, PriorConfig, descent_factor
from swingrl.agents.residual import (NumpyActor, PolicyConfig, ResidualActor, ResidualPolicy, export_actor,
                                     load_policy, normalise_actor, with_descent_command)
from swingrl.levels import LEVELS
from swingrl.rl.curriculum import SCHEDULES, STAGE2, STAGE3, Curriculum, PromotionGate, stage_level
from swingrl.rl.train import OnlineWorldModelConfig, TrainConfig, Trainer, TrainingError, train
from swingrl.sim.core import EnvConfig

RULE = GateConfig()
PIN_TOP = RULE.pin_top_height


def _state(height_above_pins: float, offset=(0.0, 0.0), velocity=(0.0, 0.0)) -> np.ndarray:
    """A task state at a height above the pin tops, with the payload's offset and (all end-effector) velocity."""
    s = np.zeros(spaces.STATE_DIM)
    s[spaces.HEIGHT_ERROR] = PIN_TOP + height_above_pins
    s[spaces.PAYLOAD_OFFSET] = offset
    s[spaces.EE_VELOCITY.start:spaces.EE_VELOCITY.start + 2] = velocity
    return s


# ------------------------------------------------------------------------------------------------ the envelope
def test_a_command_opens_the_gate_only_where_the_forecast_stays_inside_the_clearance():
    env = RULE.envelope
    limit = env.clearance - env.margin
    hover = _state(RULE.hover_height, offset=(0.004, 0.0), velocity=(0.03, 0.0))  # G itself holds (too fast)
    assert descent_factor(RULE, hover) == 0.0
    # the forecast 4 mm + 30 mm/s · 0.4 s = 16 mm leaves the clearance: the command cannot open the gate
    assert descent_factor(RULE, hover, 1.0) == 0.0
    # moving towards the centre: 4 mm → −8 mm at the end of the forecast is outside too; a slower one is inside
    inward = _state(RULE.hover_height, offset=(0.004, 0.0), velocity=(-0.03, 0.0))
    assert descent_factor(RULE, inward, 1.0) == 0.0
    slow = _state(RULE.hover_height, offset=(0.004, 0.0), velocity=(-0.01, 0.0))  # 4 → 0 mm, speed 10 mm/s
    assert descent_factor(RULE, slow) < 1.0 and descent_factor(RULE, slow, 1.0) == 1.0
    assert descent_factor(RULE, slow, 0.3) == pytest.approx(max(descent_factor(RULE, slow), 0.3))
    # the ends of the forecast bound it: just inside and just outside the limit
    edge = limit - 1e-6
    assert descent_factor(RULE, _state(0.01, offset=(edge, 0.0), velocity=(0.02, 0.0)), 1.0) < 1.0
    assert env.opens(edge, 0.0, 0.0, 0.0) and not env.opens(limit + 1e-6, 0.0, 0.0, 0.0)
    # the same test below the pin tops: a noisy height estimate there must not let c drive the payload onto a pin
    off = _state(-0.002, offset=(0.009, 0.0), velocity=(0.05, 0.0))
    assert descent_factor(RULE, off, 0.7) == descent_factor(RULE, off) == 0.0
    assert descent_factor(RULE, _state(-0.002, offset=(0.001, 0.0), velocity=(0.005, 0.0)), 0.7) >= 0.7
    # above the approach height G descends at full speed whatever the command
    assert descent_factor(RULE, _state(RULE.approach_height + 0.01, offset=(0.05, 0.0)), 0.0) == 1.0


def test_the_command_never_reverses_or_speeds_the_descent_beyond_G():
    gate = Gate.for_env(EnvConfig(), RULE)
    slow = _state(RULE.hover_height, offset=(0.004, 0.0), velocity=(-0.01, 0.0))
    prev = np.zeros(3)
    for z in (-1.0, -RULE.descent_speed, 0.0, 0.5):  # whatever vertical target, with the command fully open
        a = gate(np.array([0.0, 0.0, z, 1.0]), slow, prev)
        b = gate(np.array([0.0, 0.0, z]), _state(-0.01), prev)  # G with every descent let through
        assert -RULE.max_descent <= a[2] <= 0.0 and a[2] == b[2]
    # a closed command (c = 0) or a closed envelope is G, bit for bit
    closed = Gate.for_env(EnvConfig(), dataclasses.replace(RULE, envelope=DescentEnvelope(margin=0.0075)))
    rng = np.random.default_rng(0)
    for _ in range(200):
        state = _state(rng.uniform(-0.006, 0.06), rng.uniform(-0.02, 0.02, 2), rng.uniform(-0.05, 0.05, 2))
        target, prev = rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.1, 0.1, 3)
        plain = gate(target, state, prev)
        assert np.array_equal(gate(np.append(target, 0.0), state, prev), plain)
        assert np.array_equal(closed(np.append(target, 1.0), state, prev), plain)  # an envelope of no width
    with pytest.raises(ValueError, match="descent command"):
        gate(np.zeros(5), slow, prev)


def test_an_agent_passes_the_command_to_G_and_keeps_the_velocity_residual_in_o_t():
    from swingrl.sim.env import HoistEnv

    env = HoistEnv(LEVELS["L1"])
    obs, _ = env.reset(options={"episode": 10_000})
    agents = [Agent(HoldLast(), AntiSwingPrior(PriorConfig(), env=env.config)) for _ in range(2)]
    for agent in agents:
        agent.reset(obs)
        agent.prepare(obs)
    with_command = agents[0].finish(np.array([0.01, -0.02, 0.0, 0.0]))
    without = agents[1].finish(np.array([0.01, -0.02, 0.0]))
    assert np.array_equal(with_command, without)  # c = 0: the paper's merge
    assert agents[0].last.residual.shape == (4,)
    step = agents[0].prepare(obs)
    assert np.array_equal(step.actor_observation[spaces.OBS_PREV_RESIDUAL], [0.01, -0.02, 0.0])
    with pytest.raises(ValueError, match="residual"):
        agents[0].finish(np.zeros(2))


# ------------------------------------------------------------------------------------------------ the actor
def test_the_widened_actor_keeps_the_velocity_residual_and_starts_near_full_command():
    actor = ResidualActor(PolicyConfig(), generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        actor.mean_head.weight.normal_(0.0, 0.5, generator=torch.Generator().manual_seed(4))
    wide = with_descent_command(actor)
    window = normalise_actor(torch.randn(5, 8, spaces.OBS_DIM, generator=torch.Generator().manual_seed(5)) * 0.1)
    narrow, widened = actor.deterministic(window), wide.deterministic(window)
    assert widened.shape == (5, 4)
    torch.testing.assert_close(widened[:, :3], narrow, rtol=0.0, atol=1e-8)  # a wider matmul: float rounding only
    assert torch.all((widened[:, 3] > 0.9) & (widened[:, 3] < 1.0))
    assert wide.cfg.descent_command and not actor.cfg.descent_command
    with pytest.raises(ValueError, match="already"):
        with_descent_command(wide)
    # the deployed NumPy twin gives the same four entries (the command's ½ + ½ tanh included)
    np.testing.assert_allclose(NumpyActor(export_actor(wide)).deterministic(window.numpy()), widened.numpy(),
                               atol=1e-6)


def test_a_policy_config_without_the_field_is_the_paper_actor():
    shipped = json.loads((SHIPPED_CHECKPOINTS / "swingrl" / "artifact.json").read_text())["config"]["policy"]
    assert "descent_command" not in shipped and PolicyConfig.from_dict(shipped).action_dim == 3
    with pytest.raises(ValueError, match="true or false"):
        PolicyConfig(descent_command=1)


# ------------------------------------------------------------------------------------------------ stage 3
def test_stage3_ramps_from_stage2s_end_to_L6():
    start, end = stage_level(STAGE3, 0.0), stage_level(STAGE3, 1.0)
    l4, l6, stage2_end = LEVELS["L4"], LEVELS["L6"], stage_level(STAGE2, 1.0)
    assert start.wind_speed == l4.wind_speed and start.turbulence == (0.0, 0.0)
    assert (start.channel, start.cable_length, start.payload_mass) == (stage2_end.channel, stage2_end.cable_length,
                                                                        stage2_end.payload_mass)
    assert end.wind_speed == l6.wind_speed and end.turbulence == l6.turbulence
    assert (end.channel.noise, max(end.channel.delays), end.channel.loss_rate) == (
        l6.channel.noise, max(l6.channel.delays), l6.channel.loss_rate)
    assert stage_level(STAGE3, 0.5).turbulence == pytest.approx((0.05, 0.125))
    assert SCHEDULES["descent"][:2] == SCHEDULES["curriculum"] and SCHEDULES["descent"][2] is STAGE3


def test_stage3_advances_at_its_own_threshold():
    gate = PromotionGate(window=10, threshold=0.8, increments=10)
    for stages, advanced in (((STAGE2,), False), ((STAGE3,), True)):
        curriculum = Curriculum(stages, gate)
        moved = [curriculum.record_episode(i < 5, 0) for i in range(10)]  # 50 % strict success
        assert moved[-1] is advanced


# ------------------------------------------------------------------------------------------------ training
SHORT = EnvConfig(episode_steps=40)


def _tiny(out, **changes) -> TrainConfig:
    base = TrainConfig(method="swingrl-descent", out=out, num_envs=2, num_steps=16, stage_steps=(1, 1, 64),
                       env=SHORT, threads=1, progress=False, validate_every=1, validation_episodes=1,
                       validation_level="L6", validate_in_background=False,
                       world_model=OnlineWorldModelConfig(batch_episodes=2, updates_per_iteration=1))
    return dataclasses.replace(base, **changes)


def test_stage3_starts_from_the_swingrl_artifact_and_continues_its_schedule(tmp_path):
    trainer = Trainer(_tiny(tmp_path / "run"))
    shipped, world_model, art = load_policy(SHIPPED_CHECKPOINTS / "swingrl")
    assert trainer.curriculum.stage == dataclasses.replace(STAGE3, steps=64) and trainer.curriculum.stage_index == 2
    assert trainer.total_steps == art.metadata["steps"] and trainer.actor.cfg.descent_command
    window = normalise_actor(torch.zeros(1, 8, spaces.OBS_DIM))
    torch.testing.assert_close(trainer.actor.deterministic(window)[:, :3], shipped.deterministic(window), rtol=0.0,
                               atol=1e-8)
    for name, value in world_model.state_dict().items():
        assert torch.equal(trainer.world_model.state_dict()[name], value)
    assert trainer.started_from["steps"] == art.metadata["steps"]


def test_stage3_trains_resumes_bit_for_bit_and_ships_a_reportable_artifact(tmp_path):
    straight = train(_tiny(tmp_path / "straight", max_iterations=2))
    first = _tiny(tmp_path / "resumed", max_iterations=1)
    train(first)
    resumed = train(dataclasses.replace(first, resume=True, max_iterations=2))
    for name in ("actor.pt", "critic.pt", "world_model.pt"):
        assert (straight / name).read_bytes() == (resumed / name).read_bytes(), name
    meta = json.loads((straight / "metadata.json").read_text())
    assert meta["final_stage"] == "stage3-storm" and meta["iterations"] == meta["init_policy"]["iterations"] + 2
    assert meta["init_policy"]["index_sha256"] and meta["gate_history"][0]["stage"] == "stage1"
    rows = [json.loads(r) for r in (straight / "validation.jsonl").read_text().splitlines()]
    assert [r["level"] for r in rows] == ["L6", "L6"]
    agent = make_agent("swingrl-descent", "L6", checkpoint=straight)
    assert isinstance(agent.residual, ResidualPolicy) and agent.residual.network.center[-1] == 0.5
    with pytest.raises(ValueError, match="trained as swingrl-descent"):
        make_agent("swingrl", "L4", checkpoint=straight)
    with pytest.raises(ValueError, match="trained as swingrl"):
        make_agent("swingrl-descent", "L4", checkpoint=SHIPPED_CHECKPOINTS / "swingrl")
    assert reported_as({"method": "swingrl-descent"}) == ("swingrl-descent",)


def test_stage3_refuses_a_start_that_is_not_a_finished_swingrl_policy(tmp_path):
    with pytest.raises(TrainingError, match="not a swingrl policy"):
        Trainer(_tiny(tmp_path / "a", init_policy=SHIPPED_CHECKPOINTS / "residual_rl"))
    with pytest.raises(TrainingError, match="--init-policy"):
        Trainer(_tiny(tmp_path / "b", init_policy=tmp_path / "nothing"))
    damaged = tmp_path / "damaged"
    shutil.copytree(SHIPPED_CHECKPOINTS / "swingrl", damaged)
    (damaged / "actor.pt").write_bytes(b"not a tensor file")
    with pytest.raises(TrainingError, match="--init-policy"):
        Trainer(_tiny(tmp_path / "c", init_policy=damaged))
    assert not (tmp_path / "a").exists()
