"""Line spectra of a record for the speed search (:mod:`dsp.speedsearch`): Hann amplitude spectra of
a few segments, their levels over a running-median noise floor, and the mains lines (50 or 60 Hz and
harmonics) found in them, to be masked."""

from __future__ import annotations

import math

import numpy as np
import scipy.fft
from numpy.typing import NDArray

#: Line strength: 0 at LINE_DB_LO over the floor, 1 at LINE_DB_HI and above.
LINE_DB_LO, LINE_DB_HI = 6.0, 20.0
#: Mains: nominal frequencies, the search window around each harmonic's nominal frequency for the
#: fundamental estimate, and the level a line must reach to be treated as mains.
MAINS_HZ = (50.0, 60.0)
MAINS_WINDOW = 0.005
MAINS_LINE_DB = 10.0
#: Windows transformed at once (a multiple of the single-precision SIMD width the FFT vectorises over).
FFT_BATCH = 8


def noise_floor(amp: NDArray[np.float64], block: int = 256) -> NDArray[np.float64]:
    """A local noise floor along the last axis (one per spectrum): the median of blocks of
    ``block`` bins, interpolated linearly between the blocks' centres (held beyond the first and
    the last), as numpy's median and interp give it."""
    n = amp.shape[-1] // block
    if n < 2:
        med = np.median(amp, axis=-1, keepdims=True)
        return np.broadcast_to(np.where(med != 0, med, 1e-300), amp.shape).copy()
    # each block sorted: a few hundred short sorts cost an eighth of as many partitions for two
    # middle values; the median is the mean of those two (the middle one of an odd block)
    ordered = np.sort(amp[..., : n * block].reshape(-1, n, block), axis=-1)
    half = block // 2
    med = (ordered[..., half - 1] + ordered[..., half]) / 2 if block % 2 == 0 else ordered[..., half]
    # between two centres the bins sit at the same offsets from the lower one: the interpolation
    # is slope x offset + median per block (interp's formula, without its search per bin)
    c0 = 0.5 * block
    first = math.ceil(c0)
    offsets = (first - c0) + np.arange(block, dtype=np.float64)
    slopes = (med[:, 1:] - med[:, :-1]) / float(block)
    floor = np.empty((med.shape[0], amp.shape[-1]))
    floor[:, :first] = med[:, :1]
    inner = floor[:, first:first + (n - 1) * block].reshape(-1, n - 1, block)
    np.multiply(slopes[:, :, None], offsets, out=inner)
    inner += med[:, :-1, None]
    floor[:, first + (n - 1) * block:] = med[:, -1:]
    return np.maximum(floor, 1e-300, out=floor).reshape(amp.shape)


def segment_spectra(x: NDArray[np.float64], fs_hz: float) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """Hann amplitude spectra of ~2.5 s windows (a power of two, at most half the record), 50 %
    overlap, grouped into at most 6 segments (power averaged within a segment): (segments x bins,
    bin width, segment centre times)."""
    n = x.size
    nfft = 1 << int(math.floor(math.log2(max(64, min(n // 2, 2.56 * fs_hz)))))
    hop = nfft // 2
    starts = np.arange(0, n - nfft + 1, hop)
    frames = np.lib.stride_tricks.sliding_window_view(x, nfft)[::hop]  # a view: no copy of the windows
    # single precision: the line strengths are levels over a floor 6-20 dB below them, far above
    # its 1e-7 rounding; the one copy of the windows and their transform then cost half
    win = hann(nfft)
    means = half_overlap_means(x, nfft)
    # the windows' power, transformed FFT_BATCH windows at a time whatever their segment: the
    # transform works on that many single-precision rows side by side (a segment's three or four
    # windows leave lanes idle); a batch's temporaries stay a few MB
    power = np.empty((starts.size, nfft // 2 + 1), dtype=np.float32)
    for a in range(0, starts.size, FFT_BATCH):
        rows = slice(a, min(a + FFT_BATCH, starts.size))
        centred = np.multiply(frames[rows], win, out=np.empty((rows.stop - a, nfft), dtype=np.float32),
                              casting="same_kind")
        # (x - mean) w, the mean of each window out (the means rounded to single precision, then
        # times the window: one product per window, all at once)
        centred -= means[rows].astype(np.float32)[:, None] * win
        spec = scipy.fft.rfft(centred, axis=1)
        np.add(np.square(spec.real), np.square(spec.imag), out=power[rows])
    spectra, times = [], []
    first = 0
    # a segment's power summed over its windows in their order
    for g in np.array_split(starts, min(6, starts.size)):
        spectra.append(np.sqrt(power[first:first + g.size].sum(axis=0, dtype=np.float64) / g.size))
        times.append((g[0] + g[-1] + nfft) / 2 / fs_hz)
        first += g.size
    return np.array(spectra), fs_hz / nfft, np.array(times)


def half_overlap_means(x: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The means of the windows of ``n`` (even) samples of ``x`` at hops of n / 2: each window is
    two half-windows, so the record is summed once in halves, not twice over in windows."""
    hop = n // 2
    count = (x.size - n) // hop + 1
    halves = x[:(count + 1) * hop].reshape(count + 1, hop).sum(axis=1, dtype=np.float64)
    return (halves[:-1] + halves[1:]) / n


def hann(n: int) -> NDArray[np.float32]:
    """The symmetric Hann window of ``n`` points (as numpy.hanning), single precision."""
    return (0.5 - 0.5 * np.cos(np.arange(n, dtype=np.float32) * np.float32(2 * np.pi / max(n - 1, 1)))).astype(np.float32)


def level_db(amp: NDArray[np.float64]) -> NDArray[np.float64]:
    return 20 * np.log10(np.maximum(amp, 1e-300) / noise_floor(amp))


def mains_lines(mean_db: NDArray[np.float64], df: float, fs_hz: float) -> tuple[NDArray[np.bool_], list[float]]:
    """Bins of mains lines. For 50 and 60 Hz: the peaks (>= 10 dB) of its first four harmonics within
    +-0.5 % of nominal each give a fundamental; at least two of them must agree (within 1.5 bins of
    their harmonic), so that one machine line near a mains harmonic (a 200.6 Hz mesh beside 4 x
    50 Hz) is not taken for mains, and no sub-harmonic series may stand beside them
    (:func:`_machine_series`). Then every harmonic's line (bins >= 6 dB within 2 bins + 0.1 %
    of it: the grid frequency wanders) is masked."""
    mask = np.zeros(mean_db.size, dtype=bool)
    found: list[float] = []
    for base in MAINS_HZ:
        peaks: list[tuple[float, int, float]] = []  # (level, harmonic, fundamental estimate)
        for n in range(1, 5):
            lo, hi = int(n * base * (1 - MAINS_WINDOW) / df), int(math.ceil(n * base * (1 + MAINS_WINDOW) / df))
            if hi + 1 >= mean_db.size or lo < 2:
                break
            i = lo + int(np.argmax(mean_db[lo:hi + 1]))
            # a line's peak inside the window: not the skirt of a stronger line beside it
            if not (lo < i < hi and mean_db[i] >= max(mean_db[i - 1], mean_db[i + 1]) and mean_db[i] >= MAINS_LINE_DB):
                continue
            a, b, c = mean_db[i - 1], mean_db[i], mean_db[i + 1]
            shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) < 0 else 0.0
            peaks.append((float(b), n, (i + shift) * df / n))
        if not peaks:
            continue
        _, n0, fm = max(peaks)
        agree = [n for _, n, f in peaks if abs(f - fm) * n <= 1.5 * df]
        if len(agree) < 2 or _machine_series(mean_db, df, fm):
            continue
        found.append(fm)
        for n in range(1, int(0.5 * fs_hz / fm) + 1):
            tol = 2 * df + n * fm * 1e-3
            lo, hi = max(int((n * fm - tol) / df), 0), min(int(math.ceil((n * fm + tol) / df)), mean_db.size - 1)
            sl = slice(lo, hi + 1)
            mask[sl] |= mean_db[sl] >= LINE_DB_LO
    return mask, found


def _machine_series(mean_db: NDArray[np.float64], df: float, fm: float) -> bool:
    """Whether lines stand at fractions j/2 or j/3 of the would-be mains frequency (at least two of
    the first few): mains has no sub-harmonics, a shaft at fm / 2 (30 Hz beside 60 Hz mains) has."""
    for d in (2, 3):
        hits = 0
        for j in range(1, 4 * d + 1):
            if j % d == 0:
                continue
            i = int(round(j * fm / d / df))
            if 2 <= i < mean_db.size - 2 and mean_db[i - 1:i + 2].max() >= MAINS_LINE_DB:
                hits += 1
        if hits >= 2:
            return True
    return False
