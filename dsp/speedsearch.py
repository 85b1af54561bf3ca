"""Shaft speed from the vibration as a joint hypothesis (no tacho).

A candidate reference-shaft speed f predicts lines at known orders: the shaft line and its
harmonics (1..10), the mesh comb k x teeth (k = 1..64, below 45 % of fs) and, when the gearbox is
known, the other shafts and meshes of the train at their kinematic orders. Each candidate is scored
by how well the spectrum fills its predicted lines, in a way that makes sub-harmonics (f/2, f/3)
and multiples (2f, 3f) lose, the trap of pitch detection (harmonic sum vs product, the
sub-harmonic-to-harmonic ratio of Sun 2002):

* the spectrum is whitened (divided by a running-median floor) and turned into a line strength
  s in [0, 1] (0 at 6 dB over the floor, 1 at 20 dB and above): a few very strong lines (mains,
  shaft harmonics) weigh no more than a full comb of ordinary ones;
* mains lines (50 and 60 Hz and their harmonics, found within +-0.5 % of nominal) are masked: a
  masked point is unknown, neither filled nor empty;
* per group of lines with orders b x k (k = 1..K): fill F = mean s; the weakest residue class of k
  (k odd, k even, k mod 3 = 0, 1, 2) must be filled too (a comb at f/2 leaves its odd members
  empty); and the points between the members ((k - 1/2) b, (k - 1/3) b, (k - 2/3) b) must be
  empty (a comb at 2f or 3f has the true comb's other members there). The group's evidence is
  E = (F + F_weakest class) / 2 - F_between; the score is the weighted sum of the groups' E.

Ramps: the record is cut into segments, each scored on its own, and the segments' scores are
summed along speed ramps (log speed linear in time, up to +-10 % over the record): the best ramp
gives a coarse speed trajectory that the order tracking (:mod:`dsp.orders`) refines.

Candidates are laid on a logarithmic grid (relative step ``LOG_STEP``) so that every predicted
line is a fixed shift of the candidate index: a score over ~10^5 candidates costs a few hundred
array additions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dsp.errors import MissingSpeedReference

#: Relative step of the candidate grid (and of the log-frequency grid of the spectrum).
LOG_STEP = 2e-4
#: Shaft harmonics scored for each shaft; mesh harmonics at most.
SHAFT_HARMONICS = 10
MESH_HARMONICS = 64
#: Lines are scored up to this fraction of fs (anti-alias filters roll off above).
BAND_FRACTION = 0.45
#: Line strength: 0 at LINE_DB_LO over the floor, 1 at LINE_DB_HI and above.
LINE_DB_LO, LINE_DB_HI = 6.0, 20.0
#: Mains: nominal frequencies, the search window around each harmonic's nominal frequency for the
#: fundamental estimate, and the level a line must reach to be treated as mains.
MAINS_HZ = (50.0, 60.0)
MAINS_WINDOW = 0.005
MAINS_LINE_DB = 10.0
#: Group weights: the mesh comb carries the decision, the shafts and the other meshes confirm.
WEIGHT_MESH, WEIGHT_SHAFT, WEIGHT_OTHERS = 1.0, 0.5, 0.5
#: Speed ramps searched: log(end speed / start speed) within +-RAMP_MAX.
RAMP_MAX = 0.10
#: Two candidates closer than this (relative) are the same speed.
SAME_SPEED = 0.01


@dataclass(frozen=True, slots=True)
class Kinematics:
    """What the gearbox predicts, in orders of the reference shaft: ``teeth`` of its gear (the mesh
    sits at that order), ``shaft_orders`` of the other shafts, ``mesh_orders`` of the other meshes."""

    teeth: int
    shaft_orders: tuple[float, ...] = ()
    mesh_orders: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class Candidate:
    shaft_hz: float
    score: float


@dataclass(frozen=True, slots=True)
class SpeedSearch:
    """The search's answer: the best candidate (speed at the record's middle), its ramp
    (log(end / start speed)), the segment grid it was scored on, the alternatives (the best
    non-equivalent candidates and the explicit relatives f/3, f/2, 2f, 3f), a confidence in [0, 1]
    and the mask of mains lines (frequencies in Hz, for the tracker to avoid)."""

    shaft_hz: float
    ramp: float
    score: float
    confidence: float
    alternatives: tuple[Candidate, ...]
    background: float
    significance: float
    mains_hz: tuple[float, ...]
    line_levels: dict[float, float]
    window_hz: tuple[float, float] | None
    in_window: bool
    duration_s: float

    def speed_at(self, t_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """The coarse speed trajectory, Hz: log speed linear in time through the middle."""
        return self.shaft_hz * np.exp(self.ramp * (np.asarray(t_s) / self.duration_s - 0.5))


def _floor(amp: NDArray[np.float64], block: int = 256) -> NDArray[np.float64]:
    """A local noise floor: the median of blocks of ``block`` bins, interpolated between blocks."""
    n = amp.size // block
    if n < 2:
        return np.full_like(amp, float(np.median(amp)) or 1e-300)
    med = np.median(amp[: n * block].reshape(n, block), axis=1)
    centres = (np.arange(n) + 0.5) * block
    return np.maximum(np.interp(np.arange(amp.size), centres, med), 1e-300)


def _segment_spectra(x: NDArray[np.float64], fs_hz: float) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """Hann amplitude spectra of ~2.5 s windows (a power of two, at most half the record), 50 %
    overlap, grouped into at most 6 segments (power averaged within a segment): (segments x bins,
    bin width, segment centre times)."""
    n = x.size
    nfft = 1 << int(math.floor(math.log2(max(64, min(n // 2, 2.56 * fs_hz)))))
    hop = nfft // 2
    starts = np.arange(0, n - nfft + 1, hop)
    win = np.hanning(nfft)
    groups = np.array_split(starts, min(6, starts.size))
    spectra, times = [], []
    for g in groups:
        p = np.zeros(nfft // 2 + 1)
        for s in g:
            seg = x[s:s + nfft]
            p += np.abs(np.fft.rfft((seg - seg.mean()) * win)) ** 2
        spectra.append(np.sqrt(p / g.size))
        times.append((g[0] + g[-1] + nfft) / 2 / fs_hz)
    return np.array(spectra), fs_hz / nfft, np.array(times)


def _db(amp: NDArray[np.float64]) -> NDArray[np.float64]:
    return 20 * np.log10(np.maximum(amp, 1e-300) / _floor(amp))


def _mains(mean_db: NDArray[np.float64], df: float, fs_hz: float) -> tuple[NDArray[np.bool_], list[float]]:
    """Bins of mains lines: for 50 and 60 Hz, the fundamental estimated from the strongest of its
    first four harmonics found within +-0.5 % of nominal at >= 10 dB; then every harmonic's line
    (bins >= 6 dB within 2 bins + 0.1 % of it: the grid frequency wanders) is masked."""
    mask = np.zeros(mean_db.size, dtype=bool)
    found: list[float] = []
    for base in MAINS_HZ:
        best = None
        for n in range(1, 5):
            lo, hi = int(n * base * (1 - MAINS_WINDOW) / df), int(math.ceil(n * base * (1 + MAINS_WINDOW) / df))
            if hi + 1 >= mean_db.size or lo < 2:
                break
            i = lo + int(np.argmax(mean_db[lo:hi + 1]))
            if mean_db[i] >= MAINS_LINE_DB and (best is None or mean_db[i] > best[0]):
                a, b, c = mean_db[i - 1], mean_db[i], mean_db[i + 1]
                shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) < 0 else 0.0
                best = (float(mean_db[i]), (i + shift) * df / n)
        if best is None:
            continue
        fm = best[1]
        found.append(fm)
        for n in range(1, int(0.5 * fs_hz / fm) + 1):
            tol = 2 * df + n * fm * 1e-3
            lo, hi = max(int((n * fm - tol) / df), 0), min(int(math.ceil((n * fm + tol) / df)), mean_db.size - 1)
            sl = slice(lo, hi + 1)
            mask[sl] |= mean_db[sl] >= LINE_DB_LO
    return mask, found


@dataclass(frozen=True, slots=True)
class _Group:
    """Lines ``base x k`` (k = 1..harmonics) and their weight in the score."""

    base: float
    harmonics: int
    weight: float


def _groups(kin: Kinematics | None) -> list[_Group]:
    groups = [_Group(1.0, SHAFT_HARMONICS, WEIGHT_SHAFT)]
    if kin is not None:
        groups.append(_Group(float(kin.teeth), MESH_HARMONICS, WEIGHT_MESH))
        others = [(o, SHAFT_HARMONICS) for o in kin.shaft_orders] + \
                 [(o, max(1, min(MESH_HARMONICS, int(MESH_HARMONICS * kin.teeth / o)))) for o in kin.mesh_orders]
        for o, h in others:
            groups.append(_Group(float(o), h, WEIGHT_OTHERS / len(others)))
    return groups


class _Grid:
    """Line strengths of one segment on a log-frequency grid from ``f0``, step ``LOG_STEP``: each
    cell holds the strongest bin it covers (and the bin above its lower edge), masked cells NaN."""

    def __init__(self, strength: NDArray[np.float64], mask: NDArray[np.bool_], df: float, f0: float, f1: float):
        cells = int(math.floor(math.log(f1 / f0) / LOG_STEP)) + 1
        edges = f0 * np.exp((np.arange(cells + 1) - 0.5) * LOG_STEP)
        s = np.where(mask, np.nan, strength)
        s2 = np.fmax(s, np.concatenate([s[1:], s[-1:]]))  # the bracketing pair of a point between bins
        start = np.clip((edges[:-1] / df).astype(np.int64), 0, s.size - 1)
        # a cell narrower than a bin holds its bin pair; a wider one the maximum over its bins
        # (fmax.reduceat would ignore NaN; a masked bin inside a wide cell only hides that bin)
        self.values = np.fmax.reduceat(s2, start)
        self.values[start >= s.size - 1] = np.nan
        self.f0 = f0
        # the chance level and spread of the strength at a random frequency (bins, not log cells:
        # the predicted lines of a comb are evenly spread in frequency): the null of every group
        band = s[int(f0 / df):int(f1 / df) + 1]
        self.chance = float(np.nanmean(band))
        self.spread = max(float(np.nanstd(band)), 1e-3)


def _fill(values: NDArray[np.float64], f0: float, orders: NDArray[np.float64], u0: float,
          count: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sum of the line strengths at ``orders`` x each candidate, and how many were not masked."""
    acc, n = np.zeros(count), np.zeros(count)
    for o in orders:
        d = int(round((u0 + math.log(o) - math.log(f0)) / LOG_STEP))
        lo, hi = max(0, -d), min(count, values.size - d)
        if hi <= lo:
            continue
        v = values[lo + d:hi + d]
        ok = ~np.isnan(v)
        acc[lo:hi] += np.where(ok, v, 0.0)
        n[lo:hi] += ok
    return acc, n


def _mean(acc: NDArray[np.float64], n: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.where(n > 0, acc / np.maximum(n, 1), 0.0)


def _group_evidence(grid: _Grid, g: _Group, u0: float, count: int) -> NDArray[np.float64]:
    """sqrt(n) ((F + F_weakest class) / 2 - max(F_between, chance)) of one group of n points
    (module docstring), in units of the segment's line-strength spread."""
    k = np.arange(1, g.harmonics + 1)
    moduli = (2, 3) if g.harmonics >= 3 else (2,) if g.harmonics == 2 else ()
    classes = [(m, r) for m in moduli for r in range(m)]
    sums = {c: _fill(grid.values, grid.f0, g.base * k[k % c[0] == c[1]], u0, count) for c in classes}
    if 2 in moduli:
        acc, n = sums[(2, 0)][0] + sums[(2, 1)][0], sums[(2, 0)][1] + sums[(2, 1)][1]
    else:
        acc, n = _fill(grid.values, grid.f0, g.base * k, u0, count)
    f_all = _mean(acc, n)
    weakest = f_all.copy()
    for a, m in sums.values():
        weakest = np.where(m > 0, np.minimum(weakest, _mean(a, m)), weakest)
    between = np.zeros(count)
    for fracs in ((0.5,), (1 / 3, 2 / 3)):
        a, m = np.zeros(count), np.zeros(count)
        for fr in fracs:
            aa, mm = _fill(grid.values, grid.f0, g.base * (k - fr), u0, count)
            a += aa
            m += mm
        between = np.maximum(between, _mean(a, m))
    null = np.maximum(between, grid.chance)
    return np.sqrt(n) * (np.where(n > 0, 0.5 * (f_all + weakest), 0.0) - null) / grid.spread


def _scores(grids: list[_Grid], groups: list[_Group], u0: float, count: int) -> NDArray[np.float64]:
    """Per segment, the score of candidates f = exp(u0 + j LOG_STEP), j < count: (segments x count)."""
    return np.array([sum(g.weight * _group_evidence(grid, g, u0, count) for g in groups) for grid in grids])


def search_speed(x: NDArray[np.float64], fs_hz: float, kin: Kinematics | None, *,
                 window_hz: tuple[float, float] | None = None) -> SpeedSearch:
    """The best joint hypothesis over the plausible speeds (module docstring). ``window_hz``: the
    prior's speed window; the best candidate inside it is taken unless one outside scores at least
    twice as high (then ``in_window`` is False: the machine runs off its prior)."""
    duration = x.size / fs_hz
    spectra, df, times = _segment_spectra(x, fs_hz)
    dbs = np.array([_db(a) for a in spectra])
    mean_db = _db(np.sqrt(np.mean(spectra**2, axis=0)))
    mask, mains = _mains(mean_db, df, fs_hz)
    f_line_lo, f_line_hi = 4 * df, BAND_FRACTION * fs_hz
    if kin is not None:
        f_lo = max(3.0 / duration, f_line_lo / kin.teeth)
        f_hi = f_line_hi / (2 * kin.teeth)  # at least two mesh harmonics in the band
    else:
        f_lo, f_hi = max(3.0 / duration, f_line_lo), f_line_hi / 2
    if window_hz is not None:
        # the prior's window is always searched, even where the plausible range would stop
        f_lo, f_hi = min(f_lo, window_hz[0] * 0.5), max(f_hi, min(window_hz[1] * 1.5, f_line_hi))
    if not f_hi > f_lo:
        raise MissingSpeedReference(f"no shaft speed between {f_lo:.4g} and {f_hi:.4g} Hz fits this record's "
                                    "bandwidth and length")
    strength = np.clip((dbs - LINE_DB_LO) / (LINE_DB_HI - LINE_DB_LO), 0.0, 1.0)
    grids = [_Grid(s, mask, df, f_line_lo, f_line_hi) for s in strength]
    u0 = math.log(f_lo)
    count = int(math.log(f_hi / f_lo) / LOG_STEP) + 1
    per_segment = _scores(grids, _groups(kin), u0, count)
    total, ramp_of = _along_ramps(per_segment, times / duration - 0.5)
    u = u0 + np.arange(count) * LOG_STEP
    speeds = np.exp(u)
    valid = np.isfinite(total)
    best = int(np.nanargmax(np.where(valid, total, -np.inf)))
    in_window = True
    if window_hz is not None:
        inside = (speeds >= window_hz[0]) & (speeds <= window_hz[1])
        if inside.any():
            bi = int(np.flatnonzero(inside)[np.argmax(total[inside])])
            in_window = not total[best] > 2.0 * max(total[bi], 0.0) or inside[best]
            if in_window:
                best = bi
        else:
            in_window = False
    f_best = float(speeds[best])
    alternatives = _alternatives(speeds, total, best, float(ramp_of[best]))
    background = float(np.median(total))
    spread = float(1.4826 * np.median(np.abs(total - background))) or 1e-9
    significance = (float(total[best]) - background) / spread
    rival = max((c.score for c in alternatives), default=0.0)
    margin = 1.0 - max(rival, 0.0) / total[best] if total[best] > 0 else 0.0
    confidence = float(np.clip(margin, 0.0, 1.0) * np.clip((significance - 5.0) / 10.0, 0.0, 1.0))
    search = SpeedSearch(f_best, float(ramp_of[best]), float(total[best]), confidence, alternatives, background,
                         significance, tuple(mains), {}, window_hz, in_window, duration)
    levels = _line_levels(dbs, mask, df, times, search, kin)
    return SpeedSearch(f_best, search.ramp, search.score, confidence, alternatives, background, significance,
                       tuple(mains), levels, window_hz, in_window, duration)


def _along_ramps(per_segment: NDArray[np.float64], tau: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The segments' scores summed along log-speed ramps (shifts of tau x ramp / LOG_STEP cells);
    per candidate the best ramp's mean score and that ramp."""
    count = per_segment.shape[1]
    if per_segment.shape[0] < 2:
        return per_segment[0], np.zeros(count)
    step = 4 * LOG_STEP  # a segment at most one cell off the exact ramp
    ramps = np.arange(-RAMP_MAX, RAMP_MAX + step / 2, step)
    best = np.full(count, -np.inf)
    best_ramp = np.zeros(count)
    for r in ramps:
        acc = np.zeros(count)
        n = np.zeros(count)
        for seg, t in zip(per_segment, tau):
            d = int(round(r * t / LOG_STEP))
            lo, hi = max(0, -d), min(count, count - d)
            acc[lo:hi] += seg[lo + d:hi + d]
            n[lo:hi] += 1
        mean = np.where(n == per_segment.shape[0], acc / np.maximum(n, 1), -np.inf)
        # a tie keeps the smaller |ramp|
        better = (mean > best + 1e-12) | ((mean >= best - 1e-12) & (abs(r) < np.abs(best_ramp)) & np.isfinite(mean))
        best = np.where(better, mean, best)
        best_ramp = np.where(better, r, best_ramp)
    return np.where(np.isfinite(best), best, np.nan), best_ramp


def _alternatives(speeds: NDArray[np.float64], total: NDArray[np.float64], best: int, ramp: float,
                  n: int = 4) -> tuple[Candidate, ...]:
    """The best local maxima not within SAME_SPEED (plus half the ramp: the speeds the machine
    passes through) of the chosen speed, and the relatives f/3, f/2, 2f, 3f (the best candidate
    within SAME_SPEED / 2 of each), best first."""
    f = speeds[best]
    same = SAME_SPEED + abs(ramp) / 2
    score = np.where(np.isfinite(total), total, -np.inf)
    out: dict[float, float] = {}
    for ratio in (1 / 3, 0.5, 2.0, 3.0):
        near = np.flatnonzero(np.abs(np.log(speeds / (f * ratio))) <= SAME_SPEED / 2)
        if near.size:
            i = near[np.argmax(score[near])]
            out[float(speeds[i])] = float(score[i])
    peaks = np.flatnonzero((score[1:-1] >= score[:-2]) & (score[1:-1] >= score[2:])) + 1
    peaks = peaks[np.abs(np.log(speeds[peaks] / f)) > same]
    chosen: list[int] = []
    for i in peaks[np.argsort(score[peaks])[::-1]]:
        if all(abs(math.log(speeds[i] / speeds[j])) > same for j in chosen):
            chosen.append(int(i))
        if len(chosen) == n:
            break
    for i in chosen:
        out[float(speeds[i])] = float(score[i])
    return tuple(Candidate(k, v) for k, v in sorted(out.items(), key=lambda kv: -kv[1]) if math.isfinite(v))


def _line_levels(dbs: NDArray[np.float64], mask: NDArray[np.bool_], df: float, times: NDArray[np.float64],
                 search: SpeedSearch, kin: Kinematics | None) -> dict[float, float]:
    """Mean level (dB over the floor, along the speed trajectory) of each line the tracker may
    follow: the mesh harmonics, or the shaft harmonics without a tooth count. Lines whose tracking
    band (+-0.5 shaft orders along the trajectory) touches a mains line are left out."""
    speeds = search.speed_at(times)
    fmax = BAND_FRACTION * df * (dbs.shape[1] - 1) / 0.5
    orders = [kin.teeth * k for k in range(1, MESH_HARMONICS + 1)] if kin is not None else list(range(1, SHAFT_HARMONICS + 1))
    out: dict[float, float] = {}
    for o in orders:
        if (o + 0.5) * speeds.max() > min(fmax, BAND_FRACTION * 2 * df * (dbs.shape[1] - 1)):
            break
        level, clean = [], True
        for seg, f in zip(dbs, speeds):
            lo, hi = int((o - 0.5) * f / df), int(math.ceil((o + 0.5) * f / df))
            if mask[lo:hi + 1].any():
                clean = False
                break
            i = int(round(o * f / df))
            level.append(float(seg[max(i - 1, 0):i + 2].max()))
        if clean:
            out[float(o)] = float(np.mean(level))
    return out
