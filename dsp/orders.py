"""Tacho-less order tracking: the shaft angle over time from the vibration.

Two steps after the speed search (:mod:`dsp.speedsearch`) has given the speed and its ramp:

1. **Short-time speed** (the zoom): in windows of ~1/4 s (hop 1/8 s), the speed within +-1.5 %
   of the coarse trajectory that best fills the strong lines of the hypothesis (the power at
   order x speed, summed over the lines; the peak refined by parabolic interpolation). Many lines
   at once keep this robust where one line would be lost in noise; the high orders make it precise.
   The speeds, smoothed and integrated, give a first angle that follows ramps and slow wander.
2. **Phase of one line**: the record is demodulated by the first angle at the line's order
   (x exp(-i 2 pi order angle)), low-passed to +-0.45 shaft orders (clear of the first-order
   sidebands) and decimated; the unwrapped phase of what remains corrects the angle. This is the
   band-pass / analytic signal / unwrapped phase of tacho-less order tracking, with the band
   following the machine instead of sitting still.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import scipy.fft
from numpy.typing import NDArray
from scipy.fft import next_fast_len

from dsp.errors import MissingSpeedReference
from dsp.linespectra import half_overlap_means, hann

#: Short-time speed windows and their hop, s (at least 2**9 samples).
WINDOW_S, HOP_S = 0.25, 0.125
#: The short-time speed is searched within this relative distance of the coarse trajectory.
ZOOM = 0.015
#: Short-time windows scored at once.
WINDOW_BLOCK = 16
#: Half-width of the demodulated band, in shaft orders.
BAND_ORDERS = 0.45


def short_time_speed(x: NDArray[np.float64], fs_hz: float, coarse_hz: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                     orders: list[float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Window centre times (s) and speeds (Hz) from the lines at ``orders``; ``coarse_hz`` gives the
    coarse speed (Hz) at given times (s)."""
    n = 1 << max(9, int(round(math.log2(WINDOW_S * fs_hz))))
    hop = n // 2
    if x.size < 2 * n or not orders:
        return np.empty(0), np.empty(0)
    starts = np.arange(0, x.size - n + 1, hop)
    centres = starts + n // 2
    f_coarse = np.asarray(coarse_hz(centres / fs_hz), dtype=float)
    df = fs_hz / n
    rel = np.linspace(-ZOOM, ZOOM, 121)
    o = np.asarray(orders, dtype=float)
    frames = np.lib.stride_tricks.sliding_window_view(x, n)[::hop]  # a view: no copy of the windows
    win = hann(n)
    means = half_overlap_means(x, n)
    win_spectrum = np.fft.rfft(win.astype(np.float64))
    # windows in blocks: each window's score is its own, and a block's temporaries stay small
    # (a whole record's at once are fresh memory of tens of MB, faulted in page by page)
    score = np.empty((starts.size, rel.size))
    for w0 in range(0, starts.size, WINDOW_BLOCK):
        w1 = min(w0 + WINDOW_BLOCK, starts.size)
        score[w0:w1] = _window_scores(frames[w0:w1], means[w0:w1], f_coarse[w0:w1], rel, o, df, win, win_spectrum)
    best = np.clip(np.argmax(score, axis=1), 1, rel.size - 2)
    r = np.arange(score.shape[0])
    a, b, c = score[r, best - 1], score[r, best], score[r, best + 1]
    denom = a - 2 * b + c
    shift = np.where(denom < 0, 0.5 * (a - c) / np.where(denom < 0, denom, -1.0), 0.0)
    step = rel[1] - rel[0]
    speed = f_coarse * (1 + rel[best] + np.clip(shift, -1, 1) * step)
    return centres / fs_hz, speed


def _window_scores(frames: NDArray[np.float64], means: NDArray[np.float64], f_coarse: NDArray[np.float64],
                   rel: NDArray[np.float64], o: NDArray[np.float64], df: float, win: NDArray[np.float32],
                   win_spectrum: NDArray[np.complex128]) -> NDArray[np.float64]:
    """(windows x candidates) how well the speeds f_coarse (1 + rel) of each window fill the lines
    at orders ``o``: the sum over the lines of the power at order x speed, each line normalised by
    its best over the candidates."""
    n = frames.shape[1]
    # bins of every (window, candidate, line); the power interpolated linearly between bins
    pos = (f_coarse[:, None, None] * (1 + rel)[None, :, None] * o[None, None, :]) / df
    ok = pos < n // 2 - 1
    if not ok.all():
        pos[~ok] = 0.0
    i = pos.astype(np.int64)
    w = pos - i
    # only the bins up to the highest one read are kept (the lines sit well below Nyquist); single
    # precision: the power is compared between neighbouring bins of one line, far above its rounding
    top = int(i.max()) + 2
    spec = scipy.fft.rfft(np.multiply(frames, win, out=np.empty(frames.shape, dtype=np.float32), casting="same_kind"),
                          axis=1)[:, :top]
    # each window's mean is taken out in the spectrum, at the bins read only: the transform of
    # (x - mean) w is X_w - mean W
    spec -= (means[:, None] * win_spectrum[None, :top]).astype(np.complex64)
    power = (spec.real ** 2 + spec.imag ** 2).astype(np.float64).ravel()
    flat = i + (np.arange(spec.shape[0]) * top)[:, None, None]  # (window, bin) in the flattened power
    below = power.take(flat)
    # each line normalised by its own level in the window, so the strongest does not decide alone
    p = below + (power.take(flat + 1) - below) * w
    if not ok.all():
        p *= ok
    p /= np.maximum(p.max(axis=1, keepdims=True), 1e-300)
    return p.sum(axis=2)


def angle_from_speeds(t_s: NDArray[np.float64], speed_hz: NDArray[np.float64], duration_s: float,
                      fs_hz: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Knots (times, revolutions) of the angle whose speed passes through ``speed_hz`` at ``t_s``:
    outliers (more than 4 median deviations from a running median of 5) replaced by that median,
    the speed held at the ends, integrated by the trapezoidal rule on a grid of 1/64 s."""
    from scipy.ndimage import median_filter

    med = median_filter(speed_hz, size=5, mode="nearest")
    dev = np.abs(speed_hz - med)
    mad = max(float(np.median(dev)), 1e-12)
    clean = np.where(dev > 4 * 1.4826 * mad, med, speed_hz)
    grid = np.arange(0.0, duration_s + 1 / 64, 1 / 64)
    f = np.interp(grid, t_s, clean)
    rev = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(grid))])
    return grid, rev


def track_phase(x: NDArray[np.float64], fs_hz: float, knot_t: NDArray[np.float64], knot_rev: NDArray[np.float64],
                order: float, *, spectrum: NDArray[np.complex128] | None = None,
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Times and revolutions from the phase of the order-``order`` line around the angle given by
    the knots (module docstring, step 2). ``spectrum``: the record's rfft, where the caller has it.

    Only the band that the demodulation can bring within +-BAND_ORDERS of zero matters: the line's
    frequency swept by the first angle's speed range, widened by the low-pass's half-width. That
    band of the record's spectrum, brought to base band at a rate of a few times its width, is the
    analytic line signal; it is demodulated there, so no full-length complex exponential or FFT is
    made (the same numbers as demodulating the record, up to the leakage of lines far outside it).
    """
    n = x.size
    spec = np.fft.rfft(x) if spectrum is None else spectrum
    df = fs_hz / n
    shaft = float((knot_rev[-1] - knot_rev[0]) / (knot_t[-1] - knot_t[0]))
    half = int(math.floor(BAND_ORDERS * shaft / df))
    speeds = np.diff(knot_rev) / np.diff(knot_t)
    margin = half + 8  # bins: the low-pass's half-width and the window of its edges
    k1 = max(1, int(math.floor(order * float(speeds.min()) / df)) - margin)
    k2 = min(spec.size - 1, int(math.ceil(order * float(speeds.max()) / df)) + margin)
    if k2 <= k1:
        raise MissingSpeedReference(f"the order-{order:g} line lies beyond the record's band")
    m = next_fast_len(4 * (k2 - k1 + 1))
    band = np.zeros(m, dtype=complex)
    band[: k2 - k1 + 1] = spec[k1:k2 + 1]
    analytic = np.fft.ifft(band)  # the band at m equally spaced times, shifted down by k1 bins
    t_low = np.arange(m) * (n / m) / fs_hz
    # demodulated by the first angle at the line's order (the k1 shift taken back in the same phase)
    cycles = order * np.interp(t_low, knot_t, knot_rev) - k1 * np.arange(m) / m
    low = np.fft.fft(analytic * np.exp(-2j * np.pi * (cycles - np.floor(cycles))))
    size = 1 << int(math.ceil(math.log2(max(8, 4 * (2 * half + 1)))))
    band = np.zeros(size, dtype=complex)
    band[: half + 1] = low[: half + 1]
    band[size - half:] = low[m - half:] if half else band[size - half:]
    zd = np.fft.ifft(band)
    td = np.arange(size) * (n / size) / fs_hz
    psi = np.unwrap(np.angle(zd))
    rev = np.interp(td, knot_t, knot_rev) + psi / (2 * np.pi * order)
    keep = (td > 0.02 * td[-1]) & (td < 0.98 * td[-1])  # the band's edges distort the ends
    tk, rk = td[keep], rev[keep] - rev[keep][0]
    if tk.size < 4 or not np.all(np.diff(rk) > 0):
        raise MissingSpeedReference(f"the order-{order:g} line is too weak to track the speed")
    return tk, rk
