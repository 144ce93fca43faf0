"""The iiwa14 arm behind the end-effector interface: tracking, limits, saturation, determinism, placement, gantry
unchanged."""

import json

import gymnasium as gym
import numpy as np
import pytest

import swingrl  # noqa: F401  (registers the environments)
from swingrl.levels import LEVELS, level_digest
from swingrl.sim import iiwa14
from swingrl.sim.config import EnvConfig, OutcomeConfig
from swingrl.sim.end_effector import SlideGantry
from swingrl.sim.env import HoistEnv
from swingrl.sim.iiwa14 import ARM, Iiwa14Arm
from swingrl.sim.geometry import Geometry
from swingrl.sim.model import build_model
from swingrl.sim.scenario import sample
from swingrl.sim.vector import HoistVectorEnv

from helpers import assert_independent_of_numpy_simd_dispatch, calm

ARM_CONFIG = EnvConfig(end_effector="iiwa14")
# Tracking bounds of the flange (plate centre) against the integral of the executed command, over a smooth profile
# of up to 0.2 m/s per axis in the central workspace. The gantry's servo lag and sag give it ~4 mm on the same test.
TRACKING_POSITION_ERROR = 0.005  # m, max
TRACKING_VELOCITY_RMS = 0.010  # m/s


def _profile(k: int, dt: float = 0.1) -> np.ndarray:
    t = k * dt
    return np.array([0.2 * np.sin(2 * np.pi * t / 4 + 1.5), 0.2 * np.sin(2 * np.pi * t / 3 + 1),
                     0.08 * np.sin(2 * np.pi * t / 5)])


def _plate(core) -> tuple[np.ndarray, np.ndarray]:
    js = core.joint_state(0)
    p, v = core.end_effector.kinematics(js.qpos.tolist(), js.qvel.tolist())
    return np.array(p), np.array(v)


def _tracking(robot: str) -> tuple[float, float]:
    env = HoistEnv("L1", config=EnvConfig(end_effector=robot))
    env.reset(options={"scenario": calm("L1")})
    core = env.core
    reference = _plate(core)[0]
    position_error, velocity_error = [], []
    for k in range(80):
        _, _, terminated, truncated, _ = env.step(_profile(k))
        assert not (terminated or truncated)
        reference = reference + core.v_cmd[0] * env.config.control_dt  # the executed command's integral
        p, v = _plate(core)
        position_error.append(np.linalg.norm(p - reference))
        velocity_error.append(np.linalg.norm(v - core.v_cmd[0]))
    return max(position_error), float(np.sqrt(np.mean(np.square(velocity_error))))


def test_flange_tracks_a_cartesian_velocity_profile():
    position_error, velocity_rms = _tracking("iiwa14")
    assert position_error < TRACKING_POSITION_ERROR, position_error
    assert velocity_rms < TRACKING_VELOCITY_RMS, velocity_rms
    gantry_position_error, _ = _tracking("gantry")
    assert position_error < 1.5 * gantry_position_error  # the arm tracks about as well as the ideal gantry


def test_plate_stays_level_and_at_zero_yaw_while_moving():
    env = HoistEnv("L1", config=ARM_CONFIG)
    env.reset(options={"scenario": calm("L1")})
    for k in range(40):
        env.step(_profile(k))
    model, data = env.core.mj_data(0)
    xmat = data.site("ee_center").xmat.reshape(3, 3)
    assert np.abs(xmat - np.eye(3)).max() < 2e-3  # < 0.1°: flange pointing down, no yaw


# KUKA LBR iiwa 14 R820 datasheet: joint ranges (± degrees) and speeds (degrees/s) of A1 … A7, written out here
# rather than read from iiwa14.ARM, so that a changed table cannot carry its own test along.
DATASHEET_RANGE_DEG = (170, 120, 170, 120, 170, 120, 175)
DATASHEET_SPEED_DEG = (85, 85, 100, 75, 130, 135, 135)
# The module's design limits on the servo targets: 5° inside the datasheet ranges, the elbow (A4) bent at -15° or
# more, the wrist (A6) at 10° or more.
TARGET_LOW_DEG = (-165, -115, -165, -115, -165, 10, -170)
TARGET_HIGH_DEG = (165, 115, 165, -15, 165, 115, 170)
TARGET_LOW, TARGET_HIGH = np.radians(TARGET_LOW_DEG), np.radians(TARGET_HIGH_DEG)


def test_the_arm_model_has_the_datasheet_ranges_speeds_and_target_limits():
    np.testing.assert_array_equal(ARM.joint_range_deg, DATASHEET_RANGE_DEG)
    np.testing.assert_array_equal(ARM.joint_speed_deg, DATASHEET_SPEED_DEG)
    low, high = ARM.target_range
    np.testing.assert_allclose(low, TARGET_LOW, atol=1e-12)
    np.testing.assert_allclose(high, TARGET_HIGH, atol=1e-12)
    model = build_model(sample("L1", 0).physical, end_effector="iiwa14")
    for k in range(7):
        joint, servo = model.joint(iiwa14.JOINTS[k]), model.actuator(iiwa14.ACTUATORS[k])
        assert joint.limited[0] and servo.actlimited[0] and servo.ctrllimited[0], k
        np.testing.assert_allclose(joint.range, np.radians([-DATASHEET_RANGE_DEG[k], DATASHEET_RANGE_DEG[k]]))
        np.testing.assert_allclose(servo.actrange, [TARGET_LOW[k], TARGET_HIGH[k]], atol=1e-12)
        np.testing.assert_allclose(servo.ctrlrange, np.radians([-DATASHEET_SPEED_DEG[k], DATASHEET_SPEED_DEG[k]]))
    arm = Iiwa14Arm(model, 0.1)
    np.testing.assert_allclose(arm.target_low, TARGET_LOW, atol=1e-12)  # what the IK clamps the targets to
    np.testing.assert_allclose(arm.target_high, TARGET_HIGH, atol=1e-12)
    np.testing.assert_allclose(arm.speed, np.radians(DATASHEET_SPEED_DEG) * ARM.speed_fraction)
    assert ARM.speed_fraction < 1.0


SATURATING = OutcomeConfig(max_tilt=10.0, workspace_radius=10.0, min_cable_height=-10.0, rest_on_pin_steps=10**6)


def _saturating_commands() -> np.ndarray:
    """Full speed out of reach (+x), back past the base (−x), sideways, up, then random bang-bang."""
    rng = np.random.default_rng(0)
    dirs = ([(1, 0, 0)] * 40 + [(-1, 0, 0)] * 70 + [(0, 1, 0)] * 30 + [(0, -1, 0)] * 40 + [(0, 0, 1)] * 20
            + [(1, 1, -1)] * 30 + [tuple(rng.choice([-1.0, 1.0], 3)) for _ in range(50)])
    return np.array(dirs, dtype=float) * ARM_CONFIG.limits.max_speed


def test_saturating_commands_keep_joints_in_limits_and_the_simulation_stable():
    config = EnvConfig(end_effector="iiwa14", outcome=SATURATING, episode_steps=400)
    env = HoistEnv("L4", config=config)
    env.reset(seed=0, options={"episode": 1})
    core, arm = env.core, env.core.end_effector
    positions = []
    for action in _saturating_commands():
        _, _, terminated, truncated, info = env.step(action)
        assert info.get("failure") != "simulator_unstable" and not (terminated or truncated)
        js = core.joint_state(0)
        q, qd, act = js.qpos[arm.qpos_adr], js.qvel[arm.dof_adr], js.act[arm.act_adr]
        assert np.isfinite(js.qpos).all() and np.isfinite(js.qvel).all()
        assert (np.abs(q) < np.radians(DATASHEET_RANGE_DEG)).all()  # datasheet ranges
        assert (act >= TARGET_LOW - 1e-12).all() and (act <= TARGET_HIGH + 1e-12).all()  # targets inside the margins
        assert (np.abs(qd) <= np.radians(DATASHEET_SPEED_DEG)).all(), np.degrees(qd)  # datasheet speeds
        assert (np.abs(core._ctrl[0, arm.ctrl_adr]) <= ARM.joint_speed * ARM.speed_fraction + 1e-12).all()
        positions.append(_plate(core)[0])
    positions = np.array(positions)
    reach = np.linalg.norm(positions[:40] + [0, 0, ARM.a6_to_flange + 0.01] - np.array(ARM.base_pos)
                           - [0, 0, ARM.base_to_a2], axis=1)
    assert reach.max() < ARM.a2_to_a4 + ARM.a4_to_a6  # +x: the arm stops short of full stretch, not past it
    assert positions[39, 0] < 0.3 and np.ptp(positions[20:40, 0]) < 0.01  # … and stays there while commanded on
    # the reference waits at the boundary: the arm comes back as soon as the command reverses
    assert positions[50, 0] < positions[39, 0] - 0.1


def test_episodes_are_deterministic_and_the_vector_env_agrees():
    def trajectory(env, k0=0):
        out = []
        for k in range(30):
            obs, r, term, trunc, info = env.step(np.array([0.2 * np.sin(k / 3), 0.1, -0.02]))
            out.append(np.concatenate([obs["packet"], info["state"], [r]]))
            if term or trunc:
                break
        return np.array(out)

    runs = []
    for _ in range(2):
        env = HoistEnv("L4", config=ARM_CONFIG)
        env.reset(seed=3, options={"episode": 9})
        runs.append(trajectory(env))
    np.testing.assert_array_equal(runs[0], runs[1])

    venv = HoistVectorEnv("L4", num_envs=2, config=ARM_CONFIG)
    venv.reset(seed=3, options={"episodes": [4, 9]})
    rows = []
    for k in range(len(runs[0])):
        a = np.array([0.2 * np.sin(k / 3), 0.1, -0.02])
        obs, r, term, trunc, infos = venv.step(np.stack([-a, a]))
        rows.append(np.concatenate([obs["packet"][1], infos["state"][1], [r[1]]]))
    np.testing.assert_array_equal(np.array(rows), runs[0])


def test_every_start_and_target_of_the_ladder_is_inside_the_joint_margins():
    kin, g = iiwa14.kinematics(), Geometry()
    low, high = ARM.target_range
    shoulder = np.array(ARM.base_pos) + [0, 0, ARM.base_to_a2]
    reach = []
    for name in LEVELS:
        for episode in range(64):
            scen = sample(name, episode)
            length = scen.physical.cable_length
            z_start = g.hanging_ee_z(g.seated_center_z() + g.start_height, length)
            z_seated = g.hanging_ee_z(g.seated_center_z(), length)
            for p in ((*scen.start.ee_offset, z_start), (0.0, 0.0, z_start), (0.0, 0.0, z_seated)):
                q = kin.solve(p, iiwa14.reference_configuration())
                assert (q > low + np.radians(5)).all() and (q < high - np.radians(5)).all(), (name, episode, p)
                reach.append(np.linalg.norm(np.array(p) + [0, 0, ARM.a6_to_flange + 0.01] - shoulder))
    assert 0.45 < min(reach) and max(reach) < 0.78  # of the 0.82 m shoulder-to-wrist reach


def test_registered_arm_ids_and_records_keep_arm_and_gantry_apart():
    env = gym.make("SwingRL/Hoist-L4-iiwa14-v0")
    assert env.unwrapped.config.end_effector == "iiwa14"
    env.reset(seed=0, options={"episode": 0})
    assert isinstance(env.unwrapped.core.end_effector, Iiwa14Arm)
    assert gym.make("SwingRL/Hoist-L4-v0").unwrapped.config.end_effector == "gantry"
    level = LEVELS["L4"]
    assert level_digest(level, "iiwa14") != level_digest(level) == level_digest(level, "gantry")
    with pytest.raises(ValueError, match="end_effector"):
        EnvConfig(end_effector="ur5")


def test_the_gantry_stays_the_default_and_its_model_unchanged():
    assert EnvConfig().end_effector == "gantry"
    scen = sample("L4", 0)
    model = build_model(scen.physical)
    assert (model.nq, model.nv, model.nu, model.na, model.nbody) == (90, 89, 3, 3, 43)
    assert "iiwa_a1" not in [model.joint(j).name for j in range(model.njnt)]
    env = HoistEnv("L4")
    env.reset(seed=0, options={"episode": 0})
    assert isinstance(env.core.end_effector, SlideGantry)


_ARM_DIGEST = """
import hashlib, numpy as np
from swingrl.sim.core import EnvConfig
from swingrl.sim.env import HoistEnv
digest = hashlib.sha256()
env = HoistEnv("L4", config=EnvConfig(end_effector="iiwa14"))
obs, info = env.reset(seed=0, options={"episode": 3})
for k in range(30):
    obs, reward, term, trunc, info = env.step([0.25 * np.sin(k / 5), 0.2, -0.05])
    digest.update(np.concatenate([obs["packet"], info["state"], [reward]]).tobytes())
print(digest.hexdigest())
"""


def test_arm_episodes_do_not_depend_on_numpys_simd_dispatch():
    """The IK runs on MuJoCo's functions and IEEE-exact elementwise NumPy, never on NumPy's dispatched kernels
    (transcendentals, BLAS): an arm episode is the same on every machine too."""
    assert_independent_of_numpy_simd_dispatch(_ARM_DIGEST)


def test_an_arm_results_directory_refuses_gantry_records(tmp_path):
    from swingrl.episodes import paired_episodes
    from swingrl.eval.evaluate import _stored
    from swingrl.eval.metrics import RECORDS_FILE, EpisodeRecord, load_records

    level = LEVELS["L1"]
    record = EpisodeRecord("prior", "L1", 0, 0, True, True, None, 60, 0.1, 0.2, 6.0, level_digest(level))
    path = tmp_path / RECORDS_FILE
    path.write_text(json.dumps(record.to_json()) + "\n")
    sets = [paired_episodes("L1", 1, 0, 0)]
    assert len(_stored(path, load_records, sets)) == 1  # the gantry's own directory
    with pytest.raises(ValueError, match="another --robot"):
        _stored(path, load_records, sets, "iiwa14")
