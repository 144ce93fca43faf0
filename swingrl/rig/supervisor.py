"""The safety supervisor: always-on rules between the policy and the robot, independent of the policy.

It reads the rig's messages and the policy's proposed command, never the policy's internals, so it holds whatever
runs above it (another bundle, a bug in an estimator). Its settings are checked before it runs
(:class:`~swingrl.rig.config.SupervisorConfig`: finite, within physical ceilings, and no higher than the bundle's
actuation limits). Two kinds of rules, each counted in ``COUNTERS``:

*Input rules* decide which messages reach the estimator (:func:`camera_refusal`, :func:`proprio_refusal`,
:func:`context_refusal`): a message with a non-finite number is rejected, and so is one with an absurd magnitude
(beyond ``MAX_MAGNITUDE``: no rig quantity in metres, seconds of swing, radians or kilograms comes near it); a
message stamped after the tick's time is from the future and dropped. Proprioception must be plausible: inside the
workspace box widened by ``PROPRIO_MARGIN``, no axis faster than twice ``max_speed`` (plus ``SPEED_MARGIN``), and
no farther from the newest one than that speed explains. A camera packet must show a payload hanging from the end
effector (within the cable length of the plate, below it: :func:`hangs_below`; so the first packet of a trial is
checked too, against the proprioception at its capture instant and the context); one captured before the trial
start, or not after the newest packet used, is old (or, with the same capture stamp, a duplicate) and dropped; a
packet whose payload position moved farther than ``max_payload_speed`` × the time between the two captures since
the last accepted one is implausible and rejected. A refused packet never reaches the world model.

*Command rules* (:meth:`Supervisor.command`) make the final command from the proposal, in modes (most severe
first; the mode travels in every :class:`~swingrl.rig.messages.Command`):

======= ============================================================================================================
fault   a clock jump (``runtime``) or a non-finite proposal from the policy: zero, latched until the next trial
        start — nothing computed from a broken clock or a broken policy can be trusted any more
estop   an :class:`~swingrl.rig.messages.EStop` engaged: zero, latched until an EStop with engaged=False stamped
        after the engagement
idle    no trial: between trials, before the first, after a refused start: zero
stop    the newest camera packet older than ``stop_after`` (or none since the trial start for that long), or the
        newest proprioception older than ``proprio_stale_after``, or — once the rig has sent a camera heartbeat
        (:class:`~swingrl.rig.messages.CameraAlive`) this trial — the newest heartbeat older than that: zero
wait    the controller has not started: no camera packet, proprioception or context yet this trial: zero
hold    the newest camera packet older than ``hold_after``: the descent stops (no downward velocity, position held
        vertically); horizontal control continues on the estimate — bridging camera gaps is what the world model
        is for, and stopping horizontally would leave the payload swinging above the pins
run     the policy's command
======= ============================================================================================================

In *hold* and *run* the command is then limited: per axis to ±``max_speed``; its change to ``max_accel`` × one
control period per control step of rig time (measured from the last command of the previous step, so ticks that
come early or late within a step cannot ramp faster); and an axis that would carry the end effector out of the
workspace box before the command expires (or further out of it) is zeroed. The box is checked against the end effector's
position *dead-reckoned* from the newest proprioception with the commands sent since (``runtime``), not against
a stale measurement.

A zero command — every zero mode, and an axis zeroed by the box — is a controlled stop (IEC 60204-1 stop category
2: the drives stay powered and decelerate within the robot's own limits); it is not rate-limited here, because
stopping is the safe action and the rig side decelerates: docs/rig.md states the deceleration the robot interface
must apply, and that it must also stop on its own once the newest command's ``valid_until`` has passed. The
hardware e-stop chain (category 0 or 1) stays the rig's. The prior's gate G already keeps a simulated policy
within the rig's default limits, so with default settings a normal simulated episode passes unchanged
(``tests/test_rig_runtime.py``).
"""

from __future__ import annotations

import math

import numpy as np

from swingrl.rig import messages
from swingrl.rig.config import SupervisorConfig
from swingrl.rig.messages import CameraPacket, Context, Proprio
from swingrl.sim.geometry import Geometry

# s: stamps computed as start + k·dt on both sides of the wire may differ in the last bits; a message this little
# after the tick's time is not from the future
STAMP_TOLERANCE = 1e-6
# m/s: a command beyond a speed or change limit by no more than this is the gate's own rounding (px + (x − px) is
# not always x): it passes untouched, so the agent commits what it would have committed in simulation
LIMIT_TOLERANCE = 1e-9

MODES = ("fault", "estop", "idle", "stop", "wait", "hold", "run")  # most severe first
ZERO_MODES = ("fault", "estop", "idle", "stop", "wait")

MAX_MAGNITUDE = 100.0  # m, m/s, rad, kg: any non-stamp number of an input beyond this is absurd, whatever its unit
PROPRIO_MARGIN = 0.5  # m: proprioception outside the workspace box widened by this is not the robot we command
SPEED_MARGIN = 0.1  # m/s: on top of twice max_speed, what a measured end-effector speed may reach
POSE_MARGIN = 0.1  # m: slack of the "payload hangs from the plate" rule (noise, interpolation, cable stretch)
_GEOMETRY = Geometry()

COUNTERS = {  # name -> what it counts (per trial: RigController.start zeroes them)
    "ticks": "control ticks",
    "packets_used": "camera packets accepted (the newest one is the estimator's packet)",
    "dropped_old": "camera packets captured before the trial start or before the newest packet used; contexts "
                   "older than the newest",
    "dropped_future": "messages stamped after the time of the tick that read them",
    "duplicates": "camera packets with the capture stamp of the newest one used; proprio with a stamp already held",
    "rejected_nonfinite": "messages with a NaN or an infinity (an e-stop engages whatever its stamp)",
    "rejected_absurd": "messages with a number beyond MAX_MAGNITUDE (stamps aside)",
    "rejected_implausible": "camera packets implying a payload faster than max_payload_speed or not hanging from the "
                            "end effector; proprio outside the widened box, too fast or jumping; contexts with a "
                            "cable length or mass <= 0 or beyond the physical",
    "unverifiable": "camera packets that came before any proprioception and context to check them against",
    "nonfinite_commands": "policy commands with a NaN or an infinity: zero, and mode fault latched",
    "stale_releases": "e-stop releases stamped at or before the engagement they would release",
    "dropped_overflow": "inputs dropped because the inbox of their kind was full (the oldest go first)",
    "dropped_idle": "inputs that arrived while no trial ran (an e-stop still acts)",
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


def absurd(message, stamps=("stamp", "capture_stamp")) -> bool:
    """Whether a number of the message other than its stamp lies beyond ``MAX_MAGNITUDE``."""
    for name in messages.field_names(message):
        if name in stamps:
            continue
        value = getattr(message, name)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, float) and abs(v) > MAX_MAGNITUDE:
                return True
    return False


def hangs_below(packet: CameraPacket, ee_position, cable_length: float) -> bool:
    """Whether the packet shows a payload hanging from an end effector at ``ee_position`` (target frame, m): its
    swing offset and its position relative to the plate within the cable length, its centre below the plate and
    no lower than taut cables hold it (each with ``POSE_MARGIN``)."""
    reach = cable_length + POSE_MARGIN
    relative = np.subtract(packet.payload_offset, ee_position[:2])
    drop = ee_position[2] - (packet.height_error + _GEOMETRY.half_height)  # plate to payload centre, m
    lowest = _GEOMETRY.half_height + cable_length + 0.5 * _GEOMETRY.ee_size[2] + POSE_MARGIN
    return bool(math.hypot(*packet.swing_offset) <= reach and math.hypot(*relative) <= reach
                and -POSE_MARGIN <= drop <= lowest)


def camera_refusal(cfg: SupervisorConfig, packet: CameraPacket, now: float, trial_start: float,
                   newest: CameraPacket | None, ee_position=None, cable_length: float | None = None) -> str | None:
    """The counter of the input rule refusing a camera packet read at tick time ``now``, or None to use it.
    ``ee_position``: the end effector at the capture instant; ``cable_length``: the context's (None: unknown)."""
    if not messages.finite(packet):
        return "rejected_nonfinite"
    if absurd(packet):
        return "rejected_absurd"
    if packet.capture_stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    if packet.capture_stamp < trial_start - STAMP_TOLERANCE:
        return "dropped_old"
    if ee_position is None or cable_length is None:
        return "unverifiable"
    if not hangs_below(packet, ee_position, cable_length):
        return "rejected_implausible"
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


def camera_alive_refusal(message, now: float) -> str | None:
    """The counter refusing a camera heartbeat, or None: a non-finite stamp, or one from the future."""
    if not messages.finite(message):
        return "rejected_nonfinite"
    if message.stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    return None


def proprio_refusal(cfg: SupervisorConfig, message: Proprio, now: float, newest: Proprio | None) -> str | None:
    """The counter refusing a proprioception message, or None (out-of-order ones join the history in order)."""
    if not messages.finite(message):
        return "rejected_nonfinite"
    if absurd(message):
        return "rejected_absurd"
    if message.stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    for axis in range(3):  # plain floats: this runs for every proprio message, numpy's overhead would dominate
        top = 2 * cfg.max_speed[axis] + SPEED_MARGIN
        x = message.ee_position[axis]
        if not (cfg.workspace_min[axis] - PROPRIO_MARGIN <= x <= cfg.workspace_max[axis] + PROPRIO_MARGIN
                and abs(message.ee_velocity[axis]) <= top):
            return "rejected_implausible"
        moved = abs(x - newest.ee_position[axis]) if newest is not None else 0.0
        if newest is not None and moved > top * abs(message.stamp - newest.stamp) + POSE_MARGIN:
            return "rejected_implausible"
    return None


MAX_CABLE_LENGTH, MAX_PAYLOAD_MASS = 10.0, 1000.0  # m, kg: a context beyond these is not a hoisting rig's


def context_refusal(message: Context, now: float, newest: Context | None) -> str | None:
    """The counter refusing a context message, or None to make it the context."""
    if not messages.finite(message):
        return "rejected_nonfinite"
    if absurd(message):
        return "rejected_absurd"
    if not (0 < message.cable_length <= MAX_CABLE_LENGTH and 0 < message.payload_mass <= MAX_PAYLOAD_MASS):
        return "rejected_implausible"
    if message.stamp > now + STAMP_TOLERANCE:
        return "dropped_future"
    if newest is not None and message.stamp < newest.stamp:
        return "dropped_old"
    return None


class Supervisor:
    """The command rules and their latches (e-stop, fault); the input rules are the functions above."""

    def __init__(self, config: SupervisorConfig, control_dt: float, counters: dict[str, int],
                 horizon: float | None = None):
        if not config.proprio_stale_after >= control_dt:
            raise ValueError(f"supervisor proprio_stale_after ({config.proprio_stale_after} s) is shorter than the "
                             f"control period ({control_dt} s): proprioception would always be stale")
        self.config, self.control_dt, self.counters = config, control_dt, counters
        self.horizon = control_dt if horizon is None else horizon  # s a command may execute (its lifetime)
        self.max_speed = np.asarray(config.max_speed, dtype=float)
        self.max_change = np.asarray(config.max_accel, dtype=float) * control_dt  # per control step
        self.low, self.high = np.asarray(config.workspace_min, float), np.asarray(config.workspace_max, float)
        self.estop = False  # survives trial starts: only an explicit reset releases it
        self.estop_stamp = -math.inf  # rig time of the engagement: a release must be stamped after it
        self.fault: str | None = None
        self.mode = "idle"
        self.previous = np.zeros(3)  # the last command sent
        self._base, self._base_step = np.zeros(3), None  # the last command of the step before the current one

    def start(self) -> None:
        """A new trial: the fault latch clears (the restart is its explicit reset); the e-stop latch does not."""
        self.fault, self.mode, self.previous = None, "wait", np.zeros(3)
        self._base, self._base_step = np.zeros(3), None

    def end(self) -> None:
        """No trial from now on: mode idle (zero) until the next start."""
        self.mode, self.previous = "idle", np.zeros(3)

    def engage(self, stamp: float, now: float) -> None:
        """An engagement, whatever its stamp; releases must be stamped after it (after ``now`` if its own stamp is
        not a finite time up to now)."""
        if not self.estop:
            self.counters["estops"] += 1
        self.estop = True
        self.estop_stamp = stamp if math.isfinite(stamp) and stamp <= now else now

    def release(self, stamp: float) -> bool:
        """A reset: it releases only an engagement stamped before it (an older release, replayed or reordered, is
        refused: the caller counts it as ``stale_releases``)."""
        if self.estop and stamp <= self.estop_stamp:
            return False
        self.estop = False
        return True

    def latch_fault(self, reason: str) -> None:
        self.fault = self.fault or reason

    def mode_of(self, started: bool, camera_age: float, proprio_age: float, alive_age: float | None = None) -> str:
        """The mode from the latches and the ages (s) of the newest camera packet and proprioception (since the
        trial start where there is none yet), and of the camera's newest heartbeat (None: the rig sends none)."""
        cfg = self.config
        if self.fault is not None:
            return "fault"
        if self.estop:
            return "estop"
        if camera_age > cfg.stop_after or proprio_age > cfg.proprio_stale_after:
            return "stop"
        if alive_age is not None and alive_age > cfg.proprio_stale_after:  # the camera pipeline is dead, not lossy
            return "stop"
        if not started:
            return "wait"
        return "hold" if camera_age > cfg.hold_after else "run"

    def command(self, proposal: np.ndarray | None, mode: str, step: int, position) -> np.ndarray:
        """The final command of one tick at control ``step`` in ``mode`` (:meth:`mode_of`) from the policy's
        ``proposal`` (None when it has not started), the end effector dead-reckoned at ``position`` (target frame,
        m; None if unknown). A non-finite proposal latches mode fault."""
        if mode not in ZERO_MODES and not np.all(np.isfinite(proposal)):
            self.counters["nonfinite_commands"] += 1
            self.latch_fault("the policy proposed a non-finite command")
            mode = "fault"
        if mode != self.mode:
            if mode == "hold":
                self.counters["stale_holds"] += 1
            elif mode == "stop":
                self.counters["stale_stops"] += 1
        self.mode = mode
        if self._base_step is None or step > self._base_step:  # the first tick of a control step
            self._base, self._base_step = self.previous.copy(), step
        if mode in ZERO_MODES:
            out = np.zeros(3)
        else:
            out = self._limited(np.array(proposal, dtype=float))
            if mode == "hold" and out[2] < 0:
                out[2] = 0.0
            if position is not None:
                self._keep_inside(out, np.asarray(position, dtype=float))
        self.previous = out
        return out

    def _limited(self, v: np.ndarray) -> np.ndarray:
        """Speed, then acceleration limits (from the last command of the previous step); an axis within them (up to
        ``LIMIT_TOLERANCE``) is left bit for bit."""
        limited = False
        for axis in range(3):
            x, top, step, prev = v[axis], self.max_speed[axis], self.max_change[axis], self._base[axis]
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
        ahead = position + v * self.horizon  # where the command could take it before it expires
        out = ((ahead < self.low) & (v < 0)) | ((ahead > self.high) & (v > 0))
        if out.any():
            v[out] = 0.0
            self.counters["workspace_clamps"] += 1
