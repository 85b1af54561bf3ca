"""Indicators against their definitions (Lebold et al. 2000), with invariances (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsp.indicators import gear_indicators, normalized_moment


def test_gaussian_kurtosis_and_sine_crest_factor() -> None:
    rng = np.random.default_rng(3)
    assert normalized_moment(rng.standard_normal(200_000), 4) == pytest.approx(3.0, abs=0.05)
    th = 2 * np.pi * np.arange(4096) / 4096
    ind = gear_indicators(np.sin(20 * th), 20)
    assert ind["crest_factor"] == pytest.approx(np.sqrt(2), rel=1e-6)
    assert ind["kurtosis"] == pytest.approx(1.5, rel=1e-6)  # a sine's kurtosis
    assert ind["fm0"] == pytest.approx(2.0, rel=1e-6)  # peak-to-peak 2 over the one harmonic of amplitude 1


def test_difference_signal_indicators_see_an_impulse() -> None:
    th = 2 * np.pi * np.arange(4096) / 4096
    rng = np.random.default_rng(5)
    healthy = np.sin(20 * th) + 0.02 * rng.standard_normal(th.size)
    broken = healthy.copy()
    broken[2000:2010] += 1.0  # one damaged tooth per revolution
    h, b = gear_indicators(healthy, 20), gear_indicators(broken, 20)
    assert h["fm4"] == pytest.approx(3.0, abs=0.4)
    assert b["fm4"] > 10 and b["na4"] > 10 and b["m6a"] > h["m6a"]


@settings(max_examples=40, deadline=None)
@given(st.floats(1e-3, 1e3), st.integers(0, 4095), st.integers(0, 2**31 - 1))
def test_invariance_to_gain_and_circular_shift(gain: float, shift: int, seed: int) -> None:
    th = 2 * np.pi * np.arange(4096) / 4096
    rng = np.random.default_rng(seed)
    x = np.sin(20 * th) + 0.3 * np.sin(41 * th) + 0.1 * rng.standard_normal(th.size)
    base = gear_indicators(x, 20)
    scaled = gear_indicators(gain * np.roll(x, shift), 20)
    for name in ("crest_factor", "kurtosis", "fm0", "fm4", "na4", "nb4", "m6a", "m8a", "energy_ratio",
                 "sideband_level_factor"):
        assert scaled[name] == pytest.approx(base[name], rel=1e-6), name
    assert scaled["rms"] == pytest.approx(gain * base["rms"], rel=1e-9)


def test_band_velocity_rms_of_sines() -> None:
    """A 100 Hz acceleration sine of velocity amplitude 5 mm/s has 5/sqrt(2) mm/s r.m.s.; a 3 kHz
    sine is outside the 10 Hz-1 kHz band; below 2.2 kHz sampling the band is cut to 0.45 fs."""
    from dsp.indicators import band_velocity_rms_mm_s

    fs, n = 10000.0, 100000
    t = np.arange(n) / fs
    inside = 2 * np.pi * 100 * 0.005 * np.cos(2 * np.pi * 100 * t)
    outside = 50.0 * np.sin(2 * np.pi * 3000 * t)
    v, band = band_velocity_rms_mm_s(np.fft.rfft(inside + outside), n, fs)
    assert band == (10.0, 1000.0) and abs(v - 5 / np.sqrt(2)) < 1e-6
    v, band = band_velocity_rms_mm_s(np.fft.rfft(inside[:20000]), 20000, 2000.0)
    assert band == (10.0, 900.0)


@pytest.mark.parametrize("order", [2, 3, 4, 5, 6, 8])
def test_normalized_moment_is_the_standardized_moment(order: int) -> None:
    # scipy's standardized moment m_k / m_2^(k/2) is the same quantity: kurtosis for k = 4 (not
    # excess), M6A/M8A-type moments for 6 and 8; on a skewed, heavy-tailed sample with an offset
    from scipy import stats

    x = 3.0 + np.random.default_rng(order).standard_gamma(2.0, 50_001)
    expected = stats.moment(x, order) / stats.moment(x, 2) ** (order / 2)
    assert normalized_moment(x, order) == pytest.approx(expected, rel=1e-10)
