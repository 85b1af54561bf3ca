"""TSA, speed reference and spectra on signals with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from dsp.errors import MissingSpeedReference, SignalTooShort
from dsp.speed import pulse_times, speed_constant, speed_from_pulses, speed_from_vibration
from dsp.tsa import angular_resample, cubic_interpolate, points_per_revolution, tsa_signals

FS = 10000.0


def periodic(t: np.ndarray, shaft_hz: float, revs: np.ndarray | None = None) -> np.ndarray:
    """A shaft-periodic signal: mesh order 20 and 40, shaft order 3."""
    theta = 2 * np.pi * (shaft_hz * t if revs is None else revs)
    return np.sin(20 * theta) + 0.5 * np.cos(40 * theta + 0.3) + 0.2 * np.sin(3 * theta)


def test_cubic_interpolation_is_lagrange_with_clamped_ends() -> None:
    rng = np.random.default_rng(3)
    x = rng.standard_normal(500)
    pos = rng.uniform(-2.0, 502.0, 4000)
    p = np.clip(pos, 0, 499)
    i, f = p.astype(int), p - p.astype(int)
    near = [x[np.clip(i + k, 0, 499)] for k in (-1, 0, 1, 2)]
    weights = [-f * (f - 1) * (f - 2) / 6, (f + 1) * (f - 1) * (f - 2) / 2, -(f + 1) * f * (f - 2) / 2, (f + 1) * f * (f - 1) / 6]
    expected = sum(w * v for w, v in zip(weights, near))
    np.testing.assert_allclose(cubic_interpolate(x, pos), expected, rtol=0, atol=1e-12)
    # a cubic is reproduced exactly away from the ends; the ends hold the end samples
    t = np.arange(200.0)
    inner = np.array([1.25, 50.5, 197.75])
    np.testing.assert_allclose(cubic_interpolate(t**3 - 4 * t, inner), inner**3 - 4 * inner, rtol=1e-13)
    assert cubic_interpolate(x, np.array([-5.0, 600.0])).tolist() == [x[0], x[-1]]


def test_exactly_periodic_signal_returns_its_period() -> None:
    shaft = 10.0
    t = np.arange(int(4 * FS)) / FS
    x = periodic(t, shaft)
    ppr = points_per_revolution(FS, shaft)
    tsa = angular_resample(x, FS, speed_constant(shaft, t[-1]), ppr).tsa()
    expect = periodic(np.arange(ppr) / ppr / shaft, shaft)
    assert np.max(np.abs(tsa - expect)) < 1e-3


def test_non_synchronous_components_fall_as_one_over_sqrt_n() -> None:
    shaft = 20.0
    rng = np.random.default_rng(1)
    spread = []
    for seconds in (1.6, 6.4):
        t = np.arange(int(seconds * FS)) / FS
        noise = rng.standard_normal(t.size)
        tsa = angular_resample(noise, FS, speed_constant(shaft, t[-1]), 512).tsa()
        spread.append(tsa.std())
    assert spread[0] / spread[1] == pytest.approx(2.0, rel=0.15)  # 4x the revolutions, half the noise


def test_tacho_tsa_with_speed_drift_matches_constant_speed() -> None:
    shaft, seconds = 10.0, 6.0
    t = np.arange(int(seconds * FS)) / FS
    rel = 1 + 0.01 * t / seconds  # 1 % drift
    revs = np.cumsum(rel) / FS * shaft
    x = periodic(t, shaft, revs)
    tacho = np.where(np.mod(revs, 1.0) < 0.05, 5.0, 0.0)
    profile = speed_from_pulses(pulse_times(tacho, FS))
    ppr = points_per_revolution(FS, shaft)
    drifted = angular_resample(x, FS, profile, ppr).tsa()
    steady = angular_resample(periodic(t, shaft), FS, speed_constant(shaft, t[-1]), ppr).tsa()
    shift = np.argmax(np.correlate(np.tile(drifted, 2), steady, "valid")[:ppr])  # tacho phase vs t = 0
    rel_err = np.sqrt(np.mean((np.roll(drifted, -shift) - steady) ** 2) / np.mean(steady**2))
    assert rel_err < 0.01
    assert profile.variation_pct == pytest.approx(1.0, abs=0.2)


def test_speed_without_tacho_on_synthetic_records() -> None:
    from service.analysis.twin_views import resolve, simulate_record
    from twin.synthesis import SynthesisSpec

    ctx = resolve()
    truth = ctx.op.speed_rad_s / (2 * np.pi)
    for seed in (1, 2, 3):
        sim = simulate_record(ctx, hours=360.0, depth_um=None, synthesis=SynthesisSpec(
            duration_s=20.0, fs_hz=25600.0, snr_db=15.0, seed=seed, path_seed=seed,
            other_mesh_orders=ctx.gearbox.other_mesh_orders(0)))
        profile = speed_from_vibration(sim.record.vibration.astype(float), 25600.0, 59)
        assert profile.source == "vibration"
        assert profile.shaft_hz == pytest.approx(truth, rel=1e-3)


def test_regular_residual_difference_split() -> None:
    ppr, teeth = 1024, 20
    th = 2 * np.pi * np.arange(ppr) / ppr
    tsa = np.sin(teeth * th) + 0.3 * np.sin((teeth + 1) * th) + 0.1 * np.sin(7 * th) + 0.05 * np.sin(2 * th)
    signals = tsa_signals(tsa, teeth)
    assert np.allclose(signals.regular, np.sin(teeth * th) + 0.05 * np.sin(2 * th), atol=1e-12)
    assert np.allclose(signals.residual, 0.3 * np.sin((teeth + 1) * th) + 0.1 * np.sin(7 * th), atol=1e-12)
    assert np.allclose(signals.difference, 0.1 * np.sin(7 * th), atol=1e-12)


def test_speed_reference_failures() -> None:
    with pytest.raises(MissingSpeedReference, match="flat"):
        pulse_times(np.zeros(100), FS)
    with pytest.raises(MissingSpeedReference, match="pulse"):
        speed_from_pulses(np.array([0.1, 0.2]))
    with pytest.raises(MissingSpeedReference, match="tooth count"):
        speed_from_vibration(np.random.default_rng(0).standard_normal(1000), FS, 0)
    t = np.arange(int(0.2 * FS)) / FS
    with pytest.raises(SignalTooShort, match="revolutions"):
        angular_resample(np.sin(t), FS, speed_constant(10.0, t[-1]), 1024)
