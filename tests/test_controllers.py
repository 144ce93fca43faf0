"""Classical controllers, the gate G, the hold-last estimator and the method registry."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from swingrl import spaces
from swingrl.agents.base import Agent, ResidualAction
from swingrl.agents.estimators import HoldLast
from swingrl.agents.methods import make_agent, method_names
from swingrl.agents.mpc import MPC, MPCConfig
from swingrl.agents.prior import AntiSwingPrior, Gate, GateConfig, clip, norm
from swingrl.levels import get_level, with_channel
from swingrl.rollout import play
from swingrl.sim.config import EnvConfig
from swingrl.sim.env import HoistEnv

GATE = GateConfig()
G = Gate.for_env(EnvConfig(), GATE)  # the gate of the default env


def task_state(payload=(0.0, 0.0), payload_vel=(0.0, 0.0), ee=(0.0, 0.0), ee_vel=(0.0, 0.0, 0.0),
               height=0.2) -> np.ndarray:
    """A consistent 15-D task state from payload and end-effector quantities (relative to the target)."""
    s = np.zeros(spaces.STATE_DIM)
    s[spaces.PAYLOAD_OFFSET], s[spaces.EE_OFFSET], s[spaces.EE_VELOCITY] = payload, ee, ee_vel
    s[spaces.SWING_OFFSET] = np.subtract(payload, ee)
    s[spaces.SWING_RATE] = np.subtract(payload_vel, ee_vel[:2])
    s[spaces.HEIGHT_ERROR] = height
    return s


def run_episodes(method: str, level, episodes, env_config: EnvConfig | None = None) -> list[dict]:
    """The final info of each episode played by a fresh agent of ``method``."""
    env = HoistEnv(level, config=env_config)
    agent = make_agent(method, level, env_config=env.config)
    return [play(env, agent, episode, seed=0).infos[-1] for episode in episodes]


# --- closed loop ----------------------------------------------------------------------------------------
def test_prior_seats_strictly_on_l0():
    outcomes = run_episodes("prior", "L0", range(32))
    assert np.mean([o["success_strict"] for o in outcomes]) >= 0.95


@pytest.mark.parametrize("method", ["pid", "mpc"])
def test_baselines_seat_on_l0(method):
    assert all(o["success_strict"] for o in run_episodes(method, "L0", range(3)))


@pytest.mark.parametrize("method", ["pid", "mpc", "prior"])
def test_controllers_recover_a_start_offset(method):
    """L0 starts at rest over the target; the same system from L1's 0–120 mm offsets needs real tracking."""
    level = get_level("L0").replace(name="L0-offset", start_offset=(0.08, 0.12))
    assert all(o["success_strict"] for o in run_episodes(method, level, range(10_000, 10_002)))


# --- the gate G -----------------------------------------------------------------------------------------
def test_gate_saturates_and_never_ascends():
    state, action = task_state(), np.zeros(3)
    for _ in range(10):
        action = G(np.array([5.0, -5.0, 1.0]), state, action)
        assert np.all(np.abs(action[:2]) <= G.max_speed_xy) and action[2] == 0.0
    assert np.allclose(action[:2], [G.max_speed_xy, -G.max_speed_xy])
    for _ in range(10):
        action = G(np.array([0.0, 0.0, -5.0]), state, action)
        assert -GATE.max_descent <= action[2] <= 0.0
    assert action[2] == pytest.approx(-GATE.max_descent)


def test_the_gate_s_scalar_clip_and_norm_give_numpy_s_bits():
    """G runs on plain floats for speed; every episode record depends on it giving NumPy's results exactly."""
    rng = np.random.default_rng(3)
    values = [0.0, -0.0, 0.5, -0.08, 0.08, 1.0, np.inf, -np.inf, np.nan, *rng.uniform(-2.0, 2.0, 500).tolist()]
    for low, high in ((0.0, 1.0), (-0.08, 0.0), (-0.5, 0.5), (-0.0, 0.0)):
        for x in values:
            ours, numpy_s = clip(x, low, high), np.clip(x, low, high)
            assert np.array_equal(ours, numpy_s, equal_nan=True) and np.signbit(ours) == np.signbit(numpy_s), (x, low, high)
    for x, y in rng.normal(size=(2000, 2)).tolist() + [[0.0, -0.0], [3.0, 4.0], [1e-200, 1e-200]]:
        assert norm(x, y).hex() == float(np.linalg.norm([x, y])).hex(), (x, y)


def test_gate_change_per_step_is_bounded():
    rng = np.random.default_rng(0)
    step = np.array(G.max_step)
    for _ in range(200):
        prev = G(rng.uniform(-0.5, 0.5, 3), task_state(height=0.2), np.zeros(3))
        action = G(rng.uniform(-0.5, 0.5, 3), task_state(height=rng.uniform(0, 0.2)), prev)
        assert np.all(np.abs(action - prev) <= step + 1e-12)


def test_descent_is_held_above_the_pins_until_aligned():
    near_pins = GATE.pin_top_height + 0.5 * GATE.hover_height  # below the hold height, above the pin tops
    descend = np.array([0.0, 0.0, -GATE.descent_speed])
    for error in (GATE.align_tolerance * 1.01, 0.01, 0.05):
        misaligned = task_state(payload=(error, 0.0), ee=(error, 0.0), height=near_pins)
        assert G(descend, misaligned, np.zeros(3))[2] == 0.0
    moving = task_state(payload_vel=(GATE.speed_tolerance * 1.01, 0.0), height=near_pins)
    assert G(descend, moving, np.zeros(3))[2] == 0.0
    aligned = task_state(payload=(0.5 * GATE.align_full, 0.0), height=near_pins)
    assert G(descend, aligned, np.zeros(3))[2] == pytest.approx(-GATE.descent_speed)
    high_up = task_state(payload=(0.05, 0.0), height=GATE.pin_top_height + GATE.approach_height + 0.01)
    assert G(descend, high_up, np.zeros(3))[2] == pytest.approx(-GATE.descent_speed)
    inserted = task_state(payload=(0.01, 0.0), height=GATE.pin_top_height - 2 * GATE.inserted_depth)
    assert G(descend, inserted, np.zeros(3))[2] == pytest.approx(-GATE.descent_speed)


def test_prior_gate_is_pure_and_a_residual_cannot_bypass_it():
    env = HoistEnv("L1")
    obs, info = env.reset(seed=0, options={"episode": 3})
    prior = AntiSwingPrior()
    prior.reset(obs)
    state = HoldLast().estimate(obs)
    state[spaces.HEIGHT_ERROR] = GATE.pin_top_height  # at the pin tops, 3 mm or more off target (episode 3)
    assert np.linalg.norm(state[spaces.PAYLOAD_OFFSET]) > GATE.align_tolerance
    before = copy.deepcopy(vars(prior))
    base = prior.target(state, obs)
    residual = np.array([0.05, -0.05, -0.99 * GATE.descent_speed])  # vertical residual bounded below v0
    first, base_action, again = (prior.gate(base + residual, state), prior.gate(base, state),
                                 prior.gate(base + residual, state))
    np.testing.assert_array_equal(first, again)
    assert first[2] == 0.0 and base_action[2] == 0.0
    assert all(np.array_equal(before[k], v) for k, v in vars(prior).items())
    reference = prior.ee_reference.copy()
    prior.commit(first, state)
    np.testing.assert_allclose(prior.ee_reference, reference + prior.control_dt * first[:2])
    np.testing.assert_array_equal(prior.prev_action, first)


def test_the_agent_adds_the_residual_before_the_gate():
    """Paper eq. merge: a = G(u_base + a_res), with G evaluated from the controller state of that step; a residual
    added after the gate would bypass the descent rule and the speed and change limits."""
    env = HoistEnv("L1")
    obs, _ = env.reset(seed=0, options={"episode": 3})
    agent = Agent(HoldLast(), AntiSwingPrior())
    agent.reset(obs)
    near_pins = GATE.pin_top_height + 0.5 * GATE.hover_height
    cases = [  # (state estimate or None: the estimator's, residual)
        (task_state(payload=(0.01, 0.0), ee=(0.01, 0.0), height=near_pins), np.array([0.0, 0.0, -0.03])),  # closed
        (None, np.array([1.0, -1.0, 0.0])),  # far beyond the speed and change limits
        (None, np.array([0.02, 0.01, -0.02])),
        (task_state(payload=(0.02, -0.01), height=near_pins), np.array([-0.5, 0.0, -0.05])),
    ]
    for state, residual in cases:
        step = agent.prepare(obs, state)
        prev = agent.controller.prev_action.copy()
        expected = G(step.target + residual, step.state_estimate, prev)
        assert not np.allclose(expected, step.base_action + residual)  # G binds: the order matters here
        action = agent.finish(ResidualAction(residual))
        np.testing.assert_array_equal(action, expected)
        np.testing.assert_array_equal(agent.last.action, expected)
        np.testing.assert_array_equal(agent.controller.prev_action, expected)  # what was committed
        obs, *_ = env.step(action)


def test_prior_swing_mean_is_a_low_pass_of_the_swing_offset():
    """r̄_ctrl follows a constant swing offset with the time constant swing_mean_time (first-order low-pass)."""
    prior = AntiSwingPrior()
    prior.reset({"proprio": np.zeros(5)})
    state = task_state(payload=(0.02, -0.01))
    for _ in range(30):
        prior.commit(np.zeros(3), state)
    alpha = prior.control_dt / prior.config.swing_mean_time
    np.testing.assert_allclose(prior.swing_mean, np.array([0.02, -0.01]) * (1 - (1 - alpha) ** 30))
    # the swing term uses the offset from that mean: a steady offset stops driving the target as r̄ catches up
    early = AntiSwingPrior()
    early.reset({"proprio": np.zeros(5)})
    c = prior.config
    np.testing.assert_allclose((prior.target(state, {}) - early.target(state, {}))[:2],
                               -c.k_s * prior.swing_mean + c.k_i * prior.integral)


# --- MPC ------------------------------------------------------------------------------------------------
def one_step_optimum(config: MPCConfig, mpc: MPC, x0: np.ndarray, pending: float) -> tuple[float, float]:
    """Horizon 1, one axis: argmin (A x1 + B u)ᵀ Q (A x1 + B u) + w_u u² + w_Δ (u - u_-1)², x1 = A x0 + B u_-1.

    Returns the unconstrained optimum and its clip to the speed and change bounds (a 1-D convex quadratic).
    """
    swing = np.array([1.0, 0.0, -1.0])
    q = np.diag([config.position_weight, config.velocity_weight, 0.0]) + config.swing_weight * np.outer(swing, swing)
    a, b = mpc.A, mpc.B
    x1 = a @ x0 + b * pending
    u = -(b @ q @ a @ x1 - config.input_change_weight * pending) / (
        b @ q @ b + config.input_weight + config.input_change_weight)
    lo = max(-mpc.G.max_speed_xy, pending - mpc.G.max_step[0])
    hi = min(mpc.G.max_speed_xy, pending + mpc.G.max_step[0])
    return float(u), float(np.clip(u, lo, hi))


@pytest.mark.parametrize("swing, pending, active", [
    (0.002, 0.0, None),  # small swing: the optimum lies inside the bounds
    (0.2, 0.0, "change"),  # from rest, the change bound binds first
    (0.2, 0.25, "speed"),  # already fast: the speed bound binds before the change bound
])
def test_mpc_one_step_matches_closed_form(swing, pending, active):
    config = MPCConfig(horizon=1, input_weight=1e-4, input_change_weight=1e-4)  # light input costs: bounds bind
    mpc = MPC(config)
    mpc.reset({})
    mpc.prev_action = np.array([pending, 0.0, 0.0])
    state = task_state(payload=(swing, 0.0), ee=(0.0, 0.0), ee_vel=(pending, 0.0, 0.0))
    plan = mpc.solve(state)
    x0 = np.array([swing, pending, 0.0])  # p_pl, v_pl = ṙ + v_ee, p_ee
    free, clipped = one_step_optimum(config, mpc, x0, pending)
    assert plan[0, 0] == pytest.approx(clipped, abs=1e-4)  # OSQP stops at a 1e-6 dual residual; Hessian ≈ 0.02
    assert plan[0, 1] == pytest.approx(0.0, abs=1e-4)  # the y axis is at rest on target
    speed, change = mpc.G.max_speed_xy, mpc.G.max_step[0]
    if active is None:
        assert free == pytest.approx(clipped)
    else:
        assert free > clipped
        assert clipped == pytest.approx(pending + change if active == "change" else speed)


def test_mpc_plan_respects_its_constraints():
    mpc, rng = MPC(), np.random.default_rng(1)
    speed, change = mpc.G.max_speed_xy, mpc.G.max_step[0]
    mpc.reset({})
    for _ in range(20):
        mpc.prev_action = np.array([*rng.uniform(-speed, speed, 2), 0.0])
        plan = mpc.solve(task_state(payload=rng.uniform(-0.3, 0.3, 2), payload_vel=rng.uniform(-0.3, 0.3, 2),
                                    ee=rng.uniform(-0.3, 0.3, 2)))
        steps = np.diff(np.vstack([mpc.prev_action[:2], plan]), axis=0)
        assert np.all(np.abs(plan) <= speed + 1e-5) and np.all(np.abs(steps) <= change + 1e-5)


def test_mpc_episode_does_not_depend_on_the_previous_one():
    """Solver warm starts must not leak across episodes (evaluation resumes in any order)."""
    level = get_level("L0").replace(name="L0-offset", start_offset=(0.08, 0.12))
    env, agent = HoistEnv(level), make_agent("mpc", level)

    def actions(episode, steps=20):
        obs, _ = env.reset(seed=0, options={"episode": episode})
        agent.reset(obs)
        out = []
        for _ in range(steps):
            out.append(agent.act(obs))
            obs, *_ = env.step(out[-1])
        return np.array(out)

    first = actions(10_000)
    actions(10_001)
    np.testing.assert_array_equal(actions(10_000), first)


# --- HoldLast -------------------------------------------------------------------------------------------
def test_hold_last_passes_a_fresh_packet_and_replaces_proprio():
    env = HoistEnv("L1")  # exact sensing: a zero-age packet is the true state
    obs, info = env.reset(seed=0, options={"episode": 5})
    assert obs["observation_age"][0] == 0
    np.testing.assert_allclose(HoldLast().estimate(obs), info["state"])
    packet = info["state"].copy()
    proprio = np.array([0.03, -0.02, 0.1, 0.0, -0.04])  # the end-effector has moved since the capture
    estimate = HoldLast().estimate(dict(obs, packet=packet, proprio=proprio))
    np.testing.assert_allclose(estimate[spaces.PROPRIO], proprio)
    for camera_only in (spaces.HEIGHT_ERROR, spaces.PAYLOAD_VZ, spaces.PAYLOAD_OFFSET, spaces.TILT, spaces.YAW):
        np.testing.assert_array_equal(estimate[camera_only], packet[camera_only])
    np.testing.assert_allclose(estimate[spaces.SWING_OFFSET], packet[spaces.PAYLOAD_OFFSET] - proprio[:2])
    payload_vel = packet[spaces.SWING_RATE] + packet[spaces.EE_VELOCITY][:2]
    np.testing.assert_allclose(estimate[spaces.SWING_RATE], payload_vel - proprio[2:4])


def test_hold_last_holds_the_newest_packet_through_losses():
    level = with_channel(get_level("L1"), delay=0, loss_rate=0.5)  # no noise on L1's channel
    env, estimator = HoistEnv(level), HoldLast()
    obs, info = env.reset(seed=0, options={"episode": 0})
    estimator.reset(obs)
    true_states, held = [info["state"]], 0
    for _ in range(40):
        obs, _, _, _, info = env.step(np.array([0.05, 0.0, 0.0]))
        true_states.append(info["state"])
        estimate = estimator.estimate(obs)
        captured = true_states[int(obs["capture_step"][0])]
        np.testing.assert_allclose(estimate[spaces.PAYLOAD_OFFSET], captured[spaces.PAYLOAD_OFFSET])
        np.testing.assert_allclose(estimate[spaces.PROPRIO], info["state"][spaces.PROPRIO])
        held += obs["observation_age"][0] > 0
    assert held > 5  # the loss process did drop frames


# --- registry -------------------------------------------------------------------------------------------
def test_registry_builds_the_classical_methods_and_rejects_unknown_names():
    assert {"pid", "mpc", "prior"} <= set(method_names())
    with pytest.raises(ValueError, match="valid methods are pid, mpc, prior"):
        make_agent("lqr", "L0")
    with pytest.raises(ValueError, match="no learned parts"):
        make_agent("prior", "L0", checkpoint="checkpoints/x")


def test_configs_are_frozen():
    """Every configuration is a frozen value: no field of any of them can be changed after construction, and
    every nested configuration is frozen too (a mutable default would be shared by every instance)."""
    from swingrl.agents.pid import PIDConfig
    from swingrl.agents.prior import PriorConfig
    from swingrl.agents.world_model import Normalisation, WorldModelConfig
    from swingrl.levels import LEVELS, ChannelSpec
    from swingrl.rl.wm_train import TrainWMConfig, UpdateConfig
    from swingrl.sim import config as sim_config
    from swingrl.sim.geometry import Geometry, PhysicalParams
    from swingrl.wm_data import CollectConfig

    configs = [EnvConfig(), sim_config.ActuationLimits(), sim_config.OutcomeConfig(), sim_config.RewardConfig(),
               sim_config.PhysicsOptions(), GATE, G, PriorConfig(), PIDConfig(), MPCConfig(), WorldModelConfig(),
               Normalisation(), UpdateConfig(), CollectConfig(), TrainWMConfig(), Geometry(), PhysicalParams(),
               ChannelSpec(), *LEVELS.values()]
    seen = set()
    while configs:
        config = configs.pop()
        if id(config) in seen:
            continue
        seen.add(id(config))
        assert dataclasses.is_dataclass(config) and type(config).__dataclass_params__.frozen, type(config)
        for f in dataclasses.fields(config):
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(config, f.name, getattr(config, f.name))
            value = getattr(config, f.name)
            assert not isinstance(value, (list, dict, set, np.ndarray)), (type(config).__name__, f.name)
            if dataclasses.is_dataclass(value):
                configs.append(value)
    assert len(seen) > 25


# --- the env's configuration reaches every agent ----------------------------------------------------------
FAST = EnvConfig(control_dt=0.06, episode_steps=500)  # 16.7 Hz (a multiple of the 4 ms physics step)


@pytest.mark.parametrize("method", ["pid", "mpc", "prior"])
def test_a_non_default_control_period_reaches_every_controller(method):
    controller = make_agent(method, "L1", env_config=FAST).controller
    assert controller.control_dt == FAST.control_dt
    np.testing.assert_allclose(controller.G.max_step, FAST.limits.max_accel * FAST.control_dt)
    assert controller.G.max_speed_xy == FAST.limits.max_speed_xy
    if method == "mpc":
        np.testing.assert_allclose(controller.A, mpc_model(FAST.control_dt)[0])
    else:  # the prior's integrals and reference advance by the env's period
        obs, _ = HoistEnv("L1", config=FAST).reset(seed=0, options={"episode": 0})
        controller.reset(obs)
        state = HoldLast().estimate(obs)
        reference = controller.ee_reference.copy()
        controller.commit(np.array([0.1, -0.2, 0.0]), state)
        np.testing.assert_allclose(controller.ee_reference, reference + FAST.control_dt * np.array([0.1, -0.2]))
        np.testing.assert_allclose(controller.integral, FAST.control_dt * -state[spaces.PAYLOAD_OFFSET])


def mpc_model(dt):
    from swingrl.agents.mpc import pendulum_axis_model

    return pendulum_axis_model(MPCConfig().cable_length, dt)


def test_a_non_default_control_period_reaches_the_world_model(tmp_path):
    import torch

    from swingrl.agents.world_model import WorldModelConfig
    from swingrl.rl.world_model_network import WorldModel, save_artifact

    with pytest.raises(ValueError, match="control period of 0.1 s"):  # the shipped model is a 10 Hz model
        make_agent("prior-wm", "L4", env_config=FAST)
    torch.manual_seed(0)
    save_artifact(tmp_path / "wm20", WorldModel(WorldModelConfig(hidden_size=8, control_dt=0.06)), {}, {})
    agent = make_agent("prior-wm", "L4", tmp_path / "wm20", env_config=FAST)
    assert agent.controller.control_dt == FAST.control_dt
    net = agent.estimator._net
    assert net.transition[spaces.SWING_OFFSET.start, spaces.SWING_RATE.start] == FAST.control_dt


def test_controllers_seat_at_a_faster_control_rate():
    level = get_level("L0").replace(name="L0-offset", start_offset=(0.08, 0.12))
    for method in ("pid", "mpc", "prior"):
        assert all(o["success_strict"] for o in run_episodes(method, level, [10_000], env_config=FAST)), method
