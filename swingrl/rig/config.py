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


@dataclass(frozen=True)
class SupervisorConfig:
    """The always-on safety rules between the policy and the robot (``swingrl.rig.supervisor``)."""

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
    max_payload_speed: float = 3.0  # m/s; a packet implying a faster payload motion since the last is rejected
    max_clock_jump: float = 1.0  # s; a tick more than this late (or any backwards step) is a clock jump

    def __post_init__(self):
        for name in ("max_speed", "max_accel", "workspace_min", "workspace_max"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"supervisor {name} needs 3 entries (x, y, z), got {getattr(self, name)}")
        if min(self.max_speed) <= 0 or min(self.max_accel) <= 0:
            raise ValueError("supervisor max_speed and max_accel must be positive")
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max)):
            raise ValueError(f"empty workspace box {self.workspace_min} … {self.workspace_max}")
        if not 0 < self.hold_after < self.stop_after:
            raise ValueError(f"need 0 < hold_after < stop_after, got {self.hold_after} and {self.stop_after}")
        if self.max_payload_speed <= 0 or self.max_clock_jump <= 0:
            raise ValueError("max_payload_speed and max_clock_jump must be positive")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "SupervisorConfig":
        return cls(**_fields_of(cls, data))


@dataclass(frozen=True)
class RuntimeConfig:
    """How the controller ticks."""

    control_dt: float = EnvConfig().control_dt  # s, one tick (10 Hz); the policy was trained at this period
    # s: every command is valid for this long after its stamp (three periods: one lost or late command is bridged,
    # a dead controller is not); the rig brings the end effector to rest once its newest command has expired
    command_lifetime: float = 0.3

    def __post_init__(self):
        if not (math.isfinite(self.control_dt) and 0.001 <= self.control_dt <= 1.0):
            raise ValueError(f"control_dt must lie in 0.001 … 1 s, got {self.control_dt}")
        if not (math.isfinite(self.command_lifetime)
                and self.control_dt < self.command_lifetime <= MAX_COMMAND_LIFETIME_PERIODS * self.control_dt):
            raise ValueError(f"command_lifetime must be more than one control period ({self.control_dt} s) and at "
                             f"most {MAX_COMMAND_LIFETIME_PERIODS} periods, got {self.command_lifetime}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "RuntimeConfig":
        return cls(**_fields_of(cls, data))


def _fields_of(cls, data: dict) -> dict:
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
