"""Mean wind plus a smooth in-episode gust drift (paper Sec. IV-A).

The mean speed and direction are drawn per episode. A gust drifts the speed by up to
``max(0.5 m/s, 15 % of the mean)`` and the direction by up to ±0.35 rad. Each drift is the average of two
sinusoids with random periods of 4–20 s and random phases, so it is smooth, bounded by its amplitude and a
pure function of the episode's random draws. The series is sampled once per control step and written to
``MjModel.opt.wind``; MuJoCo's fluid model then applies quadratic drag relative to it in every substep.
Levels with turbulence (L6, beyond the paper) add a Kaimal-spectrum fluctuation on top
(:mod:`swingrl.sim.turbulence`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GUST_SPEED_ABS = 0.5  # m/s
GUST_SPEED_REL = 0.15  # fraction of the mean speed
GUST_DIRECTION = 0.35  # rad
GUST_PERIODS = (4.0, 20.0)  # s


@dataclass(frozen=True)
class WindParams:
    mean_speed: float = 0.0  # m/s
    direction: float = 0.0  # rad, direction the air moves towards, in the world x-y plane
    gusts: bool = False
    speed_frequencies: tuple[float, float] = (0.1, 0.1)  # Hz
    speed_phases: tuple[float, float] = (0.0, 0.0)  # rad
    direction_frequencies: tuple[float, float] = (0.1, 0.1)
    direction_phases: tuple[float, float] = (0.0, 0.0)

    @property
    def speed_amplitude(self) -> float:
        return max(GUST_SPEED_ABS, GUST_SPEED_REL * self.mean_speed) if self.gusts and self.mean_speed > 0 else 0.0

    @property
    def direction_amplitude(self) -> float:
        return GUST_DIRECTION if self.gusts and self.mean_speed > 0 else 0.0


def sample_wind(rng: np.random.Generator, speed_band: tuple[float, float], gusts: bool) -> WindParams:
    """Draw an episode's wind. The number and order of draws never depend on the band (paired episodes)."""
    u_speed, u_dir = rng.random(2)
    periods = GUST_PERIODS[0] + (GUST_PERIODS[1] - GUST_PERIODS[0]) * rng.random(4)
    phases = 2.0 * np.pi * rng.random(4)
    lo, hi = speed_band
    return WindParams(
        mean_speed=float(lo + (hi - lo) * u_speed),
        direction=float(2.0 * np.pi * u_dir),
        gusts=bool(gusts),
        speed_frequencies=(1.0 / periods[0], 1.0 / periods[1]),
        speed_phases=(phases[0], phases[1]),
        direction_frequencies=(1.0 / periods[2], 1.0 / periods[3]),
        direction_phases=(phases[2], phases[3]),
    )


def _drift(t: np.ndarray, freqs, phases) -> np.ndarray:
    """Smooth signal in [-1, 1]: the mean of two sinusoids."""
    return 0.5 * (np.sin(2 * np.pi * freqs[0] * t + phases[0]) + np.sin(2 * np.pi * freqs[1] * t + phases[1]))


def wind_series(wind: WindParams, times: np.ndarray, turbulence: np.ndarray | None = None) -> np.ndarray:
    """Horizontal wind velocity (len(times), 2) in m/s at the given times (s).

    ``turbulence`` (len(times), 2), if given, is an along- and across-wind fluctuation (m/s,
    :mod:`swingrl.sim.turbulence`) added in the frame of the drifting wind direction."""
    t = np.asarray(times, dtype=float)
    speed = wind.mean_speed + wind.speed_amplitude * _drift(t, wind.speed_frequencies, wind.speed_phases)
    speed = np.maximum(speed, 0.0)
    direction = wind.direction + wind.direction_amplitude * _drift(t, wind.direction_frequencies, wind.direction_phases)
    if turbulence is None:
        return np.stack([speed * np.cos(direction), speed * np.sin(direction)], axis=-1)
    along, across = speed + turbulence[:, 0], turbulence[:, 1]
    cos, sin = np.cos(direction), np.sin(direction)
    return np.stack([along * cos - across * sin, along * sin + across * cos], axis=-1)
