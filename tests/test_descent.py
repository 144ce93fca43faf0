"""swingrl-descent (beyond the paper): a learned descent command that the envelope's gate obeys only inside its safety
envelope, the actor that carries it, and the curriculum's stage 3 that trains it from the swingrl artifact to L6
Storm."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from swingrl import spaces
from swingrl.agents.base import Agent, ResidualAction
from swingrl.agents.descent import (DescentEnvelope, DescentPhase, EnvelopeController, EnvelopeGate,
                                    envelope_descent_factor)
from swingrl.agents.estimators import HoldLast
from swingrl.agents.methods import SHIPPED_CHECKPOINTS, make_agent, reported_as
from swingrl.agents.prior import AntiSwingPrior, Gate, GateConfig, PriorConfig, descent_factor
from swingrl.agents.residual import PolicyConfig, ResidualPolicy
from swingrl.rl.actor import ResidualActor, load_trained_policy, normalise_actor, numpy_actor, with_descent_command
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
ENVELOPE = DescentEnvelope()
HOVER = ENVELOPE.hover_height


def factor(state, command):
    return envelope_descent_factor(RULE, ENVELOPE, state, command)


def test_a_command_opens_the_gate_only_where_the_forecast_stays_inside_the_clearance():
    limit = ENVELOPE.clearance - ENVELOPE.margin
    hover = _state(HOVER, offset=(0.004, 0.0), velocity=(0.03, 0.0))  # G itself holds (too fast)
    assert descent_factor(RULE, hover) == 0.0
    # the forecast 4 mm + 30 mm/s · 0.4 s = 16 mm leaves the clearance: the command cannot open the gate
    assert factor(hover, 1.0) == 0.0
    # moving towards the centre: 4 mm → −8 mm at the end of the forecast is outside too; a slower one is inside
    inward = _state(HOVER, offset=(0.004, 0.0), velocity=(-0.03, 0.0))
    assert factor(inward, 1.0) == 0.0
    slow = _state(HOVER, offset=(0.004, 0.0), velocity=(-0.01, 0.0))  # 4 → 0 mm, speed 10 mm/s
    assert descent_factor(RULE, slow) < 1.0 and factor(slow, 1.0) == 1.0
    assert factor(slow, 0.3) == pytest.approx(max(descent_factor(RULE, slow, HOVER), 0.3))
    # the ends of the forecast bound it: just inside and just outside the limit
    edge = limit - 1e-6
    assert factor(_state(HOVER, offset=(edge, 0.0), velocity=(0.02, 0.0)), 1.0) < 1.0
    assert ENVELOPE.opens(edge, 0.0, 0.0, 0.0) and not ENVELOPE.opens(limit + 1e-6, 0.0, 0.0, 0.0)
    assert ENVELOPE.forecast_offset(0.004, 0.0, -0.03, 0.0) == pytest.approx(0.008)
    # the same test below the pin tops
    off = _state(-0.002, offset=(0.009, 0.0), velocity=(0.05, 0.0))
    assert factor(off, 0.7) == descent_factor(RULE, off) == 0.0
    assert factor(_state(-0.002, offset=(0.001, 0.0), velocity=(0.005, 0.0)), 0.7) >= 0.7
    # above the approach height G descends at full speed whatever the command
    assert factor(_state(RULE.approach_height + 0.01, offset=(0.05, 0.0)), 0.0) == 1.0


@pytest.mark.parametrize("height", [0.008, 0.010, 0.014, 0.020, 0.030])
def test_under_a_command_the_descent_factor_ramps_from_the_envelopes_hover_height_not_gs(height):
    """Misaligned and outside the envelope, only the height lets G descend: from the envelope's 5 mm hover height
    under a command, from G's own 15 mm without one (at 5 mm both give 0, so test the heights between)."""
    far = _state(height, offset=(0.05, 0.0))  # 50 mm off: no alignment, the forecast far outside the clearance
    ramp = (RULE.approach_height - HOVER)
    assert factor(far, 1.0) == pytest.approx(min(max((height - HOVER) / ramp, 0.0), 1.0))
    own = (RULE.approach_height - RULE.hover_height)
    assert descent_factor(RULE, far) == pytest.approx(min(max((height - RULE.hover_height) / own, 0.0), 1.0))
    assert HOVER < RULE.hover_height < RULE.approach_height


PATIENT = int(np.ceil(ENVELOPE.patience / EnvConfig().control_dt)) + 1  # steps below the approach height by then
GATE = EnvelopeGate.for_env(EnvConfig(), RULE, ENVELOPE)
PAPER = Gate.for_env(EnvConfig(), RULE)


def _run(target, command, states, steps: int = 0, waited: int = PATIENT):
    """The envelope gate's commands and committed-descent steps over a sequence of states, the previous command fed
    back; the payload has waited ``waited`` steps below the approach height before."""
    prev, out, phase = np.zeros(3), [], DescentPhase(waited, steps)
    for state in states:
        prev, phase = GATE(np.asarray(target, dtype=float), command, state, prev, phase)
        out.append((prev.copy(), phase.descending))
    return out


def test_a_committed_descent_starts_on_the_command_runs_at_its_speed_and_turns_back_when_the_payload_heads_off():
    sz = PAPER.max_step[2]
    still = _state(HOVER, offset=(0.001, 0.0))
    prior = [0.0, 0.0, -RULE.descent_speed]
    # c ≤ ½ never starts one; c > ½ in an open forecast does, and the command ramps to the envelope's speed
    assert all(steps == 0 for _, steps in _run(prior, 0.5, [still] * 5))
    run = _run(prior, 0.9, [still] * 5)
    assert [steps for _, steps in run] == [1, 2, 3, 4, 5]
    assert sz < ENVELOPE.descent_speed < 2 * sz
    assert [a[2] for a, _ in run] == pytest.approx([-sz] + [-ENVELOPE.descent_speed] * 4)
    # not from below the pin tops, nor with the forecast outside
    assert _run(prior, 0.9, [_state(-0.001, offset=(0.001, 0.0))])[0][1] == 0
    assert _run(prior, 0.9, [_state(HOVER, offset=(0.005, 0.0), velocity=(0.01, 0.0))])[0][1] == 0
    # under way, the hysteresis keeps it going up to clearance + slack; beyond, above the pins' entry, it turns back
    inside = ENVELOPE.clearance + ENVELOPE.abort_slack - 1e-4
    assert _run(prior, 0.9, [_state(0.002, offset=(inside, 0.0))], steps=2)[0][1] == 3
    assert _run(prior, 0.9, [_state(0.002, offset=(inside + 2e-4, 0.0))], steps=2)[0][1] == 0
    # … but not once the pins are in
    assert _run(prior, 0.9, [_state(-0.006, offset=(inside + 2e-4, 0.0))], steps=2)[0][1] == 3
    # above the approach height there is nothing to commit to: G, bit for bit
    high = _state(RULE.approach_height + 0.001, offset=(0.001, 0.0))
    assert _run(prior, 0.9, [high], steps=3)[0][1] == 0
    assert np.array_equal(GATE(np.array(prior), 0.9, high, np.zeros(3))[0], PAPER(np.array(prior), high, np.zeros(3)))


def test_for_its_patience_below_the_approach_height_the_gate_is_the_papers_and_ignores_the_command():
    rng = np.random.default_rng(1)
    states = [_state(rng.uniform(-0.004, RULE.approach_height), rng.uniform(-0.006, 0.006, 2),
                     rng.uniform(-0.02, 0.02, 2)) for _ in range(PATIENT + 5)]
    prev, phase = np.zeros(3), DescentPhase()
    for k, state in enumerate(states):
        target = np.array([0.01, -0.01, -RULE.descent_speed])
        action, phase = GATE(target, 0.99, state, prev, phase)
        assert phase.waited == k + 1
        if k + 1 < PATIENT - 1:  # still waiting: exactly the paper's G, whatever the command
            assert np.array_equal(action, PAPER(target, state, prev)) and phase.descending == 0
        prev = action
    # leaving the approach zone starts the wait afresh
    _, phase = GATE(np.zeros(3), 0.9, _state(RULE.approach_height + 0.01), prev, phase)
    assert phase == DescentPhase()


def test_the_hold_climbs_back_to_the_hover_height_only_where_G_would_not_descend():
    low = _state(0.001, offset=(0.006, 0.0))  # misaligned, below the hover height, command closed
    (a, steps), = _run([0.0, 0.0, -RULE.descent_speed], 0.0, [low])
    assert steps == 0 and a[2] == pytest.approx(ENVELOPE.hold_gain * (HOVER - 0.001))
    # where G itself descends (aligned and still) the hold does not hold it back
    aligned = _state(0.001, offset=(0.0, 0.0))
    assert _run([0.0, 0.0, -RULE.descent_speed], 0.0, [aligned])[0][0][2] < 0.0


def test_the_command_never_exceeds_Gs_bounds_and_a_velocity_target_is_the_papers_G():
    rng = np.random.default_rng(0)
    for _ in range(300):
        state = _state(rng.uniform(-0.006, 0.06), rng.uniform(-0.02, 0.02, 2), rng.uniform(-0.05, 0.05, 2))
        target, prev = rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.1, 0.1, 3)
        command, steps = rng.uniform(0.0, 1.0), int(rng.integers(0, 4))
        a, _ = GATE(target, command, state, prev, DescentPhase(int(rng.integers(0, 60)), steps))
        z_target = (a[2] - prev[2])  # within the change bound, and the target itself is within G's speed bounds
        assert abs(z_target) <= PAPER.max_step[2] + 1e-12
        assert np.allclose(np.abs(a[:2] - prev[:2]) <= np.array(PAPER.max_step[:2]) + 1e-12, True)
        if a[2] > max(prev[2], 0.0) + 1e-12:  # it rose above both the previous command and zero: only the hold
            assert state[spaces.HEIGHT_ERROR] - PIN_TOP < HOVER
        assert a[2] >= min(prev[2], -ENVELOPE.descent_speed) - 1e-12
        # without a command, the controller with the envelope is the paper's G, and its wait starts afresh
        controller = EnvelopeController(AntiSwingPrior(PriorConfig()), ENVELOPE)
        controller.controller.prev_action = prev
        controller.phase = DescentPhase(50, steps)
        assert np.array_equal(controller.gate(target, state), PAPER(target, state, prev))
        assert controller._gated_phase == DescentPhase()
    with pytest.raises(ValueError, match="3 entries"):
        PAPER(np.zeros(4), _state(HOVER), np.zeros(3))
    with pytest.raises(ValueError, match="exceeds G's bound"):
        EnvelopeGate.for_env(EnvConfig(), RULE, DescentEnvelope(descent_speed=0.1))


def test_an_agent_passes_the_command_to_the_envelope_keeps_the_velocity_residual_in_o_t_and_commits_the_descent():
    from swingrl.sim.env import HoistEnv

    env = HoistEnv(LEVELS["L1"])
    obs, _ = env.reset(options={"episode": 10_000})
    agents = [Agent(HoldLast(), EnvelopeController(AntiSwingPrior(PriorConfig(), env=env.config))),
              Agent(HoldLast(), AntiSwingPrior(PriorConfig(), env=env.config))]
    for agent in agents:
        agent.reset(obs)
        agent.prepare(obs)
    with_command = agents[0].finish(ResidualAction([0.01, -0.02, 0.0], 0.0))
    without = agents[1].finish(ResidualAction([0.01, -0.02, 0.0]))
    assert np.array_equal(with_command, without)  # far above the pins: the paper's merge
    assert agents[0].last.residual.descent_command == 0.0
    step = agents[0].prepare(obs)
    assert np.array_equal(step.actor_observation[spaces.OBS_PREV_RESIDUAL], [0.01, -0.02, 0.0])
    with pytest.raises(TypeError, match="ResidualAction"):
        agents[0].finish(np.zeros(3))
    with pytest.raises(ValueError, match="3 entries"):
        ResidualAction(np.zeros(4))
    with pytest.raises(ValueError, match="outputs 4 entries"):
        ResidualAction.from_output(np.zeros(3), descent_command=True)
    # the paper's controller has no envelope: it refuses a descent command rather than ignore it
    agents[1].prepare(obs)
    with pytest.raises(ValueError, match="descent envelope"):
        agents[1].finish(ResidualAction(np.zeros(3), 0.9))
    # the envelope commits the descent of the command it executed, and its state carries it
    controller = EnvelopeController(AntiSwingPrior(PriorConfig(), env=env.config))
    controller.reset(obs)
    still = _state(HOVER, offset=(0.001, 0.0))
    target = np.array([0.0, 0.0, -RULE.descent_speed])
    for _ in range(PATIENT):
        action = controller.gate(target, still, 0.1)  # c < ½: waits
        controller.commit(action, still)
    assert controller.phase == DescentPhase(PATIENT, 0)
    controller.gate(target, still)  # a velocity target (a_base) …
    assert controller._gated_phase == DescentPhase()
    action = controller.gate(target, still, 0.9)  # … then the executed one
    controller.commit(action, still)
    assert controller.phase == DescentPhase(PATIENT + 1, 1)
    copy = EnvelopeController(AntiSwingPrior(PriorConfig(), env=env.config))
    copy.load_state_dict(controller.state_dict())
    assert copy.phase == controller.phase
    assert np.array_equal(copy.controller.prev_action, controller.controller.prev_action)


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
    np.testing.assert_allclose(numpy_actor(wide).deterministic(window.numpy()), widened.numpy(),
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
    shipped, world_model, art = load_trained_policy(SHIPPED_CHECKPOINTS / "swingrl")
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
