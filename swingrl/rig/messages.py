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
camera_alive :class:`CameraAlive`        the camera pipeline processed a frame captured at ``stamp`` (seen or not)
context     :class:`Context`             ξ = [L_eff, m, w_x, w_y] (cable length, payload mass, wind), measured
estop       :class:`EStop`               engaged=True latches a zero command; engaged=False is the explicit reset
command     :class:`Command`             the velocity command of one controller tick, valid until a stated time
trial       :class:`Trial`               a trial starts (a fresh agent, tick 0 at ``stamp``), ends, or the server stops
=========== ============================ ==================================================================

Keys are published under a prefix (``swingrl/<rig>/``; ``transport``). Every message carries ``kind`` and the
schema ``version`` so a reader can refuse a message it does not understand in one line. :func:`decode` never
raises anything but :class:`MessageError`, whatever the bytes (too long, too deep, numbers too large for a float).

A :class:`Command` expires: the rig executes it until ``valid_until`` at most, and with no valid command it brings
the end effector to rest (docs/rig.md, "What the robot side must do"), so a controller that crashes, stalls or loses
the network stops the robot within the expiry plus the deceleration.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, fields

from swingrl import spaces

SCHEMA_VERSION = 2  # 2: Command.valid_until
MAX_PAYLOAD_BYTES = 4096  # the longest message (a camera packet) is ~300 bytes; a larger payload is refused unread
MAX_NESTING = 3  # a message is an object of numbers, strings, booleans and lists of numbers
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
class CameraAlive:
    """The camera pipeline's heartbeat, one per processed frame whether or not it saw the payload (rig →
    controller): a lost frame (occlusion, a failed detection) still beats, a dead pipeline does not, so the
    supervisor can stop at once on a dead camera while it bridges lost frames on the world model."""

    stamp: float  # s, rig clock: when the processed frame was captured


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
    """One controller tick's output (controller → rig): execute ``velocity`` from now until the next command, and
    never after ``valid_until``: a rig holding no valid command brings the end effector to rest."""

    stamp: float  # s, rig clock: when the tick computed it
    tick: int  # the controller's step index in its trial (10 Hz nominal); -1 while idle between trials
    velocity: Vector3  # m/s, end-effector velocity, target frame, after the safety supervisor
    mode: str  # the supervisor's state (swingrl.rig.supervisor.MODES): "run", "hold" (descent stopped), "stop"
    # (zero, stale input), "estop", "wait" (zero: not started), "fault" (zero, latched), "idle" (zero: no trial)
    valid_until: float  # s, rig clock: the command's expiry (stamp + a few control periods)


@dataclass(frozen=True)
class Trial:
    """The rig operator's trial boundaries (rig → controller server, not the controller): see ``TRIAL_EVENTS``."""

    stamp: float  # s, rig clock: for "start", the time of the controller's tick 0
    event: str  # one of TRIAL_EVENTS

    def __post_init__(self):
        if self.event not in TRIAL_EVENTS:
            raise MessageError(f"trial.event must be one of {', '.join(TRIAL_EVENTS)}, got {self.event!r}")


TRIAL_EVENTS = ("start", "end", "stop")  # restart the controller at ``stamp``; idle it; shut the server down
MESSAGES = {"proprio": Proprio, "camera": CameraPacket, "camera_alive": CameraAlive, "context": Context,
            "estop": EStop, "command": Command, "trial": Trial}
KIND = {cls: kind for kind, cls in MESSAGES.items()}


def encode(message) -> bytes:
    """JSON bytes of a message, with its ``kind`` and the schema ``version``."""
    fields_ = {name: getattr(message, name) for name in field_names(message)}  # flat: tuples go out as arrays
    return json.dumps({"kind": KIND[type(message)], "version": SCHEMA_VERSION, **fields_}, allow_nan=True).encode()


def decode(payload: bytes | str):
    """A message from JSON bytes. Wrong kind, version, field set or types: :class:`MessageError`.

    Non-finite numbers are *not* refused here (they parse): the supervisor rejects and counts them, so a rig
    that sends NaN is reported, not silently dropped by the transport."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError(f"a payload of {len(payload)} bytes; a message has at most {MAX_PAYLOAD_BYTES}")
    if _nesting(payload) > MAX_NESTING:
        raise MessageError(f"a payload nested deeper than {MAX_NESTING} levels is not a message")
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        raise MessageError(f"not a JSON message: {_short(err)}") from None
    if not isinstance(obj, dict):
        raise MessageError("a message is a JSON object")
    kind, version = obj.pop("kind", None), obj.pop("version", None)
    if not isinstance(kind, str) or kind not in MESSAGES:
        raise MessageError(f"unknown message kind {_short(kind)}; known: {', '.join(MESSAGES)}")
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise MessageError(f"{kind} message of schema version {_short(version)}; this controller reads "
                           f"{SCHEMA_VERSION}")
    cls = MESSAGES[kind]
    schema = _SCHEMA[cls]
    if obj.keys() != schema.keys():
        raise MessageError(f"{kind} message needs fields {sorted(schema)}, got {_short(sorted(map(str, obj)))}")
    return cls(**{name: _typed(kind, name, annotation, obj[name]) for name, annotation in schema.items()})


def _number(kind: str, name: str, v) -> float:
    if v.__class__ is float:  # the common case, first
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MessageError(f"{kind}.{name} must be a number, got {_short(v)}")
    try:
        return float(v)
    except OverflowError:  # an integer literal beyond a float's range
        raise MessageError(f"{kind}.{name} is an integer too large for a float") from None


def _typed(kind: str, name: str, annotation: str, value):
    if annotation == "float":
        return _number(kind, name, value)
    if annotation in ("Vector2", "Vector3"):
        size = 2 if annotation == "Vector2" else 3
        if not isinstance(value, list) or len(value) != size:
            raise MessageError(f"{kind}.{name} must be a list of {size} numbers, got {_short(value)}")
        return tuple([_number(kind, name, v) for v in value])
    if annotation == "int":
        if isinstance(value, bool) or not isinstance(value, int) or abs(value) > 2**53:
            raise MessageError(f"{kind}.{name} must be an integer of at most 2**53, got {_short(value)}")
        return value
    if annotation == "bool":
        if not isinstance(value, bool):
            raise MessageError(f"{kind}.{name} must be true or false, got {_short(value)}")
        return value
    if annotation == "str":
        if not isinstance(value, str):
            raise MessageError(f"{kind}.{name} must be a string, got {_short(value)}")
        return value
    raise AssertionError(f"no decoder for {annotation}")  # a schema field of a new type


def _nesting(payload: bytes | str) -> int:
    """The deepest bracket nesting of a JSON text, counted without parsing it (brackets inside strings too, which
    only overcounts: no field of a message holds a bracket)."""
    text = payload.decode("utf-8", "replace") if isinstance(payload, bytes) else payload
    depth = deepest = 0
    for ch in _BRACKETS.findall(text):  # the brackets only, picked out in C: a message has a handful
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def _short(value, limit: int = 80) -> str:
    """A value for an error line, cut to ``limit`` characters (a hostile payload must not flood the log)."""
    text = repr(value) if not isinstance(value, BaseException) else str(value)
    return text if len(text) <= limit else text[:limit] + "…"


def field_names(message) -> tuple[str, ...]:
    """The field names of a message's class (``dataclasses.fields`` is slow per call: they are looked up once)."""
    return _FIELD_NAMES[type(message)]


_SCHEMA = {cls: {f.name: str(f.type) for f in fields(cls)} for cls in MESSAGES.values()}  # field -> annotation
_FIELD_NAMES = {cls: tuple(schema) for cls, schema in _SCHEMA.items()}
_BRACKETS = re.compile(r"[\[\]{}]")


def finite(message) -> bool:
    """Whether every number of a message is finite (the supervisor refuses the others)."""
    for name in field_names(message):
        value = getattr(message, name)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, float) and not math.isfinite(v):
                return False
    return True
