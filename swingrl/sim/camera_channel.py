"""The camera channel of a level with plate cameras (``cameras=N``, beyond the paper): frames from pixels' geometry.

Where the statistical channel (``sim.channel``) adds 2 % noise to the true state and drops frames by a
Gilbert–Elliott chain, this one captures every control step what the plate cameras see (``sim.cameras``): the tag
corners visible to each camera, with pixel noise, give the payload's pose by PnP, and the pose gives the camera
rows of the packet (paper Table I, rows 1–3):

* swing offset r: the payload centre's horizontal offset from the plate, straight from the pose in the plate frame;
* height error Δz and payload offset p_pl,xy − p*: the pose put in the world by the robot's own end-effector
  position (its kinematics, which a real robot reports);
* tilt and yaw from the pose's rotation;
* the rates ṙ and ż_pl as the difference to the previous frame with a pose, over the time between them (a first
  frame, or one after a loss of more than ``MAX_RATE_GAP`` steps, reports zero rates).

A frame is lost when no camera sees a whole tag; frame k then never arrives. Frames that are seen arrive after
the level's per-episode delay d (processing and transport), so c_t = t − d if frame t − d was seen, else c_{t−1}
(paper eq. 1), with frame 0 held from the start. The pixel noise comes from the episode's own stream, so an
episode stays a pure function of (level, episode, seed) and the commands executed in it.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from swingrl import spaces
from swingrl.sim import cameras as cam
from swingrl.sim.geometry import Geometry

MAX_RATE_GAP = 3  # control steps: a rate differenced over a longer gap would be an old average, not a rate
CAMERA_STREAM = 8  # the pixel-noise stream's key beside the scenario's (seed, level, episode)


class CameraRows:
    """The camera rows of the packets (``spaces.CAMERA``, module docstring) from successive poses: one per camera
    channel in simulation, one per ``swingrl rig perceive`` on the rig. ``max_rate_gap`` (s): a pose further
    from the previous one than this gives zero rates (an old average is not a rate)."""

    def __init__(self, max_rate_gap: float, half_height: float = Geometry().half_height):
        self.max_rate_gap, self.half_height = max_rate_gap, half_height
        self._last: tuple[float, np.ndarray, float] | None = None  # (time, r, z_pl) of the last pose

    def rows(self, time: float, pose: cam.PoseEstimate, ee_position: np.ndarray) -> np.ndarray:
        """(10,) the camera entries of a frame captured at ``time`` (s) with the end effector at ``ee_position``
        (world or target frame, m)."""
        r = pose.position[:2]
        z = float(ee_position[2] + pose.position[2])  # payload centre height
        rate, vz = np.zeros(2), 0.0
        if self._last is not None and 0.0 < time - self._last[0] <= self.max_rate_gap:
            gap = time - self._last[0]
            rate, vz = (r - self._last[1]) / gap, (z - self._last[2]) / gap
        self._last = (time, r.copy(), z)
        rot = pose.rotation
        rows = np.zeros(spaces.CAMERA.stop - spaces.CAMERA.start)
        rows[spaces.SWING_OFFSET] = r
        rows[spaces.SWING_RATE] = rate
        rows[spaces.HEIGHT_ERROR] = z - self.half_height
        rows[spaces.PAYLOAD_VZ] = vz
        rows[spaces.PAYLOAD_OFFSET] = np.asarray(ee_position[:2]) + r
        rows[spaces.TILT] = math.acos(min(max(rot[2, 2], -1.0), 1.0))
        rows[spaces.YAW] = math.atan2(rot[1, 0], rot[0, 0])
        return rows


class CameraChannel:
    """One simulation's plate cameras for one episode: its frames, losses and capture steps."""

    def __init__(self, count: int, delay: int, horizon: int, control_dt: float, rng: np.random.Generator,
                 blind_step: int | None = None, cfg: cam.CameraModelConfig = cam.CameraModelConfig()):
        self.cameras, self.tags, self.cfg = cam.plate_cameras(count), cam.tag_layout(), cfg
        self.delay, self.control_dt, self.rng, self.blind_step = int(delay), control_dt, rng, blind_step
        self.lost = np.zeros(horizon + 1, dtype=bool)
        self.capture = 0  # c_t of the newest received frame
        # Rates over at most MAX_RATE_GAP steps (half a step's slack for the float times of the steps)
        self._rows = CameraRows((MAX_RATE_GAP + 0.5) * control_dt)
        self.detections = np.zeros(horizon + 1, dtype=np.int64)  # tags detected per frame (for the channel's stats)
        self._cable_model, self._cable_ids = None, None

    def frame(self, t: int, model: mujoco.MjModel, data: mujoco.MjData, true_state: np.ndarray) -> np.ndarray | None:
        """Frame t's packet (15,) from what the cameras see in ``data`` (kinematics computed; None: lost); it moves
        the capture step on. ``true_state``: the simulation's task state, whose proprioception rows the packet
        copies (the robot measures them); the end effector's world position is the robot's kinematics too."""
        scene = cam.scene_of(model, data)
        if self._cable_model is not model:  # one model per episode: its cable links looked up once
            self._cable_model, self._cable_ids = model, cam.cable_geoms(model)
        detections = cam.observe(scene, self.cameras, self.tags, self.cfg, self.rng, model, data, self._cable_ids)
        if self.blind_step is not None and t >= self.blind_step:
            detections = [d for d in detections if d.camera != 0]
        self.detections[t] = len(detections)
        pose = cam.estimate_pose(detections, self.cameras, self.tags)
        packet = None
        if pose is not None:
            packet = np.array(true_state, dtype=float)  # proprioception rows as measured; camera rows replaced
            packet[spaces.CAMERA] = self._rows.rows(t * self.control_dt, pose, scene.plate_position)
        elif t > 0:
            self.lost[t] = True
        self._advance_capture(t)
        return packet

    def _advance_capture(self, t: int) -> None:
        arriving = t - self.delay
        if arriving >= 0 and not self.lost[arriving]:
            self.capture = max(self.capture, arriving)


def channel_rng(seed: int, level_key: int, episode: int) -> np.random.Generator:
    """The pixel-noise stream of one episode (independent of the scenario's own streams)."""
    return np.random.default_rng([int(seed), int(level_key), int(episode), CAMERA_STREAM])
