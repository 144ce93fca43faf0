"""swingrl-descent's height estimate from the end effector's kinematics (``agents.height``), against the true
height of played episodes and on hand-made frames."""

from __future__ import annotations

import numpy as np
import pytest

from swingrl import spaces
from swingrl.agents.height import SLACK_LIMIT, KinematicHeight, hanging_depth
from swingrl.agents.methods import SHIPPED_CHECKPOINTS, assemble
from swingrl.rl.world_model_network import load_artifact
from swingrl.levels import get_level
from swingrl.rollout import play
from swingrl.sim.env import HoistEnv

DT = 0.1
CABLE = 0.5


def _obs(step: int, capture: int, ee_vz: float, height: float, swing=(0.0, 0.0)) -> dict:
    """An observation at ``step`` whose packet was captured at ``capture`` with payload height ``height``."""
    packet = np.zeros(spaces.STATE_DIM)
    packet[spaces.HEIGHT_ERROR], packet[spaces.SWING_OFFSET] = height, swing
    proprio = np.zeros(spaces.PROPRIO_DIM)
    proprio[spaces.PROPRIO_EE_VELOCITY.start + 2] = ee_vz
    return {"proprio": proprio, "packet": packet, "observation_age": np.array([float(step - capture)]),
            "capture_step": np.array([float(capture)]), "context": np.array([CABLE, 6.0, 0.0, 0.0])}


def _descent(steps: int, vz: float = -0.04, start: float = 0.3, noise: float = 0.0, delay: int = 1, seed: int = 0):
    """Frames of a payload lowered at a constant speed, its camera height noisy and ``delay`` steps late."""
    rng = np.random.default_rng(seed)
    true = [start + vz * DT * t for t in range(steps)]
    frames = [_obs(t, max(t - delay, 0), vz, true[max(t - delay, 0)] + noise * rng.standard_normal())
              for t in range(steps)]
    return true, frames


def test_noiseless_frames_give_the_height_exactly_and_noise_averages_out():
    true, frames = _descent(40)
    est = KinematicHeight(DT)
    est.reset(frames[0])
    for t, obs in enumerate(frames[1:], start=1):
        est.observe(obs)
        assert est.height(0.0, 0.0, CABLE) == pytest.approx(true[t], abs=1e-12)
    # camera noise of 4 mm per frame: after 100 frames the estimate is within a millimetre, the frames are not
    true, frames = _descent(120, noise=0.004, seed=1)
    est.reset(frames[0])
    errors = []
    for t, obs in enumerate(frames[1:], start=1):
        est.observe(obs)
        errors.append(est.height(0.0, 0.0, CABLE) - true[t])
    assert abs(errors[-1]) < 0.001 and np.sqrt(np.mean(np.square(errors[-40:]))) < 0.001


def test_the_swing_rises_the_payload_as_the_pendulum_does():
    assert hanging_depth(0.0, 0.0, CABLE) == CABLE
    assert hanging_depth(0.03, 0.04, CABLE) == pytest.approx(np.sqrt(CABLE**2 - 0.05**2))
    est = KinematicHeight(DT)
    est.reset(_obs(0, 0, 0.0, 0.2))
    # at a 50 mm swing offset the payload hangs L − √(L² − r²) = 2.5 mm higher than at rest
    assert est.height(0.05, 0.0, CABLE) - est.height(0.0, 0.0, CABLE) == pytest.approx(
        CABLE - np.sqrt(CABLE**2 - 0.05**2))


def test_a_frame_far_above_the_kinematics_means_slack_cables_and_hands_the_height_to_the_camera():
    est = KinematicHeight(DT)
    est.reset(_obs(0, 0, -0.08, 0.10))
    for t in range(1, 6):  # the payload stands on something at 0.10 m while the end effector goes on down 8 mm a step
        est.observe(_obs(t, t, -0.08, 0.10))
        # the first two frames (8 and 12 mm off the mean) are still taken for noise; from the third on: slack
        assert est.slack == (t >= 3)
    assert est.height(0.0, 0.0, CABLE) < 0.10 - SLACK_LIMIT
    state = np.zeros(spaces.STATE_DIM)
    state[spaces.HEIGHT_ERROR] = 0.1
    assert est.refine(state, _obs(5, 5, 0.0, 0.1)["context"])[spaces.HEIGHT_ERROR] == 0.1  # the camera's
    # a frame that agrees with the kinematics again ends it
    est.observe(_obs(6, 6, 0.0, est.height(0.0, 0.0, CABLE)))
    assert not est.slack


def test_it_refuses_skipped_steps_and_resumes_bit_for_bit_from_its_state():
    _, frames = _descent(30, noise=0.004, seed=2)
    est = KinematicHeight(DT)
    est.reset(frames[0])
    with pytest.raises(ValueError, match="skips steps"):
        est.observe(frames[5])
    for obs in frames[1:15]:
        est.observe(obs)
    est.observe(frames[14])  # the same step again changes nothing
    copy = KinematicHeight(DT)
    copy.load_state_dict(est.state_dict())
    for obs in frames[15:]:
        est.observe(obs)
        copy.observe(obs)
        assert copy.height(0.01, 0.0, CABLE) == est.height(0.01, 0.0, CABLE)


@pytest.mark.parametrize("level", ["L4", "L6"])
def test_on_played_episodes_it_is_several_times_closer_to_the_true_height_than_the_world_model(level):
    """Tuning episodes of the prior with the shipped world model, before any pin contact."""
    model = load_artifact(SHIPPED_CHECKPOINTS / "wm_l4")[0]
    env = HoistEnv(get_level(level))
    kinematic, camera = [], []
    for episode in (10_000, 10_001):
        for refined, errors in ((True, kinematic), (False, camera)):
            log = play(env, assemble(env.config, model, kinematic_height=refined), episode, seed=0)
            for step, info in zip(log.agent_steps[20:], log.infos[20:]):
                if info["premature_contact"] or info["state"][spaces.HEIGHT_ERROR] < 0.06:
                    break  # from the pins' reach on the model does not hold (contact) and the task ends
                errors.append(step.state_estimate[spaces.HEIGHT_ERROR] - info["state"][spaces.HEIGHT_ERROR])
    kinematic_rms, camera_rms = (float(np.sqrt(np.mean(np.square(e)))) for e in (kinematic, camera))
    assert len(kinematic) > 50 and kinematic_rms < 0.0015 and kinematic_rms < camera_rms / 2
