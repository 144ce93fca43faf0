"""The rig runtime's settings and its clock. ``SupervisorConfig`` and ``RuntimeConfig`` travel in a bundle's
``controller.json`` (``swingrl.rig.bundle``), so the bundle alone defines what runs on the rig.

Defaults are the simulated rig's: the end-effector limits of ``swingrl.sim.config.ActuationLimits`` and the
10 Hz control period of ``EnvConfig``. A real rig states its own in ``controller.json`` before the first trial
(docs, "Running on your rig").
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields

from swingrl.sim.config import ActuationLimits, EnvConfig, OutcomeConfig

_LIMITS = ActuationLimits()
MAX_COMMAND_LIFETIME_PERIODS = 5  # a command valid for longer would let a dead controller move the robot too long
_REACH = OutcomeConfig().workspace_radius


# The physical ceilings no setting may exceed: a limit above them is no limit at all for a hoisting rig (a typo of
# 100 m/s, a ±1e9 m box), so a bundle stating one is refused, not run. They bound the settings, not the defaults.
CEILINGS = {
    "max_speed": 1.0,  # m/s per axis: above an industrial arm's reduced speed for work beside people (ISO 10218)
    "max_accel": 5.0,  # m/s² per axis
    "workspace": 5.0,  # m: every coordinate of the box within ±5 m of the target (z from 0)
    "hold_after": 10.0, "stop_after": 10.0,  # s
    "proprio_stale_after": 1.0,  # s
    "max_payload_speed": 10.0,  # m/s
    "max_clock_jump": 5.0,  # s
}


@dataclass(frozen=True)
class SupervisorConfig:
    """The always-on safety rules between the policy and the robot (``swingrl.rig.supervisor``). Every setting is
    checked here, finite and within ``CEILINGS``: no value can switch a rule off."""

    # m/s per axis on the final command, and m/s² per axis between two commands
    max_speed: tuple[float, float, float] = (_LIMITS.max_speed_xy, _LIMITS.max_speed_xy, _LIMITS.max_speed_z)
    max_accel: tuple[float, float, float] = (_LIMITS.max_accel_xy, _LIMITS.max_accel_xy, _LIMITS.max_accel_z)
    workspace_min: tuple[float, float, float] = (-_REACH, -_REACH, 0.0)  # m, end-effector box, target frame
    workspace_max: tuple[float, float, float] = (_REACH, _REACH, 2.0)
    # s since the newest camera packet was captured: stop the descent and hold position / zero command, reported.
    # A simulated rig must not trip them, or its trials through the wire are not the paper's. On the hardest
    # channel of Table IV, L5:injected_loss=0.5, the newest packet is more than 10 steps (1 s) old at some step of
    # 74.8 % of the tuning episodes 10000-11999 (full 300-step channel realisations), more than 30 steps in 0.1 %,
    # at most 36 steps; on L5 at most 20. Hence 3 s and 5 s rather than 1 s and 3 s
    # (`python -m pytest tests/test_supervisor.py -k thresholds -s` prints these numbers and checks the defaults).
    hold_after: float = 3.0
    stop_after: float = 5.0
    # s since the newest proprioception was measured: zero command. A robot streams its state every period; three
    # periods without it mean the robot side or the link is gone, and the workspace box would be checked blind
    proprio_stale_after: float = 0.3
    max_payload_speed: float = 3.0  # m/s; a packet implying a faster payload motion since the last is rejected
    max_clock_jump: float = 1.0  # s; a tick more than this late (or any backwards step) is a clock jump

    def __post_init__(self):
        for name in ("max_speed", "max_accel", "workspace_min", "workspace_max"):
            values = getattr(self, name)
            if not isinstance(values, tuple) or len(values) != 3 or not all(map(_real, values)):
                raise ValueError(f"supervisor {name} needs 3 finite numbers (x, y, z), got {values!r}")
        for name in ("hold_after", "stop_after", "proprio_stale_after", "max_payload_speed", "max_clock_jump"):
            if not _real(getattr(self, name)):
                raise ValueError(f"supervisor {name} must be a finite number, got {getattr(self, name)!r}")
        for name in ("max_speed", "max_accel"):
            if not all(0 < v <= CEILINGS[name] for v in getattr(self, name)):
                raise ValueError(f"supervisor {name} must lie in (0, {CEILINGS[name]:g}] per axis, got "
                                 f"{getattr(self, name)}")
        reach = CEILINGS["workspace"]
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max)):
            raise ValueError(f"empty workspace box {self.workspace_min} … {self.workspace_max}")
        if any(abs(v) > reach for v in (*self.workspace_min, *self.workspace_max)) or self.workspace_min[2] < 0:
            raise ValueError(f"the workspace box must lie within ±{reach:g} m of the target and above the floor "
                             f"(z >= 0), got {self.workspace_min} … {self.workspace_max}")
        if not 0 < self.hold_after < self.stop_after <= CEILINGS["stop_after"]:
            raise ValueError(f"need 0 < hold_after < stop_after <= {CEILINGS['stop_after']:g} s, got "
                             f"{self.hold_after} and {self.stop_after}")
        for name in ("proprio_stale_after", "max_payload_speed", "max_clock_jump"):
            if not 0 < getattr(self, name) <= CEILINGS[name]:
                raise ValueError(f"supervisor {name} must lie in (0, {CEILINGS[name]:g}], got {getattr(self, name)}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "SupervisorConfig":
        return cls(**_fields_of(cls, data))


def _real(value) -> bool:
    """A finite int or float (not a bool, a string or None)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class RuntimeConfig:
    """How the controller ticks."""

    control_dt: float = EnvConfig().control_dt  # s, one tick (10 Hz); the policy was trained at this period
    # s: every command is valid for this long after its stamp (three periods: one lost or late command is bridged,
    # a dead controller is not); the rig brings the end effector to rest once its newest command has expired
    command_lifetime: float = 0.3

    def __post_init__(self):
        if not (_real(self.control_dt) and _real(self.command_lifetime)):
            raise ValueError(f"control_dt and command_lifetime must be finite numbers, got {self.control_dt!r} and "
                             f"{self.command_lifetime!r}")
        if not (0.001 <= self.control_dt <= 1.0):
            raise ValueError(f"control_dt must lie in 0.001 … 1 s, got {self.control_dt}")
        if not (self.control_dt < self.command_lifetime <= MAX_COMMAND_LIFETIME_PERIODS * self.control_dt):
            raise ValueError(f"command_lifetime must be more than one control period ({self.control_dt} s) and at "
                             f"most {MAX_COMMAND_LIFETIME_PERIODS} periods, got {self.command_lifetime}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "RuntimeConfig":
        return cls(**_fields_of(cls, data))


def _fields_of(cls, data: dict) -> dict:
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} must be a JSON object, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    if set(data) != names:
        raise ValueError(f"{cls.__name__} needs {sorted(names)}, got {sorted(data)}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}


@dataclass(frozen=True)
class RigClock:
    """Rig time in seconds: ``scale`` × (CLOCK_MONOTONIC − ``epoch``). CLOCK_MONOTONIC is one clock for every
    process of a machine, so two processes given the same epoch and scale agree on the time; ``scale`` > 1 runs
    a simulated rig accelerated ×k (both sides must be told the same k)."""

    epoch: float  # s, a time.monotonic() reading both sides agreed on
    scale: float = 1.0

    def __post_init__(self):
        if not self.scale > 0:
            raise ValueError(f"clock scale must be positive, got {self.scale}")

    @classmethod
    def starting_now(cls, scale: float = 1.0) -> "RigClock":
        return cls(time.monotonic(), scale)

    def now(self) -> float:
        return (time.monotonic() - self.epoch) * self.scale

    def sleep_until(self, rig_time: float) -> None:
        """Sleep until the rig clock reads ``rig_time`` (returns at once if it has passed)."""
        delay = (rig_time - self.now()) / self.scale
        if delay > 0:
            time.sleep(delay)
