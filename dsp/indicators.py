"""Gear condition indicators (Lebold, McClintic, Campbell, Byington & Maynard, 2000; Zakrajsek,
Townsend & Decker, 1993). Each docstring says which signal it is computed on."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dsp.spectra import order_spectrum, sideband_amplitudes
from dsp.tsa import mesh_orders, tsa_signals


#: Indicators that need the tooth count (NaN without it), and every name :func:`gear_indicators` gives.
TOOTH_INDICATORS = ("fm0", "fm4", "na4", "nb4", "m6a", "m8a", "energy_ratio", "sideband_level_factor")
#: Of the raw vibration, not the TSA: a bearing's impulses are not locked to the shaft and average out of
#: the TSA, so a bearing fault shows in these alone.
RAW_INDICATORS = ("raw_rms", "raw_peak", "raw_kurtosis")
INDICATOR_NAMES = ("rms", "peak", "crest_factor", "kurtosis", *TOOTH_INDICATORS, *RAW_INDICATORS)


def normalized_moment(x: NDArray[np.float64], order: int) -> float:
    """N^(k/2 - 1) sum (x - mean)^k / (sum (x - mean)^2)^(k/2), k >= 2: kurtosis for k = 4 (3 for
    Gaussian noise), M6A- and M8A-type moments for k = 6, 8."""
    d = x - x.mean()
    d2 = d * d
    s2 = float(np.sum(d2))
    if s2 == 0:
        return float("nan")
    # the power by repeated products: numpy's ``d**k`` calls pow() per element for k other than 2,
    # ~100x slower, and the raw record has 10^6 samples
    dk = d2 * d if order % 2 else d2
    for _ in range(order // 2 - 1):
        dk = dk * d2
    return float(x.size ** (order / 2 - 1) * np.sum(dk) / s2 ** (order / 2))


def rms(x: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(x * x)))


def raw_indicators(x: NDArray[np.float64]) -> dict[str, float]:
    """``raw_rms``, ``raw_peak`` (largest absolute sample), ``raw_kurtosis``: of the record's vibration
    samples without their mean, in its units (m/s^2 once read), before any averaging."""
    # one centred copy and one square of the 10^6 samples serve all three (each helper would make
    # its own): the peak from the extremes, the kurtosis from the sums of d^2 and d^4
    d = x - x.mean()
    d2 = d * d
    s2 = float(np.sum(d2))
    peak = max(float(d.max()), -float(d.min()))
    d2 *= d2
    kurtosis = float(x.size * np.sum(d2) / s2 ** 2) if s2 > 0 else float("nan")
    return {"raw_rms": math.sqrt(s2 / x.size), "raw_peak": peak, "raw_kurtosis": kurtosis}


def gear_indicators(tsa: NDArray[np.float64], teeth: int | None) -> dict[str, float]:
    """All indicators of one TSA (one revolution of the reference shaft).

    * ``rms``, ``peak``, ``crest_factor`` (peak / RMS), ``kurtosis``: of the TSA without its mean.
    * ``fm0``: peak-to-peak of the TSA over the sum of the mesh-harmonic amplitudes.
    * ``fm4``: kurtosis of the difference signal; ``m6a``, ``m8a``: its 6th and 8th normalized moments.
    * ``na4``: kurtosis of the residual signal (single-record form: the variance is this record's,
      not the run's average; with a run history Lebold's NA4 divides by the run's mean variance).
    * ``nb4``: kurtosis of the envelope of the band of the first mesh harmonic +- half a mesh spacing.
    * ``energy_ratio``: RMS of the difference signal over RMS of the regular signal.
    * ``sideband_level_factor``: the first-order sidebands of the first mesh harmonic over the TSA's
      standard deviation.

    Without a tooth count only the first four are defined; the rest are NaN.
    """
    x = tsa - tsa.mean()
    out = {"rms": rms(x), "peak": float(np.max(np.abs(x)))}
    out["crest_factor"] = out["peak"] / out["rms"] if out["rms"] > 0 else float("nan")
    out["kurtosis"] = normalized_moment(x, 4)
    if not teeth or teeth >= tsa.size // 2:
        return out | {n: float("nan") for n in TOOTH_INDICATORS}
    spec = order_spectrum(tsa)
    mesh = mesh_orders(teeth, tsa.size)
    signals = tsa_signals(tsa, teeth)
    diff, resid, reg = signals.difference, signals.residual, signals.regular
    harm_sum = float(np.sum(spec[mesh]))
    out["fm0"] = float(np.ptp(tsa)) / harm_sum if harm_sum > 0 else float("nan")
    out["fm4"] = normalized_moment(diff, 4)
    out["m6a"] = normalized_moment(diff, 6)
    out["m8a"] = normalized_moment(diff, 8)
    out["na4"] = normalized_moment(resid, 4)
    # NB4: envelope of the band around the first mesh harmonic (frequency-domain Hilbert transform)
    full = np.fft.fft(tsa - tsa.mean())
    band = np.zeros_like(full)
    lo, hi = max(1, teeth - teeth // 2), min(tsa.size // 2 - 1, teeth + teeth // 2)
    band[lo:hi + 1] = 2 * full[lo:hi + 1]
    envelope = np.abs(np.fft.ifft(band))
    out["nb4"] = normalized_moment(envelope, 4)
    r_reg = rms(reg)
    out["energy_ratio"] = rms(diff) / r_reg if r_reg > 0 else float("nan")
    side = sideband_amplitudes(spec, teeth, 1)
    out["sideband_level_factor"] = float(np.sum(side)) / float(np.std(tsa)) if np.std(tsa) > 0 else float("nan")
    return out


#: ISO 20816 evaluates broadband vibration velocity from 10 Hz to 1 kHz.
VELOCITY_BAND_HZ = (10.0, 1000.0)


def band_velocity_rms_mm_s(spec: NDArray[np.complex128], n: int, fs_hz: float,
                           band_hz: tuple[float, float] = VELOCITY_BAND_HZ) -> tuple[float, tuple[float, float]]:
    """RMS vibration velocity in a band, mm/s, from the plain rfft ``spec`` of ``n`` acceleration
    samples (m/s^2): Parseval per bin, each bin divided by 2 pi f (integration in frequency).
    The band's top is cut to 0.45 fs where the record cannot reach it; returns (rms, band used)."""
    lo, hi = band_hz[0], min(band_hz[1], 0.45 * fs_hz)
    df = fs_hz / n
    i0, i1 = max(int(math.ceil(lo / df)), 1), min(int(math.floor(hi / df)), spec.size - 1)
    if i1 < i0:
        return float("nan"), (lo, hi)
    f = np.arange(i0, i1 + 1) * df
    # single-sided power of each bin: 2 |X|^2 / n^2 (no DC or Nyquist in a 10 Hz-0.45 fs band)
    power = 2.0 * np.abs(spec[i0:i1 + 1]) ** 2 / n**2 / (2 * np.pi * f) ** 2
    return float(np.sqrt(power.sum()) * 1e3), (lo, hi)
