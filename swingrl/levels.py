"""The difficulty ladder L0–L5 (the paper's ladder table, tab:ladder) as data, and L6 Storm beyond the paper.

Each row is a frozen dataclass; nothing else in the code base hard-codes a clearance, a wind band or a loss
rate. Ranges are ``(low, high)`` tuples sampled uniformly per episode by :mod:`swingrl.sim.scenario`.
L6 "Storm" is not in the paper: L4's system and channel in 6–10 m/s of mean wind with IEC 61400-1 Kaimal
turbulence on top (:mod:`swingrl.sim.turbulence`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass

NOMINAL_CABLE_LENGTH = 0.50  # m, the rig's cable
NOMINAL_PAYLOAD_MASS = 6.15  # kg, the rig's payload
MAX_TURBULENCE = 0.5  # the largest turbulence intensity σ_u/U a level may ask for (IEC 61400-1 tops out near 0.3)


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
    family: str = ""  # the pairing key: the ladder level a variant derives from ("" = this level's own name)
    # Beyond the paper (added after the paper's records; at their defaults they stay out of level_digest):
    turbulence: tuple[float, float] = (0.0, 0.0)  # turbulence intensity band I = σ_u / U, drawn per episode
    horizon: float = 0.0  # s, the episode's time limit; 0 = the env's EnvConfig.episode_steps (30 s)
    cameras: int = 0  # 1–3: the plate cameras' geometric channel (sim.camera_channel) in place of noise and loss
    blind: float = 0.0  # s: with cameras, camera 0 sees nothing from this time on (0 = never)

    def __post_init__(self):
        if not self.family:
            object.__setattr__(self, "family", self.name)

    def replace(self, **changes) -> "Level":
        """A copy with some fields changed; it keeps ``name`` and ``family`` unless they are changed too."""
        return dataclasses.replace(self, **changes)

    def episode_steps(self, control_dt: float, default: int) -> int:
        """The episode's control steps: ``horizon`` in periods of ``control_dt``, or ``default`` without one."""
        if not self.horizon:
            return int(default)
        steps = round(self.horizon / control_dt)
        if abs(steps * control_dt - self.horizon) > 1e-9:
            raise ValueError(f"level {self.name}: horizon {self.horizon:g} s is not a whole number of "
                             f"{control_dt:g} s control periods")
        return steps

    def blind_step(self, control_dt: float) -> int | None:
        """The control step from which camera 0 sees nothing (``blind``), or None where it never goes blind."""
        return int(round(self.blind / control_dt)) if self.blind else None


# Fields added after the paper's records were made, with their "off" value: left out of a digest at that value.
_DIGEST_OPTIONAL = {f.name: f.default for f in dataclasses.fields(Level)
                    if f.name in ("turbulence", "horizon", "cameras", "blind")}


def level_digest(level: Level, end_effector: str = "gantry") -> str:
    """12 hex digits of SHA-256 over every field of the level: records of two different levels never mix.

    An episode played with another end-effector than the default slide gantry (``EnvConfig.end_effector``, e.g.
    the iiwa14 arm) has the end-effector's name in its digest too, so records of the arm and of the gantry never
    mix either; the gantry's digests are those of the level alone. The fields beyond the paper (turbulence,
    horizon, cameras, blind) count only where they are set, so the digests of L0–L5 and their variants are those of their records."""
    obj = dataclasses.asdict(level)
    for name, off in _DIGEST_OPTIONAL.items():  # a level without them hashes as it did before they existed
        if obj[name] == off:
            del obj[name]
    if end_effector != "gantry":
        obj["end_effector"] = end_effector
    fields = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(fields.encode()).hexdigest()[:12]


_EXACT = ChannelSpec()
_REAL = ChannelSpec(noise=0.02, delays=(0, 1, 2), loss_rate=(0.5, 0.5))  # paper Sec. IV-A: loss rate 0.5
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
    # end-effector starts up to 10 mm from the target (the curriculum's initial offset range, tab:stages).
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
    # Beyond the paper: L4's system and channel in a storm, 6-10 m/s of mean wind (the paper's Table III(c) stops
    # at 8 m/s) with IEC 61400-1 Kaimal turbulence of intensity 0.10-0.25 on top of the drift.
    "L6": Level(name="L6", title="Storm (beyond the paper)", wind_speed=(6.0, 10.0), gusts=True,
                turbulence=(0.10, 0.25), channel=_REAL, **_DIVERSE),
}
PAPER_LEVELS = ("L0", "L1", "L2", "L3", "L4", "L5")  # the paper's ladder; the rest of LEVELS is beyond it


VARIANT_FIELDS = {  # field -> what it sets; the syntax of a level spec is LEVEL[:FIELD=VALUE[,FIELD=VALUE…]]
    "delay": "the per-episode channel delay in control periods (0.1 s), e.g. delay=2",
    "loss": "the stationary loss rate of the bursty channel, in [0, 1), e.g. loss=0.3",
    "wind": "the mean-wind band in m/s as LOW-HIGH, e.g. wind=6-8",
    "injected_loss": "L5 only: bursty loss injected on top of the rig's natural ~0.03, e.g. injected_loss=0.3",
    "turbulence": "beyond the paper: the band of the Kaimal turbulence intensity σ_u/U as LOW-HIGH (or one value; "
                  "0 turns it off), e.g. turbulence=0.1-0.25",
    "horizon": "beyond the paper: the episode's time limit in seconds (default 30 s), e.g. horizon=60 (the rig "
               "operator's limit)",
    "cameras": "beyond the paper, from L3: the payload seen by this many plate cameras (1–3) through fiducial tags "
               "and PnP, in place of the statistical noise and loss (the delay stays the level's), e.g. cameras=3",
    "blind": "with cameras: camera 0 sees nothing from this time (s) on, e.g. blind=10",
}
LEVEL_SPEC_SYNTAX = (f"a level is one of {', '.join(PAPER_LEVELS)} (the paper's ladder), "
                     + ", ".join(f"{k} {LEVELS[k].title}" for k in LEVELS if k not in PAPER_LEVELS)
                     + ", or a variant LEVEL:FIELD=VALUE[,FIELD=VALUE…]")
LEVEL_SPEC_HELP = (f"{LEVEL_SPEC_SYNTAX} with fields " + "; ".join(f"{k} ({v})" for k, v in VARIANT_FIELDS.items())
                   + ". A variant keeps the physical draws of its level's episodes (paired), and its records "
                     "are kept apart from the level's by its full name.")


def level_title(name: str) -> str:
    """A level's name with its title for table headings ("L4 Strong gusts"). A variant of a level beyond the paper
    carries its family's title ("L6:horizon=60 Storm (beyond the paper)"), so no table shows it unmarked; other
    names are returned as they are."""
    if name in LEVELS:
        return f"{name} {LEVELS[name].title}"
    family = name.partition(":")[0]
    return f"{name} {LEVELS[family].title}" if family in LEVELS and family not in PAPER_LEVELS else name


def get_level(spec: str | Level) -> Level:
    """A level by name ("L0" … "L6", case-insensitive) or variant spec ("L4:loss=0.3,delay=2"); a Level passes.

    Bad names, fields or values are a ValueError that says what is valid."""
    if isinstance(spec, Level):
        return spec
    text = str(spec).strip()
    base_name, _, fields = text.partition(":")
    key = base_name.strip().upper()
    if key not in LEVELS:
        where = "" if base_name.strip() == text else f" in {text!r}"
        raise ValueError(f"unknown level {base_name.strip()!r}{where}; {LEVEL_SPEC_SYNTAX} with fields "
                         f"{', '.join(VARIANT_FIELDS)} (swingrl eval --help describes them)")
    if not _:
        return LEVELS[key]
    changes: dict[str, str] = {}
    for item in fields.split(","):
        name, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not name or not value:
            raise ValueError(f"level spec {text!r}: {item.strip()!r} is not FIELD=VALUE; {LEVEL_SPEC_HELP}")
        if name not in VARIANT_FIELDS:
            raise ValueError(f"level spec {text!r}: unknown field {name!r}; valid fields are "
                             f"{', '.join(VARIANT_FIELDS)}")
        if name in changes:
            raise ValueError(f"level spec {text!r}: field {name!r} is given twice")
        changes[name] = value
    return variant(LEVELS[key], **{k: _parse_value(text, k, v) for k, v in changes.items()})


def _parse_value(spec: str, field: str, value: str):
    try:
        if field in ("delay", "cameras"):
            return int(value)
        if field in ("wind", "turbulence"):
            low, dash, high = value.partition("-")
            if not dash and field == "wind":
                raise ValueError
            return float(low), float(high if dash else low)
        return float(value)
    except ValueError:
        raise ValueError(f"level spec {spec!r}: bad value {value!r} for {field}: {VARIANT_FIELDS[field]}") from None


def variant(level: Level, *, delay: int | None = None, loss: float | None = None,
            wind: tuple[float, float] | None = None, injected_loss: float | None = None,
            turbulence: tuple[float, float] | None = None, horizon: float | None = None,
            cameras: int | None = None, blind: float | None = None) -> Level:
    """The level with some channel, wind or episode fields pinned (ablations, paper Tables III(b)(c) and IV;
    ``turbulence`` and ``horizon`` are beyond the paper).

    The variant keeps its level's ``family``, which keys the physical draws of every episode, so episode i of a
    variant has the cable, mass, damping, start and mean-wind draw of episode i of its level (paired); its
    ``name`` spells the changes ("L4:delay=2,loss=0.3"), and records are keyed by that name."""
    settings = _variant_settings(level)
    channel, changes = level.channel, {}
    if delay is not None:
        if isinstance(delay, bool) or int(delay) != delay or delay < 0:
            raise ValueError(f"delay must be a whole number of control periods >= 0, got {delay}")
        channel = dataclasses.replace(channel, delays=(int(delay),))
        settings["delay"] = str(int(delay))
    if loss is not None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must lie in [0, 1), got {loss}")
        channel = dataclasses.replace(channel, loss_rate=(float(loss), float(loss)))
        settings["loss"] = f"{loss:g}"
    if injected_loss is not None:
        if level.family != "L5":
            raise ValueError(f"injected_loss applies to the rig proxy L5 only, not {level.family}; use loss=")
        if not 0.0 <= injected_loss < 1.0:
            raise ValueError(f"injected_loss must lie in [0, 1), got {injected_loss}")
        natural = LEVELS["L5"].channel.loss_rate[0]
        total = 1.0 - (1.0 - natural) * (1.0 - injected_loss)  # independent losses combine
        channel = dataclasses.replace(channel, loss_rate=(total, total))
        settings["injected_loss"] = f"{injected_loss:g}"
    if wind is not None:
        low, high = (float(w) for w in wind)
        if not 0.0 <= low <= high:
            raise ValueError(f"wind band must satisfy 0 <= LOW <= HIGH (m/s), got {low:g}-{high:g}")
        changes.update(wind_speed=(low, high), gusts=level.gusts or high > 0)
        settings["wind"] = f"{low:g}-{high:g}"
    if turbulence is not None:
        low, high = (float(i) for i in turbulence)
        if not 0.0 <= low <= high <= MAX_TURBULENCE:
            raise ValueError(f"turbulence band must satisfy 0 <= LOW <= HIGH <= {MAX_TURBULENCE:g}, "
                             f"got {low:g}-{high:g}")
        if high > 0 and changes.get("wind_speed", level.wind_speed)[1] <= 0:
            raise ValueError(f"turbulence needs a mean wind (σ_u = I·U) and {level.family} has none; add wind=")
        changes["turbulence"] = (low, high)
        settings["turbulence"] = "0" if high == 0 else f"{low:g}" if low == high else f"{low:g}-{high:g}"
    if horizon is not None:
        if not 0.0 < horizon < math.inf:
            raise ValueError(f"horizon must be a time limit in seconds > 0, got {horizon:g}")
        changes["horizon"] = float(horizon)
        settings["horizon"] = f"{horizon:g}"
    if cameras is not None:
        if isinstance(cameras, bool) or int(cameras) != cameras or not 1 <= cameras <= 3:
            raise ValueError(f"cameras must be 1, 2 or 3 plate cameras, got {cameras}")
        if level.channel.noise == 0.0:
            raise ValueError(f"cameras= replaces a real camera channel (L3 and above), and {level.family} observes "
                             "the payload exactly")
        changes["cameras"] = int(cameras)
        settings["cameras"] = str(int(cameras))
    if blind is not None:
        if not 0.0 < blind < math.inf:
            raise ValueError(f"blind must be a time in seconds > 0, got {blind:g}")
        changes["blind"] = float(blind)
        settings["blind"] = f"{blind:g}"
    if changes.get("blind", level.blind) and not changes.get("cameras", level.cameras):
        raise ValueError("blind= blinds a plate camera: give cameras= too")
    if changes.get("cameras", level.cameras) and ("loss" in settings or "injected_loss" in settings):
        raise ValueError("with cameras= the loss is what the cameras do not see: give no loss= or injected_loss=")
    if "loss" in settings and "injected_loss" in settings:
        raise ValueError("give either loss= or injected_loss=, not both")
    name = level.family + ("" if not settings else ":" + ",".join(f"{k}={settings[k]}" for k in VARIANT_FIELDS
                                                                   if k in settings))
    return level.replace(name=name, channel=channel, **changes)


def _variant_settings(level: Level) -> dict[str, str]:
    """The FIELD=VALUE settings spelled in a variant's name (empty for a ladder level)."""
    _, _, fields = level.name.partition(":")
    return dict(item.split("=", 1) for item in fields.split(",")) if fields else {}


def rig_level(injected_loss: float = 0.0) -> Level:
    """L5 with extra bursty loss injected on top of the rig's natural ~0.03 (independent losses combine)."""
    return variant(LEVELS["L5"], injected_loss=injected_loss) if injected_loss else LEVELS["L5"]


def with_channel(level: Level, delay: int | None = None, loss_rate: float | None = None) -> Level:
    """The level with its delay and/or loss rate pinned (paper Table III(b) ablation)."""
    return variant(level, delay=delay, loss=loss_rate)


def with_wind(level: Level, low: float, high: float) -> Level:
    """The level with another mean-wind band (paper Table III(c) ablation)."""
    return variant(level, wind=(low, high))
