"""Atmospheric turbulence from the Kaimal spectrum of IEC 61400-1 (ed. 4, Annex C): beyond the paper (L6 Storm).

The standard's turbulence model gives the one-sided power spectral density of velocity component k as

    f S_k(f) / σ_k² = 4 f L_k / U / (1 + 6 f L_k / U)^(5/3),

with the integral scales L_u = 8.1 Λ₁ (longitudinal) and L_v = 2.7 Λ₁ (lateral), the turbulence scale parameter
Λ₁ = 0.7 z below 60 m, and σ_v = 0.8 σ_u. Its tail falls as f^(−5/3) (Kolmogorov's inertial range). We take
z = 1 m: the hoisted assembly spans 0.2–1.1 m above the pins (payload to end-effector), and the length scales
grow with height above ground, so 1 m keeps the large eddies that load the swing (the peak of f S_u(f) lies at
U / (4 L_u), 0.26–0.44 Hz for 6–10 m/s, next to the swing's 0.5–0.8 Hz). ``KaimalModel(height=…)`` takes
another height.

Synthesis is the spectral method of Shinozuka and Veers: a sum of cosines at the frequencies of a periodic
record, amplitudes from the spectrum, phases uniform from the episode's turbulence stream, evaluated by one
inverse FFT. The record is 10 minutes long (the standard's averaging period, over which σ is defined) at a
0.02 s step (a 25 Hz Nyquist frequency, deep in the inertial range). The discrete spectrum is scaled so that
each component's variance is exactly σ_k², as generators such as TurbSim scale to the target σ: the part of the
spectrum above 25 Hz and below 1/600 Hz (4–6 % of σ_u², 8–11 % of σ_v² at 6–10 m/s) is folded into the
resolved band. An episode uses the record's first seconds; the record's mean is zero.

The simulator holds one wind vector per control period (``HoistCore`` writes ``MjModel.opt.wind`` before the
period's physics substeps), so :func:`per_period` box-averages the fine series over each period: the period's
mean carries the impulse of the linearised drag, it is the anti-aliasing filter of the hold, and it keeps the
spectrum below 1 Hz, where the swing responds, within 4 % (the box's sinc² is 0.967 at 1 Hz). The value held
from step t is the mean over the period before t (an anemometer's last reading), so the context ξ never looks
ahead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SYNTHESIS_DT = 0.02  # s, the step of the synthesised series
RECORD = 600.0  # s, IEC 61400-1's averaging period: the length of one synthesised (periodic) record


@dataclass(frozen=True)
class KaimalModel:
    """The IEC 61400-1 Kaimal spectrum's constants at one height above ground."""

    height: float = 1.0  # m, z
    sigma_ratio: float = 0.8  # σ_v / σ_u
    longitudinal_scale: float = 8.1  # L_u / Λ₁
    lateral_scale: float = 2.7  # L_v / Λ₁

    @property
    def turbulence_scale(self) -> float:
        """Λ₁ (m): 0.7 z below 60 m, 42 m above."""
        return 0.7 * min(self.height, 60.0)

    @property
    def length_scales(self) -> tuple[float, float]:
        """(L_u, L_v) in m."""
        return self.longitudinal_scale * self.turbulence_scale, self.lateral_scale * self.turbulence_scale


KAIMAL = KaimalModel()


@dataclass(frozen=True)
class Turbulence:
    """One episode's turbulence: its intensity and the fluctuation held in each control period."""

    intensity: float  # I = σ_u / U, drawn per episode
    sigma: tuple[float, float]  # (σ_u, σ_v), m/s
    uv: np.ndarray  # (horizon + 1, 2): along- and across-wind fluctuation held from each control step, m/s


def kaimal_psd(f: np.ndarray, sigma: float, length: float, mean_speed: float) -> np.ndarray:
    """One-sided PSD S(f) in (m/s)²/Hz of a component with std ``sigma`` and integral scale ``length``."""
    f = np.asarray(f, dtype=float)
    return 4.0 * sigma**2 * length / mean_speed / (1.0 + 6.0 * f * length / mean_speed) ** (5.0 / 3.0)


def synthesise(rng: np.random.Generator, sigma_u: float, mean_speed: float, duration: float = RECORD,
               dt: float = SYNTHESIS_DT, model: KaimalModel = KAIMAL) -> np.ndarray:
    """(n, 2) longitudinal and lateral fluctuations (m/s) at times 0, dt, … of one periodic record of at least
    max(RECORD, ``duration``) seconds (n even); the number of draws depends only on n, never on σ or U."""
    if not (sigma_u >= 0.0 and mean_speed > 0.0 and dt > 0.0 and duration > 0.0):
        raise ValueError(f"turbulence needs sigma_u >= 0, mean_speed > 0, dt > 0 and duration > 0; got "
                         f"{sigma_u}, {mean_speed}, {dt}, {duration}")
    n = 2 * int(np.ceil(max(RECORD, duration) / (2.0 * dt) - 1e-9))  # the record's bins lie at k / (n dt)
    f = np.fft.rfftfreq(n, dt)[1:-1]  # neither the mean nor the Nyquist bin
    phases = 2.0 * np.pi * rng.random((2, f.size))
    record = np.empty((n, 2))
    for k, (sigma, length) in enumerate(zip((sigma_u, model.sigma_ratio * sigma_u), model.length_scales)):
        shape = kaimal_psd(f, 1.0, length, mean_speed)
        amplitude = sigma * np.sqrt(2.0 * shape / shape.sum())  # Σ amplitude² / 2 = σ²
        coefficients = np.zeros(n // 2 + 1, dtype=complex)
        coefficients[1:-1] = 0.5 * n * amplitude * np.exp(1j * phases[k])
        record[:, k] = np.fft.irfft(coefficients, n)  # Σ_k amplitude_k cos(2π f_k t + phase_k)
    return record


def synthesis_step(period: float) -> float:
    """The synthesis step for a control period: the period split into the fewest parts of at most SYNTHESIS_DT."""
    return period / max(1, int(np.ceil(period / SYNTHESIS_DT - 1e-9)))


def per_period(record: np.ndarray, steps: int, period: float) -> np.ndarray:
    """(steps + 1, 2): the value held from control step t is the mean of the periodic ``record`` (sampled every
    ``synthesis_step(period)``) over the control period before t, [t − 1, t) · ``period`` (for t = 0 the record's
    last period)."""
    per = int(round(period / synthesis_step(period)))
    if (steps + 1) * per > len(record):
        raise ValueError(f"a record of {len(record)} samples is shorter than {steps + 1} control periods")
    held = np.concatenate([record[-per:], record[: steps * per]])
    return held.reshape(steps + 1, per, record.shape[1]).mean(axis=1)


def sample_turbulence(rng: np.random.Generator, band: tuple[float, float], mean_speed: float, steps: int,
                      period: float, model: KaimalModel = KAIMAL) -> Turbulence | None:
    """An episode's turbulence for ``steps`` control periods of ``period`` s, its intensity drawn uniformly from
    ``band`` (I = σ_u / U with U = ``mean_speed``); None where there is none."""
    intensity = float(band[0] + (band[1] - band[0]) * rng.random())
    if intensity <= 0.0 or mean_speed <= 0.0:
        return None
    sigma_u = intensity * mean_speed
    record = synthesise(rng, sigma_u, mean_speed, (steps + 1) * period, synthesis_step(period), model)
    return Turbulence(intensity=intensity, sigma=(sigma_u, model.sigma_ratio * sigma_u),
                      uv=per_period(record, steps, period))
