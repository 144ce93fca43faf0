"""(level, episode index, seed) → Scenario. All domain randomisation lives here.

An episode is a pure function of its key: the generator is seeded from ``(seed, level number, episode)``
and split into independent streams for physics, wind, start pose and channel, each of which makes a fixed
number of uniform draws that are then scaled to the level's ranges. Two levels that differ only in, say, the
wind band therefore share their cable lengths, masses, start poses and loss draws: ablations stay paired.
A fifth stream, appended after the paper's four (whose draws it leaves as they were), draws the turbulence of
levels that have it (L6, beyond the paper); levels without turbulence never touch it.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass

import numpy as np

from swingrl.episodes import BENCHMARK_SEED
from swingrl.levels import Level, get_level
from swingrl.sim.channel import ChannelParams, ChannelRealisation, realise
from swingrl.sim.config import EnvConfig
from swingrl.sim.geometry import PhysicalParams
from swingrl.sim.turbulence import Turbulence, sample_turbulence
from swingrl.sim.wind import WindParams, sample_wind, wind_series

# The independent generators of an episode, in spawn order; a new one is appended, so the others keep their draws.
STREAMS = ("physics", "wind", "start", "channel", "turbulence")
_DEFAULT = EnvConfig()


def _streams(seed: int, level: Level, episode: int) -> dict[str, np.random.Generator]:
    """The named random streams of one episode key, each an independent child of its seed sequence."""
    root = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, level_number(level), int(episode)])
    return {name: np.random.default_rng(child) for name, child in zip(STREAMS, root.spawn(len(STREAMS)))}


@dataclass(frozen=True)
class StartPose:
    ee_offset: tuple[float, float]  # m, end-effector (and hanging payload) start relative to the target
    swing_tilt: float  # rad, initial swing angle of the suspension
    swing_velocity: tuple[float, float]  # m/s, initial horizontal payload velocity
    tilt_direction: float  # rad, horizontal direction of the initial swing displacement


@dataclass(frozen=True)
class Scenario:
    level: Level
    episode: int
    seed: int
    physical: PhysicalParams
    wind: WindParams
    channel: ChannelParams
    start: StartPose
    wind_xy: np.ndarray  # (horizon + 1, 2) wind at each control step, m/s (turbulence included)
    channel_draws: ChannelRealisation
    turbulence: Turbulence | None = None  # the level's Kaimal turbulence, if it has any (beyond the paper)


def _uniform(u: float, band: tuple[float, float]) -> float:
    return float(band[0] + (band[1] - band[0]) * u)


def level_number(level: Level) -> int:
    """The integer that keys a level's episodes: 0–5 for L0–L5 and all their variants (the pairing key is the
    family, not the variant's name), a stable CRC of any other family."""
    digits = level.family.lstrip("Ll")
    return int(digits) if digits.isdigit() else zlib.crc32(level.family.encode()) % 100_000 + 1000


def sample(level: Level | str, episode: int, seed: int = BENCHMARK_SEED, horizon: int = _DEFAULT.episode_steps,
           control_dt: float = _DEFAULT.control_dt) -> Scenario:
    """The scenario of episode ``episode`` of ``level`` under benchmark seed ``seed``, for ``horizon`` steps of
    ``control_dt`` (pass the env's ``EnvConfig.episode_steps`` and ``control_dt``)."""
    level = get_level(level)
    if int(episode) < 0:
        raise ValueError(f"episode index must be >= 0, got {episode}")
    streams = _streams(seed, level, episode)
    phys_rng, wind_rng, start_rng, channel_rng, turbulence_rng = (streams[name] for name in STREAMS)
    if level.horizon and level.episode_steps(control_dt, horizon) != horizon:
        raise ValueError(f"level {level.name} lasts {level.horizon:g} s, {level.episode_steps(control_dt, horizon)} "
                         f"control steps, but the env runs {horizon}: build the env with "
                         "config=EnvConfig().for_level(level)")

    u = phys_rng.random(4)
    physical = PhysicalParams(
        cable_length=_uniform(u[0], level.cable_length),
        payload_mass=_uniform(u[1], level.payload_mass),
        cable_links=level.cable_links,
        clearance=level.clearance,
        damping_scale=1.0 + level.damping_spread * (2.0 * u[2] - 1.0),
        link_mass_scale=1.0 + level.link_mass_spread * (2.0 * u[3] - 1.0),
        stiff_cable=level.stiff_cable,
    )
    wind = sample_wind(wind_rng, level.wind_speed, level.gusts)

    s = start_rng.random(6)
    offset_r = _uniform(s[0], level.start_offset)
    offset_dir = 2.0 * np.pi * s[1]
    speed = _uniform(s[2], level.start_speed)
    speed_dir = 2.0 * np.pi * s[3]
    start = StartPose(
        ee_offset=(offset_r * np.cos(offset_dir), offset_r * np.sin(offset_dir)),
        swing_tilt=_uniform(s[4], level.start_tilt),
        swing_velocity=(speed * np.cos(speed_dir), speed * np.sin(speed_dir)),
        tilt_direction=2.0 * np.pi * s[5],
    )

    c = channel_rng.random(2)
    ch = level.channel
    channel = ChannelParams(
        noise=ch.noise,
        delay=int(ch.delays[min(int(c[0] * len(ch.delays)), len(ch.delays) - 1)]),
        loss_rate=_uniform(c[1], ch.loss_rate),
        mean_burst_length=ch.mean_burst_length,
    )
    draws = realise(channel_rng, channel, horizon)
    turbulence = (sample_turbulence(turbulence_rng, level.turbulence, wind.mean_speed, horizon, control_dt)
                  if level.turbulence[1] > 0 else None)
    return Scenario(level=level, episode=int(episode), seed=int(seed), physical=physical, wind=wind,
                    channel=channel, start=start, wind_xy=_wind_xy(wind, turbulence, horizon, control_dt),
                    channel_draws=draws, turbulence=turbulence)


def _wind_xy(wind: WindParams, turbulence: Turbulence | None, horizon: int, control_dt: float) -> np.ndarray:
    """The wind held in each control period: mean and drift at its start, plus the period's turbulence."""
    return wind_series(wind, control_dt * np.arange(horizon + 1), None if turbulence is None else turbulence.uv)


def override(scenario: Scenario, *, physical: PhysicalParams | None = None, wind: WindParams | None = None,
             channel: ChannelParams | None = None, start: StartPose | None = None,
             control_dt: float = _DEFAULT.control_dt) -> Scenario:
    """A copy of ``scenario`` with some parts replaced; the wind series and channel draws follow the new parts.

    For tests and controlled studies (a pendulum released from a set angle, a steady wind, a fixed delay). The
    episode's turbulence, if any, stays as drawn (m/s) on top of the new wind.
    """
    horizon = scenario.wind_xy.shape[0] - 1
    wind = wind or scenario.wind
    channel = channel or scenario.channel
    channel_rng = _streams(scenario.seed, scenario.level, scenario.episode)["channel"]
    channel_rng.random(2)  # the same stream position as in sample()
    return dataclasses.replace(
        scenario, physical=physical or scenario.physical, wind=wind, channel=channel, start=start or scenario.start,
        wind_xy=_wind_xy(wind, scenario.turbulence, horizon, control_dt),
        channel_draws=realise(channel_rng, channel, horizon))
