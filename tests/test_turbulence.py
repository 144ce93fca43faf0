"""The Kaimal turbulence of L6 Storm (beyond the paper) against IEC 61400-1: variance, −5/3 slope, zero mean,
σ_v/σ_u, and how an episode's wind carries it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import welch

from swingrl.sim import scenario as scenario_lib
from swingrl.sim import turbulence
from swingrl.sim.turbulence import KAIMAL, kaimal_psd, per_period, synthesise
from swingrl.sim.wind import WindParams, wind_series

DT = turbulence.SYNTHESIS_DT


def test_the_standards_length_scales_at_one_metre():
    assert KAIMAL.height == 1.0 and KAIMAL.turbulence_scale == pytest.approx(0.7)  # Λ₁ = 0.7 z below 60 m
    assert KAIMAL.length_scales == pytest.approx((8.1 * 0.7, 2.7 * 0.7))  # L_u = 8.1 Λ₁, L_v = 2.7 Λ₁
    assert KAIMAL.sigma_ratio == 0.8
    f = np.linspace(0.01, 50.0, 200_000)  # the one-sided PSD integrates to σ² [(1 + 6 f L/U)^(−2/3)] between f's

    def cumulative(f_):
        return -4.0 * (1 + 6 * f_ * 5.67 / 8.0) ** (-2 / 3)

    assert np.trapezoid(kaimal_psd(f, 2.0, 5.67, 8.0), f) == pytest.approx(cumulative(50.0) - cumulative(0.01),
                                                                         rel=1e-4)


def test_a_record_has_zero_mean_and_exactly_the_standards_variances():
    record = synthesise(np.random.default_rng(0), 1.5, 8.0)
    assert record.shape == (int(turbulence.RECORD / DT), 2)
    assert np.abs(record.mean(axis=0)).max() < 1e-12  # no mean bin: the periodic record's mean is zero
    assert record.std(axis=0) == pytest.approx((1.5, 0.8 * 1.5), rel=1e-9)  # σ_u and σ_v = 0.8 σ_u


def test_over_many_episodes_the_variance_is_i_u_squared_the_mean_zero_and_sigma_v_0_8_sigma_u():
    """The first 30 s of 100 records (an episode's window): ensemble mean and mean square at every instant."""
    rng = np.random.default_rng(1)
    sigma_u, window = 1.2, int(30.0 / DT)
    samples = np.stack([synthesise(rng, sigma_u, 8.0)[:window] for _ in range(100)]) / sigma_u
    variance = (samples**2).mean(axis=(0, 1))
    assert variance[0] == pytest.approx(1.0, abs=0.06)  # (I·U)² within 6 % (~3 standard errors)
    assert np.sqrt(variance[1] / variance[0]) == pytest.approx(0.8, abs=0.03)
    episode_means = samples.mean(axis=1)  # one value per episode and component
    assert np.abs(episode_means.mean(axis=0)).max() < 3 * episode_means.std(axis=0).max() / np.sqrt(100)


def test_the_spectrum_falls_as_f_to_the_minus_five_thirds_in_the_inertial_range():
    rng, mean_speed = np.random.default_rng(2), 3.0  # a light wind puts 5-20 Hz deep into the inertial range
    record = np.concatenate([synthesise(rng, 1.0, mean_speed) for _ in range(2)])
    f, psd = welch(record, fs=1 / DT, nperseg=4096, axis=0)
    band = (f > 5.0) & (f < 20.0)
    for k, (sigma, length) in enumerate(zip((1.0, 0.8), KAIMAL.length_scales)):
        slope = np.polyfit(np.log(f[band]), np.log(psd[band, k]), 1)[0]
        kaimal = np.polyfit(np.log(f[band]), np.log(kaimal_psd(f[band], sigma, length, mean_speed)), 1)[0]
        assert slope == pytest.approx(-5 / 3, abs=0.1) and slope == pytest.approx(kaimal, abs=0.03), ("uv"[k], slope)
        low = (f > 0.05) & (f < 1.0)  # and the level of the spectrum where the swing lives (σ scaling: ≤ 11 %)
        ratio = psd[low, k] / kaimal_psd(f[low], sigma, length, mean_speed)
        assert 0.95 < ratio.mean() < 1.2, ("uv"[k], ratio.mean())


def test_the_wind_held_per_control_period_is_the_mean_of_the_period_before():
    record = np.stack([np.arange(20.0), -np.arange(20.0)], axis=1)  # 0.4 s of ramps at 0.02 s
    held = per_period(record, 3, 0.1)  # 5 samples per period
    assert held[:, 0].tolist() == [17.0, 2.0, 7.0, 12.0]  # step 0 holds the record's last period (it is periodic)
    assert np.array_equal(held[:, 1], -held[:, 0])
    with pytest.raises(ValueError, match="shorter than"):
        per_period(record, 4, 0.1)
    assert turbulence.synthesis_step(0.06) == pytest.approx(0.02)
    assert turbulence.synthesis_step(0.05) == pytest.approx(0.05 / 3)  # the period in the fewest parts <= 0.02 s


def test_turbulence_is_added_along_and_across_the_drifting_wind():
    wind = WindParams(mean_speed=5.0, direction=0.5)
    t = np.zeros(2)
    base = wind_series(wind, t)
    along, across = np.array([np.cos(0.5), np.sin(0.5)]), np.array([-np.sin(0.5), np.cos(0.5)])
    out = wind_series(wind, t, np.array([[1.0, 0.0], [0.0, 2.0]]))
    assert np.allclose(out[0], base[0] + along) and np.allclose(out[1], base[1] + 2.0 * across)


def test_an_l6_episode_draws_its_intensity_from_the_band_and_scales_sigma_with_its_mean_wind():
    intensities = []
    for episode in range(40):
        scen = scenario_lib.sample("L6", episode)
        calm = scenario_lib.sample("L6:turbulence=0", episode)
        tb = scen.turbulence
        assert 0.10 <= tb.intensity <= 0.25 and 6.0 <= scen.wind.mean_speed <= 10.0
        sigma_u = tb.intensity * scen.wind.mean_speed  # σ_u = I·U
        assert tb.sigma == pytest.approx((sigma_u, 0.8 * sigma_u))
        assert tb.uv.shape == scen.wind_xy.shape == (301, 2) and calm.turbulence is None
        # the episode's wind is the calm variant's (mean wind and drift) plus the fluctuation: |Δ| = |uv|
        assert np.allclose(np.linalg.norm(scen.wind_xy - calm.wind_xy, axis=1), np.linalg.norm(tb.uv, axis=1))
        intensities.append(tb.intensity)
    assert max(intensities) - min(intensities) > 0.1  # the band is used, not one value
    again = scenario_lib.sample("L6", 7)
    assert np.array_equal(again.wind_xy, scenario_lib.sample("L6", 7).wind_xy)  # a pure function of the key


def test_the_turbulence_stream_is_appended_and_leaves_the_papers_four_streams_as_they_were():
    assert scenario_lib.STREAMS[:4] == ("physics", "wind", "start", "channel")
    level = scenario_lib.get_level("L4")
    streams = scenario_lib._streams(0, level, 3)
    root = np.random.SeedSequence([0, 4, 3])
    for name, child in zip(scenario_lib.STREAMS[:4], root.spawn(4)):  # the spawn of the four streams alone
        assert np.array_equal(streams[name].random(8), np.random.default_rng(child).random(8)), name
    assert scenario_lib.sample("L4", 3).turbulence is None
