"""Speed reference of the reference shaft: revolutions as a function of time.

In order of preference: a tachometer channel (pulse times by threshold with hysteresis, any number
of pulses per revolution), given pulse times, the vibration (the joint hypothesis of the shafts'
and meshes' lines, :mod:`dsp.speedsearch`, within a prior's speed window where one is given, then
tacho-less order tracking, :mod:`dsp.orders`), or a given speed taken as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from dsp.errors import InvalidRecording, MissingSpeedReference
from dsp.orders import angle_from_speeds, short_time_speed, track_phase
from dsp.speedsearch import SAME_SPEED, Kinematics, SpeedSearch, search_speed

SpeedSource = Literal["tacho", "pulse-times", "nominal", "vibration"]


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
    #: How sure the speed is, in [0, 1]: 1 from a tacho or given pulses, the search's confidence
    #: from the vibration, 0 for a speed taken as given with nothing in the record to confirm it.
    confidence: float = 1.0
    #: (shaft_hz, score) of the best other hypotheses of the vibration search, best first.
    alternatives: tuple[tuple[float, float], ...] = ()
    search: SpeedSearch | None = None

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


#: Lines followed by the short-time speed: the strongest, at least this far over the floor.
TRACK_LINE_DB = 10.0
TRACK_LINES = 12


def speed_from_vibration(x: NDArray[np.float64], fs_hz: float, kinematics: Kinematics | int, *,
                         window_hz: tuple[float, float] | None = None,
                         spectrum: NDArray[np.complex128] | None = None) -> SpeedProfile:
    """Shaft speed from the vibration alone: the joint-hypothesis search (:mod:`dsp.speedsearch`)
    over the plausible speeds, then order tracking (:mod:`dsp.orders`). ``window_hz``: the prior's
    speed window (a nominal speed and its tolerance, or an operating range); ``spectrum``: the
    record's rfft where the caller has it (the analysis makes it anyway; its DC bin may be zeroed)."""
    kin = Kinematics(kinematics) if isinstance(kinematics, int) else kinematics
    if not isinstance(kin.teeth, int) or kin.teeth < 1:
        raise MissingSpeedReference("finding the speed from the vibration needs the tooth count: give --teeth, "
                                    "--preset or --gear-file, or a speed (--shaft-rpm) or a tacho")
    # the search's and the short-time spectra are single precision: one single-precision copy of the
    # record serves both windowings (each would read the double-precision record twice over)
    single = np.asarray(x, dtype=np.float32)
    search = search_speed(single, fs_hz, kin, window_hz=window_hz)
    duration = x.size / fs_hz
    warnings: list[str] = []
    lines = sorted(((lvl, o) for o, lvl in search.line_levels.items() if lvl >= TRACK_LINE_DB), reverse=True)
    t_s, f_s = short_time_speed(single, fs_hz, search.speed_at, [o for _, o in lines[:TRACK_LINES]])
    if t_s.size >= 4:
        knot_t, knot_rev = angle_from_speeds(t_s, f_s, duration, fs_hz)
    else:
        knot_t = np.linspace(0.0, duration, 65)
        knot_rev = search.shaft_hz * duration / search.ramp * math.exp(-search.ramp / 2) * \
            (np.exp(search.ramp * knot_t / duration) - 1) if abs(search.ramp) > 1e-9 else search.shaft_hz * knot_t
    if lines:
        try:
            knot_t, knot_rev = track_phase(x, fs_hz, knot_t, knot_rev, lines[0][1], spectrum=spectrum)
        except MissingSpeedReference:
            warnings.append(f"the order-{lines[0][1]:g} line could not be tracked: the angle follows the "
                            "short-time speed only")
    else:
        warnings.append("no line of the gear mesh stands 10 dB over the floor: the speed is the best comb's, "
                        "not tracked within the record")
    shaft = float((knot_rev[-1] - knot_rev[0]) / (knot_t[-1] - knot_t[0]))
    return SpeedProfile("vibration", knot_t, knot_rev, shaft, _variation(knot_t, knot_rev), tuple(warnings),
                        confidence=search.confidence,
                        alternatives=tuple((c.shaft_hz, c.score) for c in search.alternatives),
                        search=search)


def speed_constant(shaft_hz: float, duration_s: float, source: SpeedSource = "nominal") -> SpeedProfile:
    """A constant speed over the record (a given speed, with nothing to refine it by)."""
    if not (math.isfinite(shaft_hz) and shaft_hz > 0):
        raise InvalidRecording(f"shaft speed {shaft_hz!r} Hz must be > 0")
    t = np.array([0.0, duration_s])
    return SpeedProfile(source, t, t * shaft_hz, float(shaft_hz), 0.0, confidence=0.0)


#: A shaft ``teeth`` times as fast as the found one, whose search score reaches this share of the
#: found speed's, explains a mesh comb as well as the found shaft does: its harmonics are the comb's
#: lines. Gear records of the twin (the paper's presets but for the 13-tooth pinion, 10-20 dB) and
#: the shared SpectraQuest files never list such a shaft; one line's harmonic series read as a
#: 17- to 31-tooth comb gives it 0.35-0.71 (benchmarks/bench_one_line_comb.py, tests/dsp/test_one_line_comb.py).
FASTER_SHAFT_SHARE = 0.3


@dataclass(frozen=True, slots=True)
class CombReading:
    """One reading of a line comb: a shaft speed (Hz), its search score, and what it says."""

    shaft_hz: float
    score: float
    reading: str


def faster_shaft_readings(speed: SpeedProfile, teeth: int) -> tuple[CombReading, ...]:
    """The readings of a mesh comb found at a vibration-derived speed the record does not support:
    the found shaft f, and a shaft at ``teeth`` x f that scores :data:`FASTER_SHAFT_SHARE` of f's
    or more. The z-tooth comb of a shaft at f is the harmonic series of one line at z f, the 1x of
    a shaft z times as fast (a motor, a fan, a coupling); the record ties the comb to the slower
    shaft and its gear only through that shaft's own lines (its orders, the mesh's sidebands, the
    train's other meshes), which the search's scores weigh: where the faster shaft scores near the
    slower one, they are missing, and the search's confidence is no proof, since a comb of one
    line's harmonics fills every member of the slower shaft's comb. Faster shaft first; empty when
    the speed stands (a tacho, given pulses, no such faster shaft)."""
    search = speed.search
    if speed.source != "vibration" or search is None or teeth < 2 or not search.score > 0:
        return ()
    f = search.shaft_hz
    faster = [c for c in search.alternatives
              if abs(math.log(c.shaft_hz / (teeth * f))) <= SAME_SPEED and c.score >= FASTER_SHAFT_SHARE * search.score]
    if not faster:
        return ()
    fast = max(faster, key=lambda c: c.score)
    return (CombReading(fast.shaft_hz, fast.score,
                        f"a shaft at {fast.shaft_hz:.4g} Hz ({fast.shaft_hz * 60:.1f} rpm) whose harmonics are the "
                        f"comb's lines (its 1x the comb's first line), and no mesh of {teeth} teeth"),
            CombReading(f, search.score, f"the mesh of the {teeth}-tooth gear on a shaft at {f:.4g} Hz "
                                         f"({f * 60:.1f} rpm), speed confidence {speed.confidence:.2f}"))
