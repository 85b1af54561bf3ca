"""Spectra: the TSA's amplitude spectrum in orders, mesh harmonics with their scatter across
revolutions, mesh detection, the raw spectrum in Hz and the envelope spectrum."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.fft import next_fast_len

from dsp.errors import InvalidRecording
from dsp.tsa import AngularRecord

#: A mesh is "found" when at least MESH_HARMONICS_REQUIRED of its first MESH_HARMONICS_CHECKED
#: harmonics stand MESH_SNR_THRESHOLD_DB above the median of the orders around each (the local floor
#: of the TSA spectrum). One strong line at the right order is not a mesh: on the gearless CWRU
#: record a tooth count of 32 or 59 lines up with bearing lines at 2 of 4 harmonics at most, while
#: the SpectraQuest gearbox shows all four >= 13 dB.
MESH_SNR_THRESHOLD_DB = 10.0
MESH_HARMONICS_CHECKED = 4
MESH_HARMONICS_REQUIRED = 3


def order_spectrum(tsa: NDArray[np.float64]) -> NDArray[np.float64]:
    """Single-sided amplitude spectrum of one revolution: entry o is the amplitude at order o."""
    amp = 2 * np.abs(np.fft.rfft(tsa)) / tsa.size
    amp[0] /= 2
    return amp


@dataclass(frozen=True, slots=True)
class Harmonics:
    """Mesh harmonics k = 1..K at orders k * teeth: amplitude of the average and its standard error
    (from the scatter of the per-revolution complex amplitudes); ``segment_log_amplitude``
    (SEGMENTS, K): the log amplitude of the average over each of the record's consecutive segments
    (how the mesh wanders within the record, which the sensors of one gearbox share)."""

    k: NDArray[np.int64]
    orders: NDArray[np.int64]
    amplitude: NDArray[np.float64]
    stderr: NDArray[np.float64]
    segment_log_amplitude: NDArray[np.float64] | None = None


#: The record's segments of :attr:`Harmonics.segment_log_amplitude` (each needs a few revolutions).
SEGMENTS = 8


def mesh_harmonics(angular: AngularRecord, teeth: int, count: int) -> Harmonics:
    """Amplitudes at orders k * teeth for k = 1..count (those below the angular Nyquist)."""
    ppr = angular.points_per_rev
    ks = np.array([k for k in range(1, count + 1) if k * teeth < ppr // 2], dtype=np.int64)
    orders = ks * teeth
    # one FFT per revolution, in blocks of revolutions; only the mesh orders are kept
    per_rev = np.concatenate([np.fft.rfft(angular.samples[i:i + 16], axis=1)[:, orders]
                              for i in range(0, angular.revolutions, 16)]) * (2.0 / ppr)
    mean = per_rev.mean(axis=0)
    n = per_rev.shape[0]
    stderr = np.sqrt(np.sum(np.abs(per_rev - mean) ** 2, axis=0) / max(n - 1, 1) / n)
    segments = None
    if n >= 4 * SEGMENTS:
        parts = np.array_split(per_rev, SEGMENTS)
        segments = np.log(np.maximum(np.stack([np.abs(p.mean(axis=0)) for p in parts]), 1e-300))
    return Harmonics(ks, orders, np.abs(mean), stderr, segments)


def sideband_amplitudes(spectrum: NDArray[np.float64], order: int, count: int = 3) -> NDArray[np.float64]:
    """Amplitudes at orders ``order`` - count .. ``order`` + count, except the centre: (2 count,)."""
    idx = [order + d for d in range(-count, count + 1) if d != 0]
    return np.array([spectrum[i] if 0 < i < spectrum.size else 0.0 for i in idx])


def local_floor(spectrum: NDArray[np.float64], order: int, teeth: int) -> float:
    """Median amplitude of the orders within half a mesh spacing of ``order``, excluding it and its
    first three sidebands on either side."""
    half = max(teeth // 2, 4)
    idx = [o for o in range(order - half, order + half + 1) if abs(o - order) > 3 and 0 < o < spectrum.size]
    return float(np.median(spectrum[idx])) if idx else 0.0


def harmonic_snr_db(spectrum: NDArray[np.float64], teeth: int, harmonics: int = MESH_HARMONICS_CHECKED) -> NDArray[np.float64]:
    """Level of each of the first ``harmonics`` mesh harmonics over its local floor, dB."""
    out = []
    for k in range(1, harmonics + 1):
        o = k * teeth
        if o >= spectrum.size:
            break
        floor, level = local_floor(spectrum, o, teeth), spectrum[o]
        out.append(20 * math.log10(level / floor) if floor > 0 and level > 0 else (200.0 if level > 0 else -200.0))
    return np.array(out)


def mesh_found(snr_db: NDArray[np.float64]) -> bool:
    """At least MESH_HARMONICS_REQUIRED (or all, where fewer fit below Nyquist) harmonics over the threshold."""
    if snr_db.size == 0:
        return False
    need = min(MESH_HARMONICS_REQUIRED, snr_db.size)
    return int(np.count_nonzero(snr_db >= MESH_SNR_THRESHOLD_DB)) >= need


def real_spectrum(x: NDArray[np.float64]) -> NDArray[np.complex128]:
    """The plain (unwindowed) rfft of a record with its DC bin zeroed (the mean only sits there, so
    no copy of the record is made to subtract it)."""
    spec = np.fft.rfft(x)
    spec[0] = 0.0
    return spec


def hann_amplitude(spec: NDArray[np.complex128], n: int) -> NDArray[np.float64]:
    """Amplitude spectrum of the periodic-Hann-windowed signal from its plain rfft ``spec`` (of ``n``
    samples), amplitude-corrected (a sine of amplitude A shows A at its bin).

    The window's spectrum is the plain one convolved with (-1/4, 1/2, -1/4), so no second FFT and no
    window array are needed; the bins beyond either end of an rfft are the conjugates of those
    inside. The coherent gain is 1/2. Worked in blocks of bins, so the temporaries stay small.
    """
    size = spec.size
    amp = np.empty(size)
    scale = 4.0 / n
    step = 1 << 16
    for a in range(0, size, step):
        b = min(a + step, size)
        lo, hi = max(a - 1, 0), min(b + 1, size)
        seg = spec[lo:hi]
        hann = 0.5 * seg
        hann[1:-1] -= 0.25 * (seg[:-2] + seg[2:])
        if lo == 0:  # bin -1 is conj(bin 1)
            hann[0] -= 0.5 * seg[1].real if size > 1 else 0.0
        if hi == size:  # bin size is conj(bin size-2) for even n (Nyquist last), conj(bin size-1) for odd n
            hann[-1] -= 0.5 * seg[-2].real if n % 2 == 0 else 0.25 * (seg[-2] + np.conj(seg[-1]))
        amp[a:b] = np.abs(hann[a - lo: a - lo + (b - a)]) * scale
    return amp


@dataclass(frozen=True, slots=True)
class EnvelopeSpectrum:
    """Spectrum of the envelope of the band [band_lo_hz, band_hi_hz]: ``freqs_hz``, ``amplitude``."""

    band_lo_hz: float
    band_hi_hz: float
    freqs_hz: NDArray[np.float64]
    amplitude: NDArray[np.float64]

    def peak(self, lo_hz: float, hi_hz: float) -> float:
        """Frequency (Hz) of the highest envelope line in [lo_hz, hi_hz], refined by a parabola."""
        sel = np.flatnonzero((self.freqs_hz >= lo_hz) & (self.freqs_hz <= hi_hz))
        if sel.size == 0:
            raise InvalidRecording(f"no envelope line between {lo_hz:.4g} and {hi_hz:.4g} Hz")
        i = int(sel[np.argmax(self.amplitude[sel])])
        if 0 < i < self.amplitude.size - 1:
            a, b, c = self.amplitude[i - 1:i + 2]
            den = a - 2 * b + c
            shift = 0.5 * (a - c) / den if den != 0 else 0.0
        else:
            shift = 0.0
        return float(self.freqs_hz[i] + shift * (self.freqs_hz[1] - self.freqs_hz[0]))


def envelope_spectrum(spec: NDArray[np.complex128], n: int, fs_hz: float, band_lo_hz: float,
                      band_hi_hz: float) -> EnvelopeSpectrum:
    """Envelope spectrum from a record's complex spectrum (``n`` samples): the band-pass is a
    selection of bins, the analytic band signal their inverse FFT at a rate of the band's width
    (base band, a fast FFT length at or above it), the envelope its modulus (band-pass + Hilbert,
    done in the frequency domain), its spectrum Hann-windowed as in :func:`hann_amplitude`."""
    nyq = fs_hz / 2
    if not (0 < band_lo_hz < band_hi_hz <= nyq):
        raise InvalidRecording(f"envelope band {band_lo_hz:g}-{band_hi_hz:g} Hz must lie within 0-{nyq:g} Hz")
    df = fs_hz / n
    i0, i1 = int(math.ceil(band_lo_hz / df)), int(math.floor(band_hi_hz / df))
    m = next_fast_len(max(16, i1 - i0 + 1))
    band = np.zeros(m, dtype=complex)
    band[: i1 - i0 + 1] = spec[i0:i1 + 1]
    env = np.abs(np.fft.ifft(band))
    env *= (m / n) * 2  # in place: one record-sized temporary fewer
    amp = hann_amplitude(real_spectrum(env), m)
    fs_env = m * df
    return EnvelopeSpectrum(band_lo_hz, band_hi_hz, np.fft.rfftfreq(m, 1.0 / fs_env), amp)
