"""HoistEnv / HoistVectorEnv: seating, outcome, determinism, bad input, Gymnasium compliance."""

import ctypes.util

import gymnasium as gym
import numpy as np
import pytest

import swingrl  # noqa: F401  (registers the environments)
from swingrl import spaces
from swingrl.levels import LEVELS, get_level
from swingrl.sim import scenario as scenario_lib
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv
from swingrl.sim.scenario import StartPose
from swingrl.sim.vector import HoistVectorEnv

from helpers import assert_independent_of_numpy_simd_dispatch, calm, descend, run


def _offset_start(dx: float) -> StartPose:
    return StartPose(ee_offset=(dx, 0.0), swing_tilt=0.0, swing_velocity=(0.0, 0.0), tilt_direction=0.0)


def test_aligned_descent_is_strict_success():
    env = HoistEnv("L1")
    infos, info = run(env, calm("L1"), descend())
    assert info["success_strict"] and info["success_broad"] and info["failure"] is None
    assert not any(i["premature_contact"] for i in infos)


def test_offset_beyond_clearance_is_not_a_success():
    clearance = get_level("L1").clearance
    env = HoistEnv("L1")
    _, info = run(env, calm("L1", start=_offset_start(1.5 * clearance)), descend())
    assert not info["success_broad"] and not info["success_strict"]
    assert info["failure"] == "resting_on_pin"


def test_touching_a_pin_top_keeps_broad_but_loses_strict_success():
    clearance = get_level("L1").clearance
    env = HoistEnv("L1")
    phase = {"touched_at": None}

    def policy(state, info):
        t = info["step"]
        if phase["touched_at"] is None:
            if info["premature_contact"]:
                phase["touched_at"] = t
            return np.array([0.0, 0.0, -0.05])
        if t < phase["touched_at"] + 6:  # lift off the pin top
            return np.array([0.0, 0.0, 0.05])
        e = -state[spaces.PAYLOAD_OFFSET]
        aligned = np.linalg.norm(e) < 0.003
        return np.array([*(1.0 * e - 0.5 * state[spaces.SWING_RATE]), -0.05 if aligned else 0.0])

    infos, info = run(env, calm("L1", start=_offset_start(1.5 * clearance)), policy)
    assert phase["touched_at"] is not None
    assert info["success_broad"] and not info["success_strict"]


def test_same_key_gives_bit_identical_trajectories_and_other_episodes_differ():
    def trajectory(episode):
        env = HoistEnv("L4")
        obs, info = env.reset(seed=11, options={"episode": episode})
        out = [np.concatenate([obs["packet"], info["state"], [0.0]])]
        for k in range(25):
            obs, r, term, trunc, info = env.step(np.array([0.1 * np.sin(k / 3), 0.05, -0.02]))
            out.append(np.concatenate([obs["packet"], info["state"], [r]]))
            if term or trunc:
                break
        return np.array(out)

    a, b, c = trajectory(9), trajectory(9), trajectory(10)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)



_TRAJECTORY_DIGEST = """
import hashlib, numpy as np
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv
digest = hashlib.sha256()
for level, episode in (("L4", 3), ("L3", 5)):
    env = HoistEnv(level)
    obs, info = env.reset(seed=0, options={"episode": episode})
    for k in range(40):
        obs, reward, term, trunc, info = env.step([0.1 * np.sin(k / 5), 0.05, -0.02])
        digest.update(np.concatenate([obs["packet"], info["state"],
                                      [reward, info["swing_angle"], info["swing_energy"]]]).tobytes())
print(digest.hexdigest())
"""


def test_episodes_do_not_depend_on_numpys_simd_dispatch():
    """NumPy picks SIMD kernels by CPU, and its AVX-512 arcsin/arctan2 differ from the others in the last bit;
    an episode must be the same on every machine, so the env's trigonometry may not go through them."""
    assert_independent_of_numpy_simd_dispatch(_TRAJECTORY_DIGEST)


@pytest.mark.parametrize("end_effector", ["gantry", "iiwa14"])
def test_a_kept_rig_compiles_the_model_a_fresh_spec_compiles_byte_for_byte(end_effector):
    """build_model re-applies each episode's parameters to one kept spec per structure; whatever parameters it
    held before, the compiled model must be the fresh spec's, byte for byte (ids, masses, inertias, keyframe)."""
    import mujoco

    from swingrl.sim.geometry import PhysicalParams
    from swingrl.sim.model import build_model, build_spec

    def saved(model):
        buffer = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
        mujoco.mj_saveModel(model, None, buffer)
        return buffer.tobytes()

    params = [scenario_lib.sample(get_level(name), episode, 0).physical
              for name in ("L4", "L0", "L2", "L5", "L1") for episode in (3, 10007)]  # L0: stiff cables
    params += [PhysicalParams(cable_links=10, cable_length=0.45, payload_mass=6.5, damping_scale=2.0,
                              clearance=0.01), PhysicalParams()]
    models = [saved(build_model(p, end_effector=end_effector)) for p in params]
    assert len(set(models)) > 5  # the parameters do change the model
    for p, model in zip(params, models):
        assert model == saved(build_spec(p, end_effector=end_effector).compile()), p


def test_scenarios_respect_the_level_ranges():
    for name in ("L1", "L2", "L3", "L4"):
        level = get_level(name)
        for episode in range(40):
            s = scenario_lib.sample(level, episode)
            assert level.cable_length[0] <= s.physical.cable_length <= level.cable_length[1]
            assert level.payload_mass[0] <= s.physical.payload_mass <= level.payload_mass[1]
            assert level.wind_speed[0] <= s.wind.mean_speed <= level.wind_speed[1]
            assert np.hypot(*s.start.ee_offset) <= level.start_offset[1] + 1e-12
            assert np.hypot(*s.start.swing_velocity) <= level.start_speed[1] + 1e-12
            assert s.channel.delay in level.channel.delays
            assert 0.8 <= s.physical.damping_scale <= 1.2 and 0.9 <= s.physical.link_mass_scale <= 1.1


def test_episodes_of_a_level_draw_their_own_physics_start_and_channel():
    """Paired across levels, but different from episode to episode: no draw may be shared by every episode."""
    draws = {k: [] for k in ("length", "mass", "damping", "wind", "offset", "delay", "loss")}
    for episode in range(40):
        s = scenario_lib.sample("L4", episode)
        for key, value in (("length", s.physical.cable_length), ("mass", s.physical.payload_mass),
                           ("damping", s.physical.damping_scale), ("wind", s.wind.mean_speed),
                           ("offset", s.start.ee_offset[0]), ("delay", s.channel.delay),
                           ("loss", s.channel_draws.capture.tobytes())):
            draws[key].append(value)
    for key, values in draws.items():
        assert len(set(values)) >= (3 if key == "delay" else 35), key
    level = get_level("L4")
    lengths = np.array(draws["length"])
    assert lengths.std() > 0.2 * (level.cable_length[1] - level.cable_length[0])  # spread over the band


def test_commands_execute_one_control_period_late():
    """One period of actuation latency: the end-effector does not move during the step a command is given."""
    env = HoistEnv("L1")
    env.reset(options={"scenario": calm("L1")})
    command = np.array([0.06, -0.04, 0.0])
    _, _, _, _, info = env.step(command)
    assert np.abs(info["state"][spaces.EE_VELOCITY]).max() < 1e-3  # the command is still in the queue
    _, _, _, _, info = env.step(np.zeros(3))
    np.testing.assert_allclose(info["state"][spaces.EE_VELOCITY][:2], command[:2], atol=3e-3)  # now executed
    for _ in range(3):
        _, _, _, _, info = env.step(np.zeros(3))
    assert np.abs(info["state"][spaces.EE_VELOCITY]).max() < 3e-3  # the zero commands follow, one period late


def test_gusts_drift_speed_and_direction_within_the_papers_bands():
    """Sec. IV-A: the speed drifts by up to max(0.5 m/s, 15 % of the mean), the direction by up to ±0.35 rad, each
    the mean of two sinusoids of 4–20 s periods: over a 60 s episode both must move, and stay in their bands."""
    for episode in range(3):
        s = scenario_lib.sample("L4", episode, horizon=600)
        w = s.wind
        assert w.gusts and 4.0 <= w.mean_speed  # L4's band
        speed = np.linalg.norm(s.wind_xy, axis=1)
        amp = max(0.5, 0.15 * w.mean_speed)
        assert np.all(np.abs(speed - w.mean_speed) <= amp + 1e-9)
        assert np.ptp(speed) > 0.5 * amp  # it does drift
        heading = np.arctan2(s.wind_xy[:, 1], s.wind_xy[:, 0])
        drift = np.angle(np.exp(1j * (heading - w.direction)))  # wrapped to (-π, π]
        assert np.all(np.abs(drift) <= 0.35 + 1e-9)
        assert np.ptp(drift) > 0.35, np.ptp(drift)  # the direction moves too, not only the speed
        for f, p in zip(w.speed_frequencies + w.direction_frequencies, w.speed_phases + w.direction_phases):
            assert 1 / 20 <= f <= 1 / 4 and 0 <= p < 2 * np.pi
        t = 0.1 * np.arange(601)
        law = [0.5 * (np.sin(2 * np.pi * f0 * t + p0) + np.sin(2 * np.pi * f1 * t + p1))
               for (f0, f1), (p0, p1) in ((w.speed_frequencies, w.speed_phases),
                                          (w.direction_frequencies, w.direction_phases))]
        np.testing.assert_allclose(speed, w.mean_speed + amp * law[0], atol=1e-9)
        np.testing.assert_allclose(drift, 0.35 * law[1], atol=1e-9)
    calm_wind = scenario_lib.sample("L1", 0, horizon=600)  # no gusts: the mean wind, constant
    assert np.ptp(calm_wind.wind_xy, axis=0).max() == 0.0


def test_the_env_feeds_the_gust_series_to_the_physics_and_the_context():
    env = HoistEnv("L4", config=EnvConfig(episode_steps=30))
    obs, _ = env.reset(seed=0, options={"episode": 2})
    series = env.scenario.wind_xy
    np.testing.assert_array_equal(obs["context"][2:], series[0])
    for t in range(1, 20):  # step t runs under the wind of period t - 1; ξ then shows the wind of step t
        obs, *_ = env.step(np.zeros(3))
        np.testing.assert_array_equal(obs["context"][2:], series[t])
        np.testing.assert_array_equal(env.core.models[0].opt.wind[:2], series[t - 1])


def test_bad_actions_raise_clear_errors():
    env = HoistEnv("L0")
    env.reset(seed=0, options={"episode": 0})
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="numeric"):
        env.step(["a", "b", "c"])


def test_out_of_range_actions_are_clipped_to_the_limits():
    env = HoistEnv("L0")
    env.reset(seed=0, options={"episode": 0})
    limits = env.config.limits
    info = None
    for _ in range(12):
        _, _, term, trunc, info = env.step(np.array([10.0, -10.0, 10.0]))
        assert not (term and info["failure"] == "simulator_unstable")
    v = info["state"][spaces.EE_VELOCITY]
    assert np.all(np.abs(v) <= limits.max_speed * 1.02)
    assert abs(v[0]) > 0.9 * limits.max_speed_xy  # it did reach the (clipped) limit


def test_hovering_until_the_horizon_is_a_timeout_truncation():
    env = HoistEnv("L1", config=EnvConfig(episode_steps=15))
    infos, info = run(env, calm("L1"), lambda s, i: np.zeros(3))
    assert len(infos) == 15 and info["failure"] == "timeout"
    assert not info["success_broad"] and not info["success_strict"]


ENDINGS = {"timeout": lambda s, i: np.zeros(3), "seated": lambda s, i: np.array([0.0, 0.0, -0.05]),
           "workspace_exit": lambda s, i: np.array([0.3, 0.0, 0.0])}
HORIZON = 50  # > the 41 steps of the seating, the 23 of the exit


def test_a_timeout_is_truncated_not_terminated_and_a_seating_or_failure_terminated_in_the_single_env():
    """Gymnasium's contract, which the trainer's bootstrap relies on: the horizon truncates (the future is unknown),
    a seating or a failure terminates (nothing follows)."""
    for ending, policy in ENDINGS.items():
        env = HoistEnv("L1", config=EnvConfig(episode_steps=HORIZON))
        _, info = env.reset(options={"scenario": calm("L1")})
        for t in range(1, HORIZON + 1):
            _, _, terminated, truncated, info = env.step(policy(info["state"], info))
            if terminated or truncated:
                break
        assert (info["failure"] or "seated") == ending
        assert (terminated, truncated) == ((False, True) if ending == "timeout" else (True, False)), ending
        assert (t == HORIZON) == (ending == "timeout")


def test_a_timeout_is_truncated_not_terminated_and_a_seating_or_failure_terminated_in_the_vector_env():
    env = HoistVectorEnv("L1", num_envs=3, config=EnvConfig(episode_steps=HORIZON))
    env.reset(seed=0)
    env.core.reset([0, 1, 2], [calm("L1")] * 3)  # the vector env plays no hand-made scenario: its core does
    policies = list(ENDINGS.values())
    ended = {}
    for t in range(1, HORIZON + 1):
        actions = np.stack([p(env.core.state[i], None) for i, p in enumerate(policies)])
        _, _, terminated, truncated, infos = env.step(actions)
        assert terminated.dtype == truncated.dtype == bool
        for i in np.flatnonzero(terminated | truncated):
            if i not in ended:
                ended[i] = (infos["final_info"]["failure"][i] or "seated", terminated[i], truncated[i], t)
    assert ended[0] == ("timeout", False, True, HORIZON)
    assert ended[1][:3] == ("seated", True, False) and ended[2][:3] == ("workspace_exit", True, False)


def test_leaving_the_workspace_ends_the_episode():
    env = HoistEnv("L1")
    infos, info = run(env, calm("L1"), lambda s, i: np.array([0.3, 0.0, 0.0]))
    assert info["failure"] == "workspace_exit"
    assert abs(info["state"][spaces.EE_OFFSET][0]) > env.config.outcome.workspace_radius - 0.05
    assert len(infos) < 40  # 0.6 m at 0.3 m/s


def test_lowering_onto_a_payload_held_up_by_the_pins_slackens_the_cables():
    """The payload rests on the pin tops (1.5x clearance off); driving on down is a slack-cable exit."""
    env = HoistEnv("L1")
    start = _offset_start(1.5 * get_level("L1").clearance)
    infos, info = run(env, calm("L1", start=start), descend(-0.15))
    assert info["failure"] == "workspace_exit"
    assert infos[-1]["premature_contact"]
    payload_dist = np.hypot(*info["state"][spaces.PAYLOAD_OFFSET])
    assert payload_dist < env.config.outcome.workspace_radius  # not a horizontal exit


def test_unknown_level_lists_valid_levels():
    with pytest.raises(ValueError, match="L0, L1, L2, L3, L4, L5"):
        HoistEnv("L9")
    with pytest.raises(ValueError, match="unknown reset options"):
        HoistEnv("L0").reset(options={"episdoe": 3})


def test_simulator_blow_up_ends_the_episode_cleanly():
    env = HoistEnv("L1")
    env.reset(seed=0, options={"episode": 2})
    env.step(np.zeros(3))
    env.core.set_joint_state(0, qvel=np.full(env.core.joint_state(0).qvel.shape, 1e9))  # as after a solver failure
    _, reward, term, trunc, info = env.step(np.zeros(3))
    assert term and info["failure"] == "simulator_unstable"
    assert np.isfinite(reward) and np.isfinite(info["swing_energy"]) and np.all(np.isfinite(info["state"]))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_registered_ids_and_env_checker():
    for name in LEVELS:
        assert f"SwingRL/Hoist-{name}-v0" in gym.registry
    from gymnasium.utils.env_checker import check_env

    can_render = ctypes.util.find_library("OSMesa") is not None
    env = gym.make("SwingRL/Hoist-L2-v0", render_mode="rgb_array" if can_render else None)
    check_env(env.unwrapped, skip_render_check=not can_render)
    env.close()


def test_vector_env_matches_single_envs_and_autoresets():
    episodes = [3, 8]
    venv = HoistVectorEnv("L2", num_envs=2, nthread=2)
    obs, _ = venv.reset(seed=5, options={"episodes": episodes})
    singles = [HoistEnv("L2") for _ in episodes]
    single_obs = [e.reset(seed=5, options={"episode": ep})[0] for e, ep in zip(singles, episodes)]
    for k, first in enumerate(single_obs):
        np.testing.assert_array_equal(obs["packet"][k], first["packet"])
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-0.1, 0.1, size=(2, 3))
        obs, rew, term, trunc, infos = venv.step(actions)
        for k, env in enumerate(singles):
            o, r, te, tr, info = env.step(actions[k])
            np.testing.assert_array_equal(obs["packet"][k], o["packet"])
            np.testing.assert_array_equal(infos["state"][k], info["state"])
            assert rew[k] == r
    assert venv.observation_space.contains(obs)

    # Same-step autoreset: an ended sub-env reports its outcome and continues with a fresh episode.
    env = HoistVectorEnv("L1", num_envs=2)
    env.reset(seed=1)
    ended = False
    for _ in range(400):
        _, _, term, trunc, infos = env.step(np.tile([0.0, 0.0, -0.05], (2, 1)))
        if np.any(term | trunc):
            ended = True
            assert "final_info" in infos and infos["_final_info"].any()
            assert np.all(env.core.t[infos["_final_info"]] == 0)
            break
    assert ended


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None, reason="libosmesa6 is not installed")
def test_render_rgb_array():
    env = HoistEnv("L1", render_mode="rgb_array")
    env.reset(seed=0, options={"episode": 1})
    frame = env.render()
    env.close()
    assert frame.shape == (240, 320, 3) and frame.std() > 5


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is None, reason="libosmesa6 is not installed")
def test_render_command_writes_a_video(tmp_path, capsys):
    from swingrl.cli import main

    out = tmp_path / "ep.mp4"
    assert main(["render", "--level", "L0", "--episode", "0", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    assert "strict success" in capsys.readouterr().out


def test_cli_rejects_an_unknown_level_in_one_line(capsys):
    from swingrl.cli import main

    assert main(["render", "--level", "L7", "--out", "x.mp4"]) == 2
    err = capsys.readouterr().err
    assert "unknown level 'L7'" in err and "Traceback" not in err


def test_the_executed_command_is_rate_limited():
    """The command leaving the latency queue changes by at most max_accel × control_dt per period."""
    env = HoistEnv("L1")
    env.reset(options={"scenario": calm("L1")})
    limits, dt = env.config.limits, env.config.control_dt
    speeds = []
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([limits.max_speed_xy, 0.0, 0.0]))
        speeds.append(info["state"][spaces.EE_VELOCITY][0])
    expected = [0.0] + [min(k * limits.max_accel_xy * dt, limits.max_speed_xy) for k in range(1, 5)]
    np.testing.assert_allclose(speeds, expected, atol=4e-3)


def test_reset_rejects_a_non_integer_episode_and_step_a_batched_action():
    env = HoistEnv("L1")
    for bad in (1.7, -1, "3", True):
        with pytest.raises(ValueError, match="whole episode index"):
            env.reset(options={"episode": bad})
    env.reset(options={"episode": np.int64(2)})  # NumPy integers are episode indices too
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step([[0.0, 0.0, 0.0]])
    env.step([0.0, 0.0, 0.0])


def test_a_vector_env_restored_from_its_state_and_commands_continues_bit_for_bit():
    """What a trainer's resume relies on: level, seed, episode stream and each simulation's executed commands
    rebuild the simulations mid-episode, and the next steps (autoresets included) are those of the original."""
    rng = np.random.default_rng(0)
    original = HoistVectorEnv("L3", 3, config=EnvConfig(episode_steps=12))
    original.reset(seed=5)
    levels, commands = [original.level] * 3, [[], [], []]
    for _ in range(17):  # past one timeout: the fresh episodes' commands restart
        actions = rng.uniform(-0.05, 0.05, size=(3, 3))
        _, _, terminated, truncated, _ = original.step(actions)
        for i in range(3):
            commands[i] = [] if terminated[i] or truncated[i] else commands[i] + [actions[i]]
    restored = HoistVectorEnv("L1", 3, config=EnvConfig(episode_steps=12))
    restored.load_state_dict(original.state_dict())
    obs = restored.restore(levels, commands)
    for key, value in original.core.observation().items():
        np.testing.assert_array_equal(obs[key], value)
    for _ in range(10):
        actions = rng.uniform(-0.05, 0.05, size=(3, 3))
        a, b = original.step(actions), restored.step(actions)
        for key in a[0]:
            np.testing.assert_array_equal(a[0][key], b[0][key])
        np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(original.episodes, restored.episodes)


def test_the_command_scale_of_o_t_is_the_default_speed_limits():
    """spaces.ACTION_SCALE is written out (floor 0 imports nothing from sim); it must stay the env's default
    limits, which the shipped policies' inputs were normalised with."""
    from swingrl.sim.config import ActuationLimits

    np.testing.assert_array_equal(spaces.ACTION_SCALE, ActuationLimits().max_speed)
