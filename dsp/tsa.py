"""Angular resampling (computed order tracking) and the time-synchronous average.

The record is resampled at ``points_per_rev`` equal angles per revolution of the reference shaft
(the times from the speed profile, the samples by 4-point cubic Lagrange interpolation), cut into
whole revolutions and averaged. The regular, residual and difference signals follow Lebold,
McClintic, Campbell, Byington & Maynard (2000) and the MATLAB Predictive Maintenance Toolbox
``tsaregular``/``tsaresidual``/``tsadifference``: regular = shaft orders 1..``shaft_orders`` and the
mesh harmonics; residual = TSA minus the regular signal; difference = residual minus the mesh
harmonics' first-order sidebands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dsp.errors import DSPError, SignalTooShort
from dsp.speed import SpeedProfile

MIN_REVOLUTIONS = 3


def points_per_revolution(fs_hz: float, shaft_hz: float) -> int:
    """The power of two at or above the samples per revolution (no decimation, FFT-friendly)."""
    return 1 << max(5, int(math.ceil(math.log2(fs_hz / shaft_hz))))


def cubic_interpolate(x: NDArray[np.float64], position: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x`` at fractional sample positions by 4-point cubic Lagrange interpolation (ends clamped):
    the cubic through x[i-1..i+2] in power form, evaluated by Horner's rule."""
    return _cubic_padded(_pad(x), position, x.size)


def _inner(x: NDArray[np.float64], lo: float, hi: float) -> bool:
    """Whether positions within [lo, hi] have all four neighbours inside ``x``: then ``x`` itself
    serves for its padded copy (:func:`_cubic_padded` with ``padded=False``). (A sample of margin
    on either side: a position made between two grid times may round past the lower one.)"""
    return lo >= 2.0 and hi <= x.size - 4.0


def _pad(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``x`` with its end samples repeated (one before, two after), so that the four neighbours of
    every clamped position are plain offsets: no index clipping per point."""
    return np.concatenate([x[:1], x, x[-1:], x[-1:]])


def _cubic_padded(xp: NDArray[np.float64], position: NDArray[np.float64], n: int,
                  padded: bool = True) -> NDArray[np.float64]:
    """``xp``: the record padded by :func:`_pad`, or (``padded=False``) the record itself where every
    position has its four neighbours inside it (:func:`_inner`)."""
    if padded:
        f = np.clip(position, 0.0, n - 1.0)
    else:
        # inner positions need no clamp; and one sample down, the index is the record's of x[i - 1]
        # as the padded copy's is (the fraction is the same: the shift by one is exact)
        f = position - 1.0
    i = f.astype(np.intp)
    f -= i
    # the four gathers are fresh arrays, so the coefficients are worked in place in them: at a
    # block's size the temporaries cost more than the arithmetic
    xm1, x0, x1, x2 = xp[i], xp[1:][i], xp[2:][i], xp[3:][i]
    d = x1
    d -= x0  # x1 - x0
    c3 = x2
    c3 -= xm1
    c3 *= 1.0 / 6.0
    c3 -= 0.5 * d  # (x2 - xm1) / 6 + (x0 - x1) / 2
    c2 = xm1
    c2 += d
    c2 -= x0
    c2 *= 0.5  # (xm1 + x1) / 2 - x0
    c1 = d
    c1 -= c2
    c1 -= c3  # x1 - x0 - c2 - c3
    out = c3
    for c in (c2, c1, x0):  # Horner
        out *= f
        out += c
    return out


@dataclass(frozen=True, slots=True)
class AngularRecord:
    """The record at equal shaft angles: ``revolutions`` x ``points_per_rev`` samples."""

    samples: NDArray[np.float64]
    #: the TSA once made (the measurement, its indicators and the shaft's local-fault test all read it)
    _tsa: NDArray[np.float64] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def revolutions(self) -> int:
        return self.samples.shape[0]

    @property
    def points_per_rev(self) -> int:
        return self.samples.shape[1]

    def tsa(self) -> NDArray[np.float64]:
        """The time-synchronous average: the mean over revolutions (made once; read-only, since
        every reader shares it)."""
        if self._tsa is None:
            tsa = self.samples.mean(axis=0)
            tsa.flags.writeable = False
            object.__setattr__(self, "_tsa", tsa)
        return self._tsa


def angular_resample(x: NDArray[np.float64], fs_hz: float, speed: SpeedProfile, points_per_rev: int) -> AngularRecord:
    """Computed order tracking over every whole revolution that the speed profile covers;
    ``points_per_rev`` a multiple of 16 (:func:`points_per_revolution` gives a power of two >= 32)."""
    if points_per_rev < 16 or points_per_rev % 16:
        raise DSPError(f"{points_per_rev=} is not a multiple of 16")
    r0, r1 = speed.revolution_span
    t_end = (x.size - 3) / fs_hz
    r1 = min(r1, float(np.interp(t_end, speed.knot_t_s, speed.knot_rev)))
    # whole revolutions from the speed reference's zero, clear of the first samples (interpolation)
    first = float(np.interp(1.0 / fs_hz, speed.knot_t_s, speed.knot_rev))
    if first > r0:
        r0 += math.ceil(first - r0)
    n_rev = int(math.floor(r1 - r0))
    if n_rev < MIN_REVOLUTIONS:
        raise SignalTooShort(f"the record covers {max(r1 - r0, 0):.2f} revolutions of the reference shaft; the average "
                             f"needs at least {MIN_REVOLUTIONS}: record longer (>= {MIN_REVOLUTIONS / speed.shaft_hz:.2f} s)")
    # times of the angle grid: exact (spline) at 16 points per revolution, linear in between; the
    # samples in blocks of revolutions, so no full-length temporaries are built
    coarse = r0 + np.arange(n_rev * 16 + 1) / 16
    t_coarse = speed.times_at(coarse) * fs_hz
    out = np.empty((n_rev, points_per_rev))
    # every 1/16 revolution holds the same fractions of its step, so the linear interpolation is an
    # outer product (what np.interp computes on this grid, without its search per point)
    step = points_per_rev // 16
    frac = np.arange(step) * (1.0 / step)
    slope = np.diff(t_coarse)
    block = 8
    # the positions lie between the coarse grid's (linear in between): within the record's inner
    # samples, as they do once the first and last samples are clear, no padded copy of it is made
    padded = not _inner(x, float(t_coarse.min()), float(t_coarse.max()))
    xp = _pad(x) if padded else x
    for a in range(0, n_rev, block):
        b = min(a + block, n_rev)
        position = slope[16 * a:16 * b, None] * frac[None, :] + t_coarse[16 * a:16 * b, None]
        out[a:b] = _cubic_padded(xp, position.ravel(), x.size, padded).reshape(b - a, points_per_rev)
    return AngularRecord(out)


@dataclass(frozen=True, slots=True)
class TsaSignals:
    """The regular, residual and difference signals of one TSA (see the module docstring), and the
    TSA's ``spectrum`` (its rfft) they are made from."""

    spectrum: NDArray[np.complex128]
    regular: NDArray[np.float64]
    residual: NDArray[np.float64]
    difference: NDArray[np.float64]


def mesh_orders(teeth: int, points_per_rev: int) -> list[int]:
    return [k * teeth for k in range(1, points_per_rev // (2 * teeth) + 1) if k * teeth < points_per_rev // 2]


def _order_masks(teeth: int, n: int, shaft_orders: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The bins of an rfft of ``n`` samples kept by the regular signal (shaft orders
    1..shaft_orders and the mesh harmonics) and by the mesh harmonics' first-order sidebands."""
    size = n // 2 + 1
    mesh = mesh_orders(teeth, n)
    masks = []
    for orders in (set(range(1, shaft_orders + 1)) | set(mesh), {o + d for o in mesh for d in (-1, 1)}):
        mask = np.zeros(size, dtype=bool)
        mask[[o for o in orders if 0 < o < size]] = True
        masks.append(mask)
    return masks[0], masks[1]


def tsa_signals(tsa: NDArray[np.float64], teeth: int, shaft_orders: int = 3) -> TsaSignals:
    """Regular (shaft orders 1..shaft_orders and every mesh harmonic: tsaregular), residual (the TSA
    without its mean and its regular signal: tsaresidual) and difference (the residual without the
    mesh harmonics' first-order sidebands: tsadifference) signals, from one FFT of the TSA."""
    spec = np.fft.rfft(tsa)
    regular_bins, sideband_bins = _order_masks(teeth, tsa.size, shaft_orders)
    regular = np.fft.irfft(np.where(regular_bins, spec, 0.0), n=tsa.size)
    residual = tsa - tsa.mean() - regular
    difference = residual - np.fft.irfft(np.where(sideband_bins, spec, 0.0), n=tsa.size)
    return TsaSignals(spec, regular, residual, difference)

