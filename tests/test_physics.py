"""Physics validated against physics: pendulum period, cable length, rest pose, drag balance."""

import mujoco
import numpy as np
import pytest

from swingrl import spaces
from swingrl.sim.env import HoistEnv
from swingrl.sim.geometry import AIR_DENSITY, GRAVITY
from swingrl.sim.scenario import StartPose
from swingrl.sim.wind import WindParams

from helpers import calm, run


def _crossing_times(signal: np.ndarray, dt: float) -> np.ndarray:
    s = signal
    idx = np.flatnonzero((s[:-1] < 0) & (s[1:] >= 0))
    return (idx + s[idx] / (s[idx] - s[idx + 1])) * dt  # linear interpolation of upward zero crossings


@pytest.mark.parametrize("level", ["L0", "L1"])
def test_small_angle_swing_period_matches_pendulum(level):
    start = StartPose(ee_offset=(0.0, 0.0), swing_tilt=np.deg2rad(1.5), swing_velocity=(0.0, 0.0), tilt_direction=0.0)
    scen = calm(level, start=start)
    env = HoistEnv(level)
    infos, _ = run(env, scen, lambda s, i: np.zeros(3), max_steps=120)
    r_x = np.array([i["state"][spaces.SWING_OFFSET][0] for i in infos])
    crossings = _crossing_times(r_x, env.config.control_dt)
    assert len(crossings) >= 6
    measured = np.mean(np.diff(crossings))
    # Parallel cables: the payload translates on a circle of radius L, a simple pendulum of length L.
    analytic = 2 * np.pi * np.sqrt(scen.physical.cable_length / GRAVITY)
    assert abs(measured - analytic) / analytic < 0.03, (measured, analytic)


@pytest.mark.parametrize("level,mass", [("L1", 7.0), ("L0", 6.15)])
def test_cable_length_preserved_under_static_load(level, mass):
    scen = calm(level, payload_mass=mass, cable_length=0.40 if level == "L1" else 0.50)
    env = HoistEnv(level)
    run(env, scen, lambda s, i: np.zeros(3), max_steps=30)
    model, data = env.core.mj_data(0)
    nominal = scen.physical.cable_length
    for c in range(4):
        top = data.body(f"cable{c}_link0").xpos
        bottom = data.site(f"payload_anchor{c}").xpos
        assert abs(np.linalg.norm(bottom - top) - nominal) / nominal < 0.01
        # The loop closure itself (chain tip to payload corner) must not open visibly.
        assert np.linalg.norm(data.site(f"cable{c}_tip").xpos - bottom) < 1e-3


def test_hangs_vertically_at_rest_without_wind():
    env = HoistEnv("L1")
    _, info = run(env, calm("L1", episode=5), lambda s, i: np.zeros(3), max_steps=40)
    state = info["state"]
    assert np.linalg.norm(state[spaces.SWING_OFFSET]) < 1e-3
    assert state[spaces.TILT][0] < np.deg2rad(0.5)
    assert info["swing_angle"] < np.deg2rad(0.2)


def test_steady_wind_swing_matches_quadratic_drag_balance():
    wind = WindParams(mean_speed=6.0, direction=0.0, gusts=False)
    scen = calm("L1", wind=wind, cable_length=0.5, payload_mass=6.15)
    env = HoistEnv("L1")
    infos, _ = run(env, scen, lambda s, i: np.zeros(3), max_steps=150)
    theta = np.mean([i["swing_angle"] for i in infos[-80:]])

    # Moment balance about the cable tops of a rigid straight suspension: quadratic drag ½ρA w² of every body's
    # equivalent inertia box (what MuJoCo's inertia-box fluid model applies) against gravity.
    model, data = env.core.mj_data(0)
    w = wind.mean_speed
    top_z = data.body("cable0_link0").xpos[2]
    drag_moment = weight_moment = 0.0
    for b in range(1, model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if not (name == "payload" or name.startswith("cable")):
            continue
        m, inertia = model.body_mass[b], model.body_inertia[b]
        box = np.sqrt(np.maximum(6.0 * (inertia.sum() - 2.0 * inertia) / m, 0.0))  # full box edges
        depth = top_z - data.xipos[b][2]
        drag_moment += 0.5 * AIR_DENSITY * box[1] * box[2] * w * w * depth
        weight_moment += m * GRAVITY * depth
    expected = np.arctan(drag_moment / weight_moment)
    assert abs(theta - expected) / expected < 0.10, (np.rad2deg(theta), np.rad2deg(expected))


def test_home_keyframe_is_a_consistent_rest_state():
    from swingrl.sim.geometry import PhysicalParams
    from swingrl.sim.model import build_model

    model = build_model(PhysicalParams(cable_links=10, cable_length=0.45, payload_mass=6.5))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    start = data.qpos.copy()
    mujoco.mj_step(model, data, nstep=250)  # 1 s with zero commands
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    assert np.abs(data.qpos[:3] - start[:3]).max() < 3e-3  # the end-effector servo holds (sag only)
