"""The difficulty ladder L0–L5 (paper Table I) as data.

Each row is a frozen dataclass; nothing else in the code base hard-codes a clearance, a wind band or a loss
rate. Ranges are ``(low, high)`` tuples sampled uniformly per episode by :mod:`swingrl.sim.scenario`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

NOMINAL_CABLE_LENGTH = 0.50  # m, the rig's cable
NOMINAL_PAYLOAD_MASS = 6.15  # kg, the rig's payload


@dataclass(frozen=True)
class ChannelSpec:
    """Camera channel of a level. ``delays`` are in control periods (0.1 s each)."""

    noise: float = 0.0  # std of camera-entry noise as a fraction of each entry's scale (spaces.STATE_SCALE)
    delays: tuple[int, ...] = (0,)  # per-episode delay drawn uniformly from this set
    loss_rate: tuple[float, float] = (0.0, 0.0)  # stationary loss probability, drawn per episode
    mean_burst_length: float = 3.0  # control steps; mean length of a run of lost frames (Gilbert–Elliott)


@dataclass(frozen=True)
class Level:
    name: str
    title: str
    cable_links: int  # links per cable chain
    clearance: float  # m, socket half-width minus pin radius
    start_offset: tuple[float, float]  # m, horizontal distance of the start from the target
    start_speed: tuple[float, float]  # m/s, initial horizontal payload speed (swing)
    start_tilt: tuple[float, float]  # rad, initial swing angle of the suspension
    wind_speed: tuple[float, float]  # m/s, mean wind speed band (0, 0) = no wind
    gusts: bool  # in-episode drift of wind speed and direction
    cable_length: tuple[float, float]  # m
    payload_mass: tuple[float, float]  # kg
    damping_spread: float  # ± fraction of cable joint damping, drawn per episode
    link_mass_spread: float  # ± fraction of cable link mass, drawn per episode
    channel: ChannelSpec
    stiff_cable: bool = False  # L0: bending springs keep the 4-link chain straight

    def replace(self, **changes) -> "Level":
        """A copy with some fields changed (ablations: another wind band, delay or loss rate)."""
        return dataclasses.replace(self, **changes)


_EXACT = ChannelSpec()
_REAL = ChannelSpec(noise=0.02, delays=(0, 1, 2), loss_rate=(0.0, 0.5))
_DIVERSE = dict(
    cable_links=10,
    clearance=0.0075,
    start_offset=(0.0, 0.120),
    start_speed=(0.0, 0.15),
    start_tilt=(0.0, 0.0349066),  # 2 degrees
    cable_length=(0.40, 0.60),
    payload_mass=(5.5, 7.0),
    damping_spread=0.20,
    link_mass_spread=0.10,
)

_NOMINAL_RIG = dict(  # no physical randomisation: L0's system and the rig's (L5)
    cable_length=(NOMINAL_CABLE_LENGTH, NOMINAL_CABLE_LENGTH),
    payload_mass=(NOMINAL_PAYLOAD_MASS, NOMINAL_PAYLOAD_MASS),
    damping_spread=0.0,
    link_mass_spread=0.0,
)

LEVELS: dict[str, Level] = {
    # L0 keeps the nominal rig, exact sensing and no wind. Its start is not perfectly centred: the
    # end-effector starts up to 10 mm from the target (the curriculum's initial offset range, Table III).
    # With no randomness at all its 256 paired episodes would be one episode repeated, and the paper's L0
    # success rates (70.7 %, 96.1 %) show that its L0 episodes differ.
    "L0": Level(
        name="L0", title="Simplified", cable_links=4, clearance=0.015,
        start_offset=(0.0, 0.010), start_speed=(0.0, 0.0), start_tilt=(0.0, 0.0),
        wind_speed=(0.0, 0.0), gusts=False, channel=_EXACT, stiff_cable=True, **_NOMINAL_RIG,
    ),
    "L1": Level(name="L1", title="Diverse system", wind_speed=(0.0, 0.0), gusts=False, channel=_EXACT, **_DIVERSE),
    "L2": Level(name="L2", title="External disturbance", wind_speed=(2.0, 5.0), gusts=True, channel=_EXACT,
                **_DIVERSE),
    "L3": Level(name="L3", title="Real channels", wind_speed=(2.0, 5.0), gusts=True, channel=_REAL, **_DIVERSE),
    "L4": Level(name="L4", title="Strong gusts", wind_speed=(4.0, 8.0), gusts=True, channel=_REAL, **_DIVERSE),
    # Simulation proxy of the physical rig: steel cables of fixed length, the rig payload, a blower at ~7 m/s,
    # a start beyond the L1-L4 offsets, the rig's 100 ms delay and its natural loss of ~0.03. Extra injected
    # loss (paper Table IV) is selected with `rig_level(injected_loss=...)`.
    "L5": Level(
        name="L5", title="Real case (sim proxy)", cable_links=10, clearance=0.0075,
        start_offset=(0.120, 0.150), start_speed=(0.0, 0.15), start_tilt=(0.0, 0.0349066),
        wind_speed=(6.5, 7.5), gusts=True, channel=ChannelSpec(noise=0.02, delays=(1,), loss_rate=(0.03, 0.03)),
        **_NOMINAL_RIG,
    ),
}


def get_level(name: str | Level) -> Level:
    """Look a level up by name ("L0" … "L5", case-insensitive); a Level passes through."""
    if isinstance(name, Level):
        return name
    key = str(name).strip().upper()
    if key not in LEVELS:
        raise ValueError(f"unknown level {name!r}; valid levels are {', '.join(LEVELS)}")
    return LEVELS[key]


def rig_level(injected_loss: float = 0.0) -> Level:
    """L5 with extra bursty loss injected on top of the rig's natural ~0.03 (independent losses combine)."""
    if not 0.0 <= injected_loss < 1.0:
        raise ValueError(f"injected_loss must lie in [0, 1), got {injected_loss}")
    base = LEVELS["L5"]
    natural = base.channel.loss_rate[0]
    total = 1.0 - (1.0 - natural) * (1.0 - injected_loss)
    return base.replace(channel=dataclasses.replace(base.channel, loss_rate=(total, total)))


def with_channel(level: Level, delay: int | None = None, loss_rate: float | None = None) -> Level:
    """The level with its delay and/or loss rate pinned (paper Table III(b) ablation)."""
    ch = level.channel
    if delay is not None:
        if delay < 0:
            raise ValueError(f"delay must be >= 0 control periods, got {delay}")
        ch = dataclasses.replace(ch, delays=(int(delay),))
    if loss_rate is not None:
        if not 0.0 <= loss_rate < 1.0:
            raise ValueError(f"loss_rate must lie in [0, 1), got {loss_rate}")
        ch = dataclasses.replace(ch, loss_rate=(loss_rate, loss_rate))
    return level.replace(channel=ch)


def with_wind(level: Level, low: float, high: float) -> Level:
    """The level with another mean-wind band (paper Table III(c) ablation)."""
    if not 0.0 <= low <= high:
        raise ValueError(f"wind band must satisfy 0 <= low <= high, got ({low}, {high})")
    return level.replace(wind_speed=(float(low), float(high)), gusts=level.gusts or high > 0)
