"""The wire schema between a rig and the SwingRL controller: one frozen dataclass per message, JSON on the wire.

Frames and units (SI throughout): the *target frame* is the world frame with z up and its origin at the centre of
the four pins at floor height, x and y along the pin rows. Timestamps are seconds on the *rig clock*: a monotonic
clock both sides share (``swingrl.rig.config.RigClock``: CLOCK_MONOTONIC since an agreed epoch, optionally
accelerated ×k); never wall-calendar time. A message's stamp is when its content was true (measured or captured),
not when it was sent.

=========== ============================ ==================================================================
key         message                      content
=========== ============================ ==================================================================
proprio     :class:`Proprio`             end-effector position (target frame) and velocity, at ``stamp``
camera      :class:`CameraPacket`        the payload entries of the 15-D task state at ``capture_stamp``
context     :class:`Context`             ξ = [L_eff, m, w_x, w_y] (cable length, payload mass, wind), measured
estop       :class:`EStop`               engaged=True latches a zero command; engaged=False is the explicit reset
command     :class:`Command`             the velocity command of one controller tick (controller → rig)
trial       :class:`Trial`               a trial starts (a fresh agent, tick 0 at ``stamp``), ends, or the server stops
=========== ============================ ==================================================================

Keys are published under a prefix (``swingrl/<rig>/``; ``transport``). Every message carries ``kind`` and the
schema ``version`` so a reader can refuse a message it does not understand in one line.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields

from swingrl import spaces

SCHEMA_VERSION = 1
Vector2 = tuple[float, float]
Vector3 = tuple[float, float, float]


class MessageError(ValueError):
    """A message that does not parse or does not fit the schema."""


@dataclass(frozen=True)
class Proprio:
    """End-effector state from the robot controller (rig → controller)."""

    stamp: float  # s, rig clock: when the state was measured
    ee_position: Vector3  # m, target frame (x, y offset from the target; z height above the floor)
    ee_velocity: Vector3  # m/s, target frame


@dataclass(frozen=True)
class CameraPacket:
    """The payload as the cameras saw it: rows 1–3 of the paper's observation table (rig → controller).

    ``swing_offset`` and ``swing_rate`` are the payload's horizontal position and velocity minus the
    end-effector's at the capture instant (the cameras ride on the end-effector)."""

    capture_stamp: float  # s, rig clock: when the frame was captured (not when it was processed or sent)
    swing_offset: Vector2  # m, r = p_payload,xy − p_ee,xy
    swing_rate: Vector2  # m/s, ṙ
    height_error: float  # m, payload height above its seated pose
    payload_vz: float  # m/s
    payload_offset: Vector2  # m, p_payload,xy − p_target,xy
    tilt: float  # rad, angle between the payload's z-axis and the vertical
    yaw: float  # rad, payload yaw about the vertical

    def camera_entries(self) -> list[float]:
        """The entries in the ``swingrl.spaces.CAMERA`` order of the 15-D task state."""
        return [*self.swing_offset, *self.swing_rate, self.height_error, self.payload_vz, *self.payload_offset,
                self.tilt, self.yaw]

    @classmethod
    def from_state(cls, capture_stamp: float, state) -> "CameraPacket":
        """The packet of a 15-D task state (its CAMERA entries), e.g. a simulated frame."""
        s = [float(x) for x in state]
        if len(s) != spaces.STATE_DIM:
            raise MessageError(f"a task state has {spaces.STATE_DIM} entries, got {len(s)}")
        r, rate = spaces.SWING_OFFSET.start, spaces.SWING_RATE.start
        pay = spaces.PAYLOAD_OFFSET.start
        return cls(capture_stamp, (s[r], s[r + 1]), (s[rate], s[rate + 1]), s[spaces.HEIGHT_ERROR.start],
                   s[spaces.PAYLOAD_VZ.start], (s[pay], s[pay + 1]), s[spaces.TILT.start], s[spaces.YAW.start])


@dataclass(frozen=True)
class Context:
    """The physical context ξ, measured on the rig (rig → controller)."""

    stamp: float  # s, rig clock
    cable_length: float  # m, L_eff
    payload_mass: float  # kg
    wind: Vector2  # m/s, horizontal wind at the payload, target frame

    def entries(self) -> list[float]:
        """ξ = [L_eff, m, w_x, w_y] (``swingrl.spaces`` context layout)."""
        return [self.cable_length, self.payload_mass, *self.wind]


@dataclass(frozen=True)
class EStop:
    """The emergency stop: ``engaged`` latches a zero command until a message with engaged=False (the reset)."""

    stamp: float  # s, rig clock
    engaged: bool


@dataclass(frozen=True)
class Command:
    """One controller tick's output (controller → rig): execute ``velocity`` from now until the next command."""

    stamp: float  # s, rig clock: when the tick computed it
    tick: int  # the controller's tick count since it started (10 Hz nominal)
    velocity: Vector3  # m/s, end-effector velocity, target frame, after the safety supervisor
    mode: str  # the supervisor's state: "run", "hold" (descent stopped), "stop" (zero, stale camera), "estop",
    # "wait" (zero: no camera packet, proprio or context yet this trial), "fault" (zero: clock jump, until a restart)


@dataclass(frozen=True)
class Trial:
    """The rig operator's trial boundaries (rig → controller server, not the controller): see ``TRIAL_EVENTS``."""

    stamp: float  # s, rig clock: for "start", the time of the controller's tick 0
    event: str  # one of TRIAL_EVENTS

    def __post_init__(self):
        if self.event not in TRIAL_EVENTS:
            raise MessageError(f"trial.event must be one of {', '.join(TRIAL_EVENTS)}, got {self.event!r}")


TRIAL_EVENTS = ("start", "end", "stop")  # restart the controller at ``stamp``; idle it; shut the server down
MESSAGES = {"proprio": Proprio, "camera": CameraPacket, "context": Context, "estop": EStop, "command": Command,
            "trial": Trial}
KIND = {cls: kind for kind, cls in MESSAGES.items()}


def encode(message) -> bytes:
    """JSON bytes of a message, with its ``kind`` and the schema ``version``."""
    return json.dumps({"kind": KIND[type(message)], "version": SCHEMA_VERSION, **asdict(message)},
                      allow_nan=True).encode()


def decode(payload: bytes | str):
    """A message from JSON bytes. Wrong kind, version, field set or types: :class:`MessageError`.

    Non-finite numbers are *not* refused here (they parse): the supervisor rejects and counts them, so a rig
    that sends NaN is reported, not silently dropped by the transport."""
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as err:
        raise MessageError(f"not a JSON message: {err}") from None
    if not isinstance(obj, dict):
        raise MessageError("a message is a JSON object")
    kind, version = obj.pop("kind", None), obj.pop("version", None)
    if kind not in MESSAGES:
        raise MessageError(f"unknown message kind {kind!r}; known: {', '.join(MESSAGES)}")
    if version != SCHEMA_VERSION:
        raise MessageError(f"{kind} message of schema version {version!r}; this controller reads {SCHEMA_VERSION}")
    cls = MESSAGES[kind]
    names = {f.name for f in fields(cls)}
    if set(obj) != names:
        raise MessageError(f"{kind} message needs fields {sorted(names)}, got {sorted(obj)}")
    values = {}
    for f in fields(cls):
        values[f.name] = _typed(kind, f.name, str(f.type), obj[f.name])
    return cls(**values)


def _typed(kind: str, name: str, annotation: str, value):
    def number(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise MessageError(f"{kind}.{name} must be a number, got {v!r}")
        return float(v)

    if annotation in ("Vector2", "Vector3"):
        size = 2 if annotation == "Vector2" else 3
        if not isinstance(value, list) or len(value) != size:
            raise MessageError(f"{kind}.{name} must be a list of {size} numbers, got {value!r}")
        return tuple(number(v) for v in value)
    if annotation == "float":
        return number(value)
    if annotation == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"{kind}.{name} must be an integer, got {value!r}")
        return value
    if annotation == "bool":
        if not isinstance(value, bool):
            raise MessageError(f"{kind}.{name} must be true or false, got {value!r}")
        return value
    if annotation == "str":
        if not isinstance(value, str):
            raise MessageError(f"{kind}.{name} must be a string, got {value!r}")
        return value
    raise AssertionError(f"no decoder for {annotation}")  # a schema field of a new type


def finite(message) -> bool:
    """Whether every number of a message is finite (the supervisor refuses the others)."""
    for f in fields(message):
        value = getattr(message, f.name)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, float) and not math.isfinite(v):
                return False
    return True
