"""The payload's height from the end effector's own motion (``swingrl-descent``'s height estimate; beyond the paper).

The camera measures the payload's height above its seated pose with σ ≈ 4 mm per frame (2 % of its 0.20 m
scale), late and not always. Near the pins that noise decides where the socket mouths are, so a world model that
follows single frames lets noise open, and reopen, a descent the payload is not ready for (L6 Storm,
docs/storm.md). But the payload hangs on cables of fixed length below the end effector, and the robot measures
its own vertical velocity without noise at every step. So

    Δz_pl(t) = z_ee(t) − √(L² − |r(t)|²) − k,

with z_ee the end-effector height integrated from ż_ee since the episode's start (trapezoidal rule), L the
effective cable length of the context ξ, r the swing offset and k one constant per episode (the rigging's depth
below the end effector and the unknown start height). Every received frame is one measurement of k, and k̂ is
their mean: after n frames its error is σ/√n, below a millimetre after some twenty frames. What the model leaves
out (cable stretch, the swing's vertical motion) is what it costs; it is measured against the true height in
``tests/test_height.py``.

One thing breaks the model: a payload standing on a pin top (or anything else) while the end effector goes on
down, its cables slack. A frame then shows the payload far above where the kinematics put it; beyond
``SLACK_LIMIT`` (about four camera σ) the estimate gives the height back to the camera (the world model's
estimate) and leaves such frames out of k̂, until a frame agrees with the kinematics again.

:class:`KinematicHeightEstimator` puts it around any estimator (``swingrl-descent``: the world model's), so the
estimator itself knows nothing of it.
"""

from __future__ import annotations

import math

import numpy as np

from swingrl import spaces

_HEIGHT = spaces.HEIGHT_ERROR.start
_EE_VZ = spaces.PROPRIO_EE_VELOCITY.start + 2
_R_X, _R_Y = spaces.SWING_OFFSET.start, spaces.SWING_OFFSET.start + 1
_CABLE = 0  # ξ = [L_eff, m, w_x, w_y]
SLACK_LIMIT = 0.015  # m: a frame this far above the kinematic height says the cables are slack


def hanging_depth(swing_x: float, swing_y: float, cable_length: float) -> float:
    """√(L² − |r|²): how far below the end effector the cables' lower ends hang at swing offset r (m)."""
    return math.sqrt(max(cable_length * cable_length - swing_x * swing_x - swing_y * swing_y, 0.0))


class KinematicHeight:
    """Δz_pl from z_ee and the mean rigging depth k̂ over every received frame (module docstring).

    ``observe(obs)`` once per control step (again within the same step is harmless) before ``height``."""

    def __init__(self, control_dt: float):
        self.control_dt = control_dt
        self._ee_height: list[float] = []  # z_ee of steps 0 … t relative to step 0 (m)
        self._ee_vz: list[float] = []
        self._depth_sum, self._frames, self._last_capture = 0.0, 0, -1
        self.slack = False  # the newest frame says the payload stands on something: the camera's height holds

    def reset(self, obs: dict) -> None:
        self._ee_height, self._ee_vz = [0.0], [float(obs["proprio"][_EE_VZ])]
        self._depth_sum, self._frames, self._last_capture = 0.0, 0, -1
        self.slack = False
        self._take_frame(obs)

    def observe(self, obs: dict) -> None:
        """Step t's proprioception (z_ee by the trapezoidal rule) and its packet, if it is a new frame."""
        step = int(obs["capture_step"][0]) + int(obs["observation_age"][0])
        if step > len(self._ee_height):
            raise ValueError(f"observation of step {step} skips steps: the height estimate has seen steps "
                             f"0…{len(self._ee_height) - 1}")
        vz = float(obs["proprio"][_EE_VZ])
        if step == len(self._ee_height):
            self._ee_height.append(self._ee_height[-1] + 0.5 * self.control_dt * (self._ee_vz[-1] + vz))
            self._ee_vz.append(vz)
        self._take_frame(obs)

    def _take_frame(self, obs: dict) -> None:
        capture = int(obs["capture_step"][0])
        if capture <= self._last_capture:
            return
        packet, cable = obs["packet"], float(obs["context"][_CABLE])
        depth = hanging_depth(float(packet[_R_X]), float(packet[_R_Y]), cable)
        rigging = self._ee_height[capture] - depth - float(packet[_HEIGHT])  # one measurement of k
        self._last_capture = capture
        self.slack = self._frames > 0 and rigging < self._depth_sum / self._frames - SLACK_LIMIT
        if not self.slack:
            self._depth_sum += rigging
            self._frames += 1

    def height(self, swing_x: float, swing_y: float, cable_length: float) -> float:
        """Δz_pl now (m), at swing offset r (the estimate's) and cable length L."""
        return self._ee_height[-1] - hanging_depth(swing_x, swing_y, cable_length) - self._depth_sum / self._frames

    def refine(self, state: np.ndarray, context: np.ndarray) -> np.ndarray:
        """ŝ_t with its height entry replaced by this estimate (a new array); ``state`` itself while the cables are
        slack."""
        out = np.array(state, dtype=float)
        if not self.slack:
            out[_HEIGHT] = self.height(float(out[_R_X]), float(out[_R_Y]), float(context[_CABLE]))
        return out

    def state_dict(self) -> dict:
        return {"ee_height": np.array(self._ee_height), "ee_vz": np.array(self._ee_vz), "depth_sum": self._depth_sum,
                "frames": self._frames, "last_capture": self._last_capture, "slack": self.slack}

    def load_state_dict(self, state: dict) -> None:
        self._ee_height = [float(x) for x in state["ee_height"]]
        self._ee_vz = [float(x) for x in state["ee_vz"]]
        self._depth_sum, self._frames = float(state["depth_sum"]), int(state["frames"])
        self._last_capture, self.slack = int(state["last_capture"]), bool(state["slack"])


class KinematicHeightEstimator:
    """An estimator (``agents.base.Estimator``) whose ŝ_t takes its height from :class:`KinematicHeight`: the inner
    estimator's ŝ_t with the height entry replaced (``KinematicHeight.refine``)."""

    def __init__(self, inner, control_dt: float):
        self.inner = inner
        self.height = KinematicHeight(control_dt)

    def reset(self, obs: dict) -> None:
        self.inner.reset(obs)
        self.height.reset(obs)

    def estimate(self, obs: dict) -> np.ndarray:
        return self.refine(obs, self.inner.estimate(obs))

    def refine(self, obs: dict, state: np.ndarray) -> np.ndarray:
        """The inner estimator's ŝ_t for ``obs`` (computed by the caller, e.g. in a batch) with this height."""
        self.height.observe(obs)
        return self.height.refine(state, obs["context"])

    def record_command(self, action: np.ndarray) -> None:
        self.inner.record_command(action)

    def state_dict(self) -> dict:
        return {"inner": self.inner.state_dict(), "height": self.height.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        if set(state) != {"inner", "height"}:
            raise ValueError("the saved estimator and this one differ in their height estimate (kinematic or not)")
        self.inner.load_state_dict(state["inner"])
        self.height.load_state_dict(state["height"])
