"""Speed reference of the reference shaft: revolutions as a function of time.

In order of preference: a tachometer channel (pulse times by threshold with hysteresis, any number
of pulses per revolution), given pulse times, a nominal speed refined from the vibration, or the
vibration alone (the strongest harmonic comb consistent with the tooth count). From the vibration
the slow speed variation is tracked by the phase of the strongest mesh harmonic (a band around it,
shifted to base band), which is computed order tracking without a tacho.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from dsp.errors import InvalidRecording, MissingSpeedReference

SpeedSource = Literal["tacho", "pulse-times", "nominal-refined", "nominal", "vibration"]


@dataclass(frozen=True, slots=True)
class SpeedProfile:
    """Shaft revolutions ``knot_rev`` at times ``knot_t_s`` (monotonic, interpolated between knots).

    ``shaft_hz`` is the mean speed, ``variation_pct`` (max - min) / mean of the speed smoothed over
    one revolution; ``warnings`` say what was odd (tacho dropouts, ...).
    """

    source: SpeedSource
    knot_t_s: NDArray[np.float64]
    knot_rev: NDArray[np.float64]
    shaft_hz: float
    variation_pct: float
    warnings: tuple[str, ...] = ()

    def times_at(self, revolutions: NDArray[np.float64]) -> NDArray[np.float64]:
        """Times (s) at which the shaft reaches ``revolutions``: a cubic spline through the knots.

        With one tacho pulse per revolution a straight line between pulses (constant speed within a
        revolution) misplaces the angle by up to T^2/8 max|df/dt|: 2e-4 rev for a 0.2 % speed wander
        at 0.5 Hz on a 3.4 Hz shaft, half a cycle at order 2360. The spline's error is of fourth order.
        """
        if self.knot_rev.size < 4:
            return np.interp(revolutions, self.knot_rev, self.knot_t_s)
        from scipy.interpolate import CubicSpline

        return CubicSpline(self.knot_rev, self.knot_t_s)(np.clip(revolutions, self.knot_rev[0], self.knot_rev[-1]))

    @property
    def revolution_span(self) -> tuple[float, float]:
        return float(self.knot_rev[0]), float(self.knot_rev[-1])


def pulse_times(tacho: NDArray[np.float64], fs_hz: float, *, threshold: float | None = None,
                hysteresis: float | None = None) -> NDArray[np.float64]:
    """Rising-edge times (s) of a pulse train: a Schmitt trigger at ``threshold`` +- ``hysteresis``/2
    (defaults: mid-range and 20 % of the range), each edge timed by linear interpolation where the
    signal crosses the threshold."""
    x = np.asarray(tacho)
    lo, hi = float(np.min(x)), float(np.max(x))
    span = hi - lo
    if not span > 0:
        raise MissingSpeedReference("the tacho channel is flat (no pulses): check the tacho, or analyse without it "
                                    "(give --shaft-rpm or let the speed be found from the vibration)")
    thr = lo + 0.5 * span if threshold is None else threshold
    hyst = 0.2 * span if hysteresis is None else hysteresis
    above = x > thr + hyst / 2
    below = x < thr - hyst / 2
    starts = np.flatnonzero(above[1:] & ~above[:-1]) + 1  # first sample of each run above the upper level
    ends = np.flatnonzero(above[:-1] & ~above[1:])  # last sample of each such run
    # Schmitt trigger: a run above counts as a rising edge only if the signal went below the lower
    # level since the previous run above (noise between the levels does not re-trigger)
    i = np.searchsorted(ends, starts) - 1
    last_end = np.where(i >= 0, ends[np.maximum(i, 0)] if ends.size else -1, -1)
    keep = np.array([below[e + 1:s_].any() for e, s_ in zip(last_end, starts)], dtype=bool)
    rising = starts[keep] if starts.size else starts
    # time each edge at the last upward threshold crossing before it, interpolated between samples
    cross = np.flatnonzero((x[:-1] <= thr) & (x[1:] > thr))
    if rising.size == 0 or cross.size == 0:
        return np.empty(0)
    at = cross[np.clip(np.searchsorted(cross, rising, side="right") - 1, 0, cross.size - 1)]
    a, b = x[at].astype(np.float64), x[at + 1].astype(np.float64)
    frac = np.where(b != a, (thr - a) / np.where(b != a, b - a, 1.0), 0.0)
    times = (at + frac) / fs_hz
    return times


def speed_from_pulses(times_s: NDArray[np.float64], pulses_per_rev: int = 1, *,
                      source: SpeedSource = "tacho") -> SpeedProfile:
    """Revolutions at the pulse times; missing pulses (an interval near m times the median) count as
    m pulses and are reported as dropouts."""
    t = np.asarray(times_s, dtype=float)
    if not isinstance(pulses_per_rev, int) or pulses_per_rev < 1:
        raise InvalidRecording(f"pulses_per_rev={pulses_per_rev!r} must be an integer >= 1")
    if t.size < 3:
        raise MissingSpeedReference(f"the tacho has {t.size} pulse(s): at least 3 are needed; check the tacho channel "
                                    "and --pulses-per-rev, or analyse without it")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise InvalidRecording("pulse times must increase")
    med = float(np.median(dt))
    steps = np.maximum(np.rint(dt / med), 1.0)
    warnings = []
    dropouts = int(np.sum(steps > 1))
    if dropouts:
        warnings.append(f"tacho dropouts: {int(np.sum(steps - 1))} missing pulse(s) in {dropouts} gap(s), bridged")
    rev = np.concatenate([[0.0], np.cumsum(steps)]) / pulses_per_rev
    shaft = (rev[-1] - rev[0]) / (t[-1] - t[0])
    return SpeedProfile(source, t, rev, float(shaft), _variation(t, rev), tuple(warnings))


def _variation(t: NDArray[np.float64], rev: NDArray[np.float64]) -> float:
    """(max - min) / mean of the speed averaged over whole revolutions, %."""
    n = int(math.floor(rev[-1] - rev[0]))
    if n < 2:
        return 0.0
    grid = rev[0] + np.arange(n + 1)
    tg = np.interp(grid, rev, t)
    speed = 1.0 / np.diff(tg)
    return float(100 * (speed.max() - speed.min()) / speed.mean())


def _floor(amp: NDArray[np.float64], block: int = 256) -> NDArray[np.float64]:
    """A local noise floor: the median of blocks of ``block`` bins, interpolated between blocks."""
    n = amp.size // block
    if n < 2:
        return np.full_like(amp, float(np.median(amp)) or 1e-300)
    med = np.median(amp[: n * block].reshape(n, block), axis=1)
    centres = (np.arange(n) + 0.5) * block
    return np.maximum(np.interp(np.arange(amp.size), centres, med), 1e-300)


def comb_search(freqs: NDArray[np.float64], amp: NDArray[np.float64], teeth: int, f_lo: float, f_hi: float,
                fs_hz: float) -> tuple[float, float]:
    """The shaft frequency f whose mesh comb k * teeth * f (every k below 45 % of fs, at least 2)
    is best filled with spectral lines; returns (f, score).

    Each comb point counts as a line by its level over the local floor (0 at 6 dB, 1 at 20 dB and
    above, linear between); with n lines among K points the score is n^2 / K. A comb at m f holds
    only the true comb's every m-th line (n and K both / m: the score / m); one at f / m puts half
    its points on noise (K x m, n unchanged); a comb of only a few very strong lines cannot outvote
    a full one. This keeps sensors whose spectrum is dominated by high harmonics from locking onto
    a multiple of the speed.
    """
    df = freqs[1] - freqs[0]
    snr = 20 * np.log10(np.maximum(amp, 1e-300) / _floor(amp, 64))
    line = np.clip((snr - 6.0) / 14.0, 0.0, 1.0)
    line = np.maximum(np.maximum(line, np.roll(line, 1)), np.roll(line, -1))  # +-1 bin of tolerance
    f_hi = min(f_hi, 0.45 * fs_hz / (2 * teeth))  # at least two harmonics in the band
    step = max(df / (2 * teeth), f_lo * 2e-4)
    cand = np.arange(f_lo, f_hi, step)
    if cand.size == 0:
        raise MissingSpeedReference(f"no shaft speed between {f_lo:.4g} and {f_hi:.4g} Hz fits this record's bandwidth")
    score = np.empty(cand.size)
    for i, c in enumerate(cand):
        k = np.arange(1, int(0.45 * fs_hz / (teeth * c)) + 1)
        n = line[np.rint(k * teeth * c / df).astype(np.int64)].sum()
        score[i] = n * n / k.size
    best = int(np.argmax(score))
    return float(cand[best]), float(score[best])


def _welch(x: NDArray[np.float64], fs_hz: float, seconds: float = 2.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Welch amplitude spectrum with ~``seconds`` segments: lines stay sharp under slow speed wander."""
    from scipy.signal import welch

    nper = min(x.size, 1 << int(math.ceil(math.log2(seconds * fs_hz))))
    f, p = welch(x - x.mean(), fs=fs_hz, window="hann", nperseg=nper, scaling="spectrum")
    return f, np.sqrt(2 * p)


def speed_from_vibration(x: NDArray[np.float64], fs_hz: float, teeth: int, *, nominal_hz: float | None = None,
                         search_pct: float = 1.0) -> SpeedProfile:
    """Shaft speed from the vibration alone (or refined from a nominal speed): comb search with the
    tooth count, then tracking of the strongest mesh harmonic's phase.

    Without ``nominal_hz`` the search spans shaft speeds from 3 revolutions in the record up to the
    one whose mesh sits at 45 % of fs; with it, +-``search_pct`` around it (1 %: a drive's or an RPM
    channel's speed is that good, and a wider window lets the comb find lines in any rich spectrum,
    e.g. at -1.9 % on the gearless CWRU record).
    """
    if not isinstance(teeth, int) or teeth < 1:
        raise MissingSpeedReference("finding the speed from the vibration needs the tooth count: give --teeth, "
                                    "--preset or --gear-file, or a speed (--shaft-rpm) or a tacho")
    duration = x.size / fs_hz
    freqs, amp = _welch(x, fs_hz)
    if nominal_hz is not None:
        lo, hi = nominal_hz * (1 - search_pct / 100), nominal_hz * (1 + search_pct / 100)
        source: SpeedSource = "nominal-refined"
    else:
        lo, hi = max(3.0 / duration, freqs[1] * 4 / teeth), 0.45 * fs_hz / teeth
        source = "vibration"
    f0, _ = comb_search(freqs, amp, teeth, lo, hi, fs_hz)
    # track the strongest of the first three mesh harmonics (higher ones leave the tracking band
    # when the speed drifts: it is +-0.45 shaft orders wide)
    df = freqs[1] - freqs[0]
    ks = [k for k in range(1, 4) if k * teeth * f0 < 0.45 * fs_hz]
    levels = [amp[int(round(k * teeth * f0 / df))] for k in ks]
    k_best = ks[int(np.argmax(levels))]
    return _track(x, fs_hz, f0, k_best * teeth, source)


def _track(x: NDArray[np.float64], fs_hz: float, shaft_hz: float, order: int, source: SpeedSource) -> SpeedProfile:
    """Revolutions over time from the phase of the order-``order`` tone: the band within half the
    shaft-sideband spacing of it, shifted to base band and decimated, unwrapped."""
    n = x.size
    spec = np.fft.rfft(x - x.mean())
    df = fs_hz / n
    fc = order * shaft_hz
    half = 0.45 * shaft_hz  # stay clear of the first-order shaft sidebands
    i0, i1 = int(math.floor((fc - half) / df)), int(math.ceil((fc + half) / df))
    i0, i1 = max(i0, 1), min(i1, spec.size - 1)
    band = np.zeros(1 << int(math.ceil(math.log2(max(8, 4 * (i1 - i0 + 1))))), dtype=complex)
    centre = int(round(fc / df))
    for i in range(i0, i1 + 1):
        band[(i - centre) % band.size] = spec[i]
    z = np.fft.ifft(band)
    t = np.arange(band.size) * (n / band.size) / fs_hz
    phase = np.unwrap(np.angle(z)) + 2 * np.pi * centre * df * t
    # drop the ends, where the band edges and the record edges distort the phase
    keep = (t > 0.02 * t[-1]) & (t < 0.98 * t[-1])
    tk, rev = t[keep], phase[keep] / (2 * np.pi * order)
    rev -= rev[0]
    if not np.all(np.diff(rev) > 0):
        raise MissingSpeedReference(f"the order-{order} mesh tone is too weak to track the speed: give a speed "
                                    "(--shaft-rpm) or a tacho")
    shaft = float((rev[-1] - rev[0]) / (tk[-1] - tk[0]))
    return SpeedProfile(source, tk, rev, shaft, _variation(tk, rev))


def speed_constant(shaft_hz: float, duration_s: float, source: SpeedSource = "nominal") -> SpeedProfile:
    """A constant speed over the record (a given speed, with nothing to refine it by)."""
    if not (math.isfinite(shaft_hz) and shaft_hz > 0):
        raise InvalidRecording(f"shaft speed {shaft_hz!r} Hz must be > 0")
    t = np.array([0.0, duration_s])
    return SpeedProfile(source, t, t * shaft_hz, float(shaft_hz), 0.0)
