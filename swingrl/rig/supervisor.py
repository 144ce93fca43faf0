"""The safety supervisor: always-on rules between the policy and the robot, independent of the policy.

It reads the rig's messages and the policy's proposed command, never the policy's internals, so it holds whatever
runs above it (another bundle, a bug in an estimator). Two kinds of rules, each counted in ``COUNTERS``:

*Input rules* decide which messages reach the estimator (:func:`camera_refusal`, :func:`proprio_refusal`,
:func:`context_refusal`): a message with a non-finite number is rejected; a message stamped after the tick's time
is from the future and dropped; a camera packet captured before the trial start, or not after the newest packet
used, is old (or, with the same capture stamp, a duplicate) and dropped; a packet whose payload position moved
farther than ``max_payload_speed`` × the time between the two captures since the last accepted one is implausible
and rejected. A refused packet never reaches the world model.

*Command rules* (:meth:`Supervisor.command`) make the final command from the proposal, in modes (most severe
first; the mode travels in every :class:`~swingrl.rig.messages.Command`):

======= ============================================================================================================
fault   a clock jump (``runtime``): zero, latched until the next trial start — ages, step indices and the
        estimator's rollout all derive from the clock, so nothing computed from it can be trusted any more
estop   an :class:`~swingrl.rig.messages.EStop` engaged: zero, latched until an EStop with engaged=False
stop    the newest camera packet older than ``stop_after`` (or none since the trial start for that long), or no
        proprioception for ``stop_after``: zero
wait    the controller has not started: no camera packet, proprioception or context yet this trial: zero
hold    the newest camera packet older than ``hold_after``: the descent stops (no downward velocity, position held
        vertically); horizontal control continues on the estimate — bridging camera gaps is what the world model
        is for, and stopping horizontally would leave the payload swinging above the pins
run     the policy's command
======= ============================================================================================================

In *hold* and *run* the command is then limited: per axis to ±``max_speed``, its change from the previous sent
command to ``max_accel`` × the control period, and an axis that would carry the end-effector out of the workspace
box within one period (or further out of it) is zeroed. The zeros of the safety modes and of the workspace box are
not rate-limited: stopping at once is the safe action, and the rig's own drives decelerate. A non-finite proposal
is replaced by zero. The prior's gate G already keeps a simulated policy within the rig's default limits, so with
default settings a normal simulated episode passes unchanged (``tests/test_rig_runtime.py``).
"""

from __future__ import annotations

import math

import numpy as np

from swingrl.rig import messages
from swingrl.rig.config import SupervisorConfig
from swingrl.rig.messages import CameraPacket, Context, Proprio

# s: stamps computed as start + k·dt on both sides of the wire may differ in the last bits; a message this little
# after the tick's time is not from the future
STAMP_TOLERANCE = 1e-6
# m/s: a command beyond a speed or change limit by no more than this is the gate's own rounding (px + (x − px) is
# not always x): it passes untouched, so the agent commits what it would have committed in simulation
LIMIT_TOLERANCE = 1e-9

MODES = ("fault", "estop", "stop", "wait", "hold", "run")  # most severe first
ZERO_MODES = ("fault", "estop", "stop", "wait")

COUNTERS = {  # name -> what it counts (per trial: RigController.start zeroes them)
    "ticks": "control ticks",
    "packets_used": "camera packets accepted (the newest one is the estimator's packet)",
    "dropped_old": "camera packets captured before the trial start or before the newest packet used; contexts "
                   "older than the newest",
    "dropped_future": "messages stamped after the time of the tick that read them",
    "duplicates": "camera packets with the capture stamp of the newest one used; proprio with a stamp already held",
    "rejected_nonfinite": "messages with a NaN or an infinity (an e-stop engages whatever its stamp)",
    "rejected_implausible": "camera packets implying a payload faster than max_payload_speed; contexts with a "
                            "cable length or mass <= 0",
    "nonfinite_commands": "policy commands with a NaN or an infinity, replaced by zero",
    "limited": "ticks whose command the speed or acceleration limit changed",
    "workspace_clamps": "ticks with an axis zeroed by the workspace box",
    "stale_holds": "entries into mode hold",
    "stale_stops": "entries into mode stop",
    "estops": "e-stop engagements",
    "overruns": "ticks that skipped a control step (late by half a period or more) or computed longer than a period",
    "skipped_steps": "control steps no tick was run at (the previous command kept executing)",
    "early_ticks": "ticks within the control step of the previous tick (the previous proposal is supervised again)",
    "clock_jumps": "ticks whose time went backwards or jumped ahead by more than max_clock_jump",
}


def new_counters() -> dict[str, int]:
    return dict.fromkeys(COUNTERS, 0)


def _payload_position(packet: CameraPacket) -> tuple[float, float, float]:
    """(x, y) offset from the target and height above the seated pose: where the camera saw the payload (m)."""
    return (*packet.payload_offset, packet.height_error)


def camera_refusal(cfg: SupervisorConfig, packet: CameraPacket, now: float, trial_start: float,
                   newest: CameraPacket | None) -> str | None:
    """The counter of the input rule refusing a camera packet read at tick time ``now``, or None to use it."""
    if not messages.finite(packet):
        return "rejected_nonfinite"
    if packet.capture_stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    if packet.capture_stamp < trial_start - STAMP_TOLERANCE:
        return "dropped_old"
    if newest is None:
        return None
    if packet.capture_stamp == newest.capture_stamp:
        return "duplicates"
    if packet.capture_stamp < newest.capture_stamp:
        return "dropped_old"
    jump = math.dist(_payload_position(packet), _payload_position(newest))
    if jump > cfg.max_payload_speed * (packet.capture_stamp - newest.capture_stamp):
        return "rejected_implausible"
    return None


def proprio_refusal(message: Proprio, now: float) -> str | None:
    """The counter refusing a proprioception message, or None (out-of-order ones join the history in order)."""
    if not messages.finite(message):
        return "rejected_nonfinite"
    if message.stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    return None


def context_refusal(message: Context, now: float, newest: Context | None) -> str | None:
    """The counter refusing a context message, or None to make it the context."""
    if not messages.finite(message):
        return "rejected_nonfinite"
    if message.cable_length <= 0 or message.payload_mass <= 0:
        return "rejected_implausible"
    if message.stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    if newest is not None and message.stamp < newest.stamp:
        return "dropped_old"
    return None


class Supervisor:
    """The command rules and their latches (e-stop, fault); the input rules are the functions above."""

    def __init__(self, config: SupervisorConfig, control_dt: float, counters: dict[str, int]):
        self.config, self.control_dt, self.counters = config, control_dt, counters
        self.max_speed = np.asarray(config.max_speed, dtype=float)
        self.max_change = np.asarray(config.max_accel, dtype=float) * control_dt
        self.low, self.high = np.asarray(config.workspace_min, float), np.asarray(config.workspace_max, float)
        self.estop = False  # survives trial starts: only an explicit reset releases it
        self.fault: str | None = None
        self.mode = "wait"
        self.previous = np.zeros(3)  # the last command sent

    def start(self) -> None:
        """A new trial: the fault latch clears (the restart is its explicit reset); the e-stop latch does not."""
        self.fault, self.mode, self.previous = None, "wait", np.zeros(3)

    def on_estop(self, engaged: bool) -> None:
        if engaged and not self.estop:
            self.counters["estops"] += 1
        self.estop = engaged

    def latch_fault(self, reason: str) -> None:
        self.fault = self.fault or reason

    def mode_of(self, started: bool, camera_age: float, proprio_age: float) -> str:
        """The mode from the latches and the ages (s) of the newest camera packet and proprioception (since the
        trial start where there is none yet)."""
        cfg = self.config
        if self.fault is not None:
            return "fault"
        if self.estop:
            return "estop"
        if camera_age > cfg.stop_after or proprio_age > cfg.stop_after:
            return "stop"
        if not started:
            return "wait"
        return "hold" if camera_age > cfg.hold_after else "run"

    def command(self, proposal: np.ndarray | None, mode: str, ee_position) -> np.ndarray:
        """The final command of one tick in ``mode`` (:meth:`mode_of`) from the policy's ``proposal`` (None when
        it has not started) at the end-effector position ``ee_position`` (target frame, m; None if unknown)."""
        if mode != self.mode:
            if mode == "hold":
                self.counters["stale_holds"] += 1
            elif mode == "stop":
                self.counters["stale_stops"] += 1
        self.mode = mode
        if mode in ZERO_MODES:
            out = np.zeros(3)
        elif not np.all(np.isfinite(proposal)):
            self.counters["nonfinite_commands"] += 1
            out = np.zeros(3)
        else:
            out = self._limited(np.array(proposal, dtype=float))
            if mode == "hold" and out[2] < 0:
                out[2] = 0.0
            if ee_position is not None:
                self._keep_inside(out, np.asarray(ee_position, dtype=float))
        self.previous = out
        return out

    def _limited(self, v: np.ndarray) -> np.ndarray:
        """Speed, then acceleration limits; an axis within them (up to ``LIMIT_TOLERANCE``) is left bit for bit."""
        limited = False
        for axis in range(3):
            x, top, step, prev = v[axis], self.max_speed[axis], self.max_change[axis], self.previous[axis]
            bounded = math.copysign(top, x) if abs(x) > top + LIMIT_TOLERANCE else x
            change = bounded - prev
            if change > step + LIMIT_TOLERANCE:
                bounded = prev + step
            elif change < -step - LIMIT_TOLERANCE:
                bounded = prev - step
            if bounded != x:
                limited = True
                v[axis] = bounded
        if limited:
            self.counters["limited"] += 1
        return v

    def _keep_inside(self, v: np.ndarray, position: np.ndarray) -> None:
        ahead = position + v * self.control_dt
        out = ((ahead < self.low) & (v < 0)) | ((ahead > self.high) & (v > 0))
        if out.any():
            v[out] = 0.0
            self.counters["workspace_clamps"] += 1
