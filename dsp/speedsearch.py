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
array additions. The ramps are walked coarse to fine (``RAMP_STRIDE``): every 8th candidate gives
the score's background and a ceiling of its stretch; then every candidate is walked where the
decision lies (the best peaks, their relatives, a prior's window, every stretch whose ceiling
reaches the best rival), so that the best candidate and its rival are those of the full walk. A
stretch's ceiling is itself walked only where a bound of it (each segment's best over the shifts
its ramps reach) gets to the rival's level. Scores and walks are single precision: a line
strength is known to a few per cent, far above the 1e-7 rounding, and half the bytes are moved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from dsp.errors import MissingSpeedReference
from dsp.linespectra import LINE_DB_HI, LINE_DB_LO, level_db, mains_lines, segment_spectra
from dsp.rampwalk import RAMP_STRIDE, SHAFT, TOTAL, Ramps, stride_maxima

#: Relative step of the candidate grid (and of the log-frequency grid of the spectrum).
LOG_STEP = 2e-4
#: Shaft harmonics scored for each shaft; mesh harmonics at most.
SHAFT_HARMONICS = 10
MESH_HARMONICS = 64
#: Lines are scored up to this fraction of fs (anti-alias filters roll off above).
BAND_FRACTION = 0.45
#: Group weights: the mesh comb carries the decision, the shafts and the other meshes confirm.
WEIGHT_MESH, WEIGHT_SHAFT, WEIGHT_OTHERS = 1.0, 0.5, 0.5
#: Shaft sidebands of the mesh comb scored (+-1..SIDEBANDS orders) and their weight.
SIDEBANDS = 3
#: A sideband counts only SIDEBAND_MIN_REL or more (relative) away from its mesh line.
SIDEBAND_MIN_REL = 0.005
WEIGHT_SIDEBANDS = 0.5
#: Shaft-line evidence (in line-strength spreads) a multiple must carry to outrank a candidate.
SHAFT_EVIDENT = 8.0
#: The slowest candidate turns this often in the record (the average needs at least 3 whole
#: revolutions after the tracker's trimmed ends).
MIN_REVOLUTIONS = 5.0
#: A candidate's score must stand this many robust deviations over the median score to be
#: credible at all (confidence 0 there, 1 at twice this).
SIGNIFICANT = 5.0
#: A best candidate scoring this fraction above its best rival is a clear winner (confidence 1
#: where it is also significant); a tie gives 0.
CLEAR_MARGIN = 0.6
#: A speed outside the prior's window is taken only at this confidence or above.
LEAVE_PRIOR_CONFIDENCE = 0.5
#: Two candidates closer than this (relative) are the same speed.
SAME_SPEED = 0.01
#: The ramps are walked first for every RAMP_STRIDE-th candidate (:mod:`dsp.rampwalk`: the score's
#: background, and a ceiling of each stride's stretch), then for every candidate within
#: REFINE_HALF of the chosen one and of the alternatives it names (a peak of the score is a plateau
#: some ten candidates wide once the segments' ramps have blurred it), and of every stretch whose
#: ceiling reaches its best rival or ALTERNATIVE_SHARE of its score.
REFINE_HALF = 12
#: Alternatives scoring this share of the best or more are exactly those of the full walk.
ALTERNATIVE_SHARE = 0.25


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
    """Line strengths of the segments (rows) on a log-frequency grid from ``f0``, step ``LOG_STEP``:
    each cell holds the strongest bin it covers (and the bin above its lower edge), masked cells
    NaN. The mains mask is the record's, so the cells that count (``present``) are the same in
    every segment: the counts of :func:`_fill` are summed once for all segments, as one more row
    beside the segments' (``rows``: segments x cells, then the 0/1 row of the cells that count)."""

    def __init__(self, strength: NDArray[np.float64], mask: NDArray[np.bool_], df: float, f0: float, f1: float):
        cells = int(math.floor(math.log(f1 / f0) / LOG_STEP)) + 1
        edges = f0 * np.exp((np.arange(cells + 1) - 0.5) * LOG_STEP)
        s = np.where(mask, np.nan, strength)
        s2 = np.fmax(s, np.concatenate([s[:, 1:], s[:, -1:]], axis=1))  # the bracketing pair of a point between bins
        start = np.clip((edges[:-1] / df).astype(np.int64), 0, s.shape[1] - 1)
        # a cell narrower than a bin holds its bin pair; a wider one the maximum over its bins, up to
        # the next cell's first (fmax ignores NaN: a masked bin inside a wide cell only hides that
        # bin), the last one up to the spectrum's end (as fmax.reduceat takes them). Most cells are
        # narrower than a bin (below df / LOG_STEP, some 2 kHz with 2.56 s windows): one gather
        # serves them, and the few wide ones take their further bins a column at a time
        values = np.take(s2, start, axis=1)
        stop = np.append(start[1:], s2.shape[1])
        values[:, -1] = np.fmax.reduce(s2[:, start[-1]:], axis=1)
        width = stop[:-1] - start[:-1]
        wide = np.flatnonzero(width > 1)
        for k in range(1, int(width.max(initial=1))):
            wide = wide[width[wide] > k]
            values[:, wide] = np.fmax(values[:, wide], np.take(s2, start[wide] + k, axis=1))
        values[:, start >= s.shape[1] - 1] = np.nan
        # a masked cell adds nothing and is not counted
        present = ~np.isnan(values[0])
        # below the segments' strengths, 1 where a cell counts, in the sums' precision: a line's
        # strengths and its count are added by one slice (a count is exact in single precision)
        self.rows = np.vstack([np.where(present, values, 0.0), present[None, :]]).astype(np.float32)
        self.segments = values.shape[0]
        self.f0, self.df = f0, df
        # the chance level and spread of the strength at a random frequency (bins, not log cells:
        # the predicted lines of a comb are evenly spread in frequency): the null of every group
        band = s[:, int(f0 / df):int(f1 / df) + 1]
        self.chance = np.nanmean(band, axis=1)[:, None].astype(np.float32)
        self.spread = np.maximum(np.nanstd(band, axis=1), 1e-3)[:, None].astype(np.float32)


def _fill(grid: _Grid, orders: NDArray[np.float64], u0: float,
          count: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per segment, the sum of the line strengths at ``orders`` x each candidate (segments x
    count), and how many of them were not masked (count); single precision (counts stay exact)."""
    summed = np.zeros((grid.rows.shape[0], count), dtype=np.float32)
    cells = grid.rows.shape[1]
    for o in orders:
        d = int(round((u0 + math.log(o) - math.log(grid.f0)) / LOG_STEP))
        lo, hi = max(0, -d), min(count, cells - d)
        if hi <= lo:
            continue
        summed[:, lo:hi] += grid.rows[:, lo + d:hi + d]
    return summed[:-1], summed[-1]


def _mean(acc: NDArray[np.float32], n: NDArray[np.float32]) -> NDArray[np.float32]:
    """The mean strength of the counted points (0 where none counts: a masked point adds nothing,
    so the sum is 0 there too), in place of the sums ``acc`` (each sum is taken once)."""
    acc *= 1 / np.maximum(n, 1)
    return acc


def _summed(parts: list[tuple[NDArray[np.float32], NDArray[np.float32]]]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The sums (and counts) of a few :func:`_fill` results, added in their order into one new
    pair of arrays (not a new array per term)."""
    (acc, n), rest = parts[0], parts[1:]
    acc, n = np.add(acc, rest[0][0]), np.add(n, rest[0][1])
    for a, m in rest[1:]:
        acc += a
        n += m
    return acc, n


def _group_evidence(grid: _Grid, g: _Group, u0: float, count: int) -> NDArray[np.float32]:
    """sqrt(n) ((F + F_weakest class) / 2 - max(F_between, chance)) of one group of n points
    (module docstring), in units of each segment's line-strength spread: segments x count. (Where
    no point counts, n = 0, F = 0 and so is the evidence.)"""
    k = np.arange(1, g.harmonics + 1)
    moduli = (2, 3) if g.harmonics >= 3 else (2,) if g.harmonics == 2 else ()
    classes = [(m, r) for m in moduli for r in range(m)]
    if moduli == (2, 3):
        # the classes mod 2 and mod 3 joined from those mod 6: every line is added once, not twice
        six = [_fill(grid, g.base * k[k % 6 == r], u0, count) for r in range(6)]
        members = {(2, 0): (0, 2, 4), (2, 1): (1, 3, 5), (3, 0): (0, 3), (3, 1): (1, 4), (3, 2): (2, 5)}
        sums = {c: _summed([six[r] for r in rs]) for c, rs in members.items()}
    else:
        sums = {c: _fill(grid, g.base * k[k % c[0] == c[1]], u0, count) for c in classes}
    if 2 in moduli:
        acc, n = sums[(2, 0)][0] + sums[(2, 1)][0], sums[(2, 0)][1] + sums[(2, 1)][1]
    else:
        acc, n = _fill(grid, g.base * k, u0, count)
    f_all = _mean(acc, n)
    weakest = f_all.copy()
    for a, m in sums.values():
        np.minimum(weakest, _mean(a, m), out=weakest, where=(m > 0)[None, :])
    between = _mean(*_fill(grid, g.base * (k - 0.5), u0, count))
    np.maximum(between, _mean(*_fill(grid, np.concatenate([g.base * (k - 1 / 3), g.base * (k - 2 / 3)]), u0, count)),
               out=between)
    if g.base >= 8 and float(g.base).is_integer():
        # with an even tooth count the midpoints are integer shaft orders, where a rich spectrum has
        # lines anyway: only their excess over other off-comb integer orders (a quarter of the
        # mesh spacing away) says that the comb is a multiple of the true one
        q = round(g.base / 4)
        off = _mean(*_fill(grid, np.concatenate([g.base * k + q, g.base * k - q]), u0, count))
        between -= np.maximum(off, grid.chance, out=off)
        between += grid.chance
    evidence = f_all
    evidence += weakest
    evidence *= 0.5
    evidence -= np.maximum(between, grid.chance, out=between)
    evidence *= np.sqrt(n)
    evidence /= grid.spread
    return evidence


def _sideband_evidence(grid: _Grid, teeth: int, u0: float, count: int) -> NDArray[np.float32]:
    """sqrt(n) (F - chance) of the shaft sidebands k x teeth +- j (j = 1..3) of the mesh comb: a
    mesh modulated by its shaft. A sideband closer than 3 bins to its mesh line is not resolved
    and does not count (the skirt of a strong line is not a sideband)."""
    k = np.arange(1, MESH_HARMONICS + 1)
    speeds = np.exp(u0 + np.arange(count) * LOG_STEP)
    acc, n = np.zeros((grid.segments, count), dtype=np.float32), np.zeros(count, dtype=np.float32)
    for j in range(1, SIDEBANDS + 1):
        # only the sidebands clear of their line's own spread: a line smeared by slow speed wander
        # (0.2 % is common) fills the bins beside it, which says nothing of a modulation
        far = k[(k * teeth) * SIDEBAND_MIN_REL <= j]
        if not far.size:
            continue
        a, m = _fill(grid, np.concatenate([teeth * far + j, teeth * far - j]), u0, count)
        resolved = int(np.searchsorted(j * speeds, 3 * grid.df))  # the candidates from here on (speeds rise)
        acc[:, resolved:] += a[:, resolved:]
        n[resolved:] += m[resolved:]
    evidence = _mean(acc, n)
    evidence -= grid.chance
    evidence *= np.sqrt(n)
    evidence /= grid.spread
    return evidence


def _scores(grid: _Grid, kin: Kinematics | None, u0: float,
            count: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per segment, the score of candidates f = exp(u0 + j LOG_STEP), j < count, and the reference
    shaft's own share of it: two (segments x count) arrays."""
    groups = _groups(kin)
    shaft = _group_evidence(grid, groups[0], u0, count)
    shaft *= groups[0].weight
    total = shaft.copy()
    # each group's evidence weighted in place (its own array) and added in the groups' order
    for g in groups[1:]:
        evidence = _group_evidence(grid, g, u0, count)
        evidence *= g.weight
        total += evidence
    if kin is not None:
        evidence = _sideband_evidence(grid, kin.teeth, u0, count)
        evidence *= WEIGHT_SIDEBANDS
        total += evidence
    return total, shaft


def _multiple_penalty(shaft: NDArray[np.float64], stride: int, at: NDArray[np.int64],
                      own_at: Callable[[NDArray[np.int64]], NDArray[np.float64]], count: int) -> NDArray[np.float64]:
    """Per candidate ``at`` (ascending, of ``count``), how much more shaft-line evidence its best
    integer multiple m c (m >= 2) carries than its own, where that multiple's is evident: a
    candidate whose mesh comb is really the shaft-line series of a faster shaft (c = f / teeth in
    a spectrum rich in shaft harmonics) loses to it, since the shaft lines it predicts itself are
    missing. ``shaft``: the shaft evidence of every ``stride``-th candidate (shaft lines are low
    orders, wide on the log grid: the nearest of those stands for a multiple; only the evident
    ones, :data:`SHAFT_EVIDENT`, count, so the others may be -inf). ``own_at(i)``: the own shaft
    evidence of the candidates at positions ``i`` of ``at``, asked for only where a multiple is
    evident (elsewhere it is not needed: the walk of it is spared)."""
    multiple = _evident_multiple(shaft, stride, at, count)
    own = np.full(at.size, -np.inf)
    hit = np.flatnonzero(multiple >= WEIGHT_SHAFT * SHAFT_EVIDENT)
    if hit.size:
        own[hit] = own_at(hit)
    return _penalty(multiple, own)


def _penalty(multiple: NDArray[np.float64], own: NDArray[np.float64]) -> NDArray[np.float64]:
    """The excess of an evident multiple's shaft evidence over the candidate's ``own`` (0 where
    none is evident: there the own evidence need not be known)."""
    out = np.zeros(multiple.shape)
    hit = multiple >= WEIGHT_SHAFT * SHAFT_EVIDENT
    out[hit] = np.maximum(0.0, multiple[hit] - own[hit])
    return out


def _evident_multiple(shaft: NDArray[np.float64], stride: int, at: NDArray[np.int64],
                      count: int) -> NDArray[np.float64]:
    """Per candidate ``at``, the shaft evidence of its best evident integer multiple (-inf where
    none is evident); ``shaft`` as :func:`_multiple_penalty`'s."""
    shifts = np.rint(np.log(np.arange(2, max(count, 3))) / LOG_STEP).astype(np.int64)
    shifts = shifts[shifts < count]
    ext = np.append(shaft, shaft[-1])  # the nearest stride of the last candidates may lie one beyond
    best = np.full(at.size, -np.inf)
    sources = np.flatnonzero(ext >= WEIGHT_SHAFT * SHAFT_EVIDENT)  # only an evident multiple outranks
    if not sources.size:
        return best
    if at.size > 1 and at[0] == 0 and np.all(np.diff(at) == stride):
        # every stride: each multiple is a shift by whole strides, so each evident stride reaches
        # the strides one shift below it (those whose multiple is in range)
        k = -(-(count - shifts) // stride)
        j = sources[None, :] - np.floor(shifts / stride + 0.5).astype(np.int64)[:, None]
        reach = (j >= 0) & (j < np.minimum(k, at.size)[:, None])
        np.maximum.at(best, j[reach], np.broadcast_to(ext[sources], j.shape)[reach])
    elif at.size:
        pos = at[None, :] + shifts[:, None]
        near = np.minimum(np.floor(pos / stride + 0.5).astype(np.int64), ext.size - 1)
        best = np.where(pos < count, ext[near], -np.inf).max(axis=0)
    return best


def search_speed(x: NDArray[np.float64], fs_hz: float, kin: Kinematics | None, *,
                 window_hz: tuple[float, float] | None = None) -> SpeedSearch:
    """The best joint hypothesis over the plausible speeds (module docstring). ``window_hz``: the
    prior's speed window; the best candidate inside it is taken unless one outside scores at least
    twice as high (then ``in_window`` is False: the machine runs off its prior)."""
    duration = x.size / fs_hz
    spectra, df, times = segment_spectra(x, fs_hz)
    dbs = level_db(spectra)
    mean_db = level_db(np.sqrt(np.mean(spectra**2, axis=0)))
    mask, mains = mains_lines(mean_db, df, fs_hz)
    f_line_lo, f_line_hi = 4 * df, BAND_FRACTION * fs_hz
    if kin is not None:
        f_lo = max(MIN_REVOLUTIONS / duration, f_line_lo / kin.teeth)
        f_hi = f_line_hi / (2 * kin.teeth)  # at least two mesh harmonics in the band
    else:
        f_lo, f_hi = max(MIN_REVOLUTIONS / duration, f_line_lo), f_line_hi / 2
    if window_hz is not None:
        # the prior's window is always searched, even where the plausible range would stop
        f_lo, f_hi = min(f_lo, window_hz[0] * 0.5), max(f_hi, min(window_hz[1] * 1.5, f_line_hi))
    if not f_hi > f_lo:
        raise MissingSpeedReference(f"no shaft speed between {f_lo:.4g} and {f_hi:.4g} Hz fits this record's "
                                    "bandwidth and length")
    strength = np.clip((dbs - LINE_DB_LO) / (LINE_DB_HI - LINE_DB_LO), 0.0, 1.0)
    grid = _Grid(strength, mask, df, f_line_lo, f_line_hi)
    u0 = math.log(f_lo)
    count = int(math.log(f_hi / f_lo) / LOG_STEP) + 1
    per_segment = np.stack(_scores(grid, kin, u0, count))
    tau = times / duration - 0.5
    # every RAMP_STRIDE-th candidate first: the score's background; and a ceiling of the score of
    # every candidate within half a stride of it (each segment's best within that half stride,
    # walked along the same ramps), so that no peak between the strides can be missed
    ramps = Ramps(per_segment, tau, LOG_STEP)
    coarse = np.arange(0, count, RAMP_STRIDE)
    (coarse_total,), coarse_ramp = ramps.best(coarse, TOTAL)
    # the ceiling is walked only where a bound of it (each segment's best over its shifts) reaches
    # the level asked for: elsewhere it lies below that level too
    ceilings = Ramps(stride_maxima(per_segment[:1]), tau, LOG_STEP)
    ceiling_bound = ceilings.bound(coarse)[0]
    ceiling = np.full(coarse.size, -np.inf)
    ceiling_known = np.zeros(coarse.size, dtype=bool)
    # the strides' shaft evidence is walked only where it counts: where its bound makes it evident
    # (a multiple that may outrank), then where an evident multiple meets a stride's own
    coarse_shaft = np.full(coarse.size, -np.inf)

    def walk_shaft(strides: NDArray[np.int64]) -> None:
        (sh,), _ = ramps.best(coarse[strides], SHAFT)
        coarse_shaft[strides] = np.nan_to_num(sh, nan=-np.inf)

    evident = np.flatnonzero(ramps.bound(coarse)[1] >= WEIGHT_SHAFT * SHAFT_EVIDENT)
    walk_shaft(evident)
    multiple = _evident_multiple(coarse_shaft, RAMP_STRIDE, coarse, count)
    penalised = np.flatnonzero(multiple >= WEIGHT_SHAFT * SHAFT_EVIDENT)
    walk_shaft(np.setdiff1d(penalised, evident))
    coarse_total = coarse_total - _penalty(multiple, coarse_shaft)
    coarse_total = np.where(np.isfinite(coarse_total), coarse_total, -np.inf)
    finite = coarse_total[np.isfinite(coarse_total)]
    background = float(np.median(finite))
    spread = float(1.4826 * np.median(np.abs(finite - background))) or 1e-9
    # then every candidate where the decision lies: around the chosen one, its relatives and its
    # alternatives, and in every stretch that could hide a better candidate or rival
    at, total, ramp_of = coarse, coarse_total, coarse_ramp
    ratios = (1 / 3, 0.5, 2.0, 3.0) + (() if kin is None else (1 / kin.teeth, float(kin.teeth)))
    relative_cells = int(round(SAME_SPEED / 2 / LOG_STEP)) + 1

    def around(i: int, half: int) -> NDArray[np.int64]:
        return np.arange(max(i - half, 0), min(i + half + 1, count))

    def needed(i: int) -> list[NDArray[np.int64]]:
        """Candidate i's neighbourhood (the ramps blur a peak over a few strides) and its relatives'."""
        out = [around(i, REFINE_HALF)]
        for r in ratios:
            j = i + int(round(math.log(r) / LOG_STEP))
            if -relative_cells <= j < count + relative_cells:
                out.append(around(j, relative_cells))
        return out

    def refine(wanted: list[NDArray[np.int64]]) -> bool:
        """Evaluate the wanted candidates not evaluated yet; whether there were any."""
        nonlocal at, total, ramp_of
        fresh = np.zeros(count, dtype=bool)
        if wanted:
            fresh[np.concatenate(wanted)] = True
        fresh[at] = False
        new = np.flatnonzero(fresh)
        if not new.size:
            return False
        if new.size > count // 4:  # a record without a clear comb: every candidate, in long runs
            fresh[:] = True
            fresh[at] = False
            new = np.flatnonzero(fresh)
        (t,), r = ramps.best(new, TOTAL)

        def own_shaft(i: NDArray[np.int64]) -> NDArray[np.float64]:
            (sh,), _ = ramps.best(new[i], SHAFT)
            return np.nan_to_num(sh, nan=-np.inf)

        t = t - _multiple_penalty(coarse_shaft, RAMP_STRIDE, new, own_shaft, count)
        order = np.argsort(np.concatenate([at, new]), kind="stable")
        at = np.concatenate([at, new])[order]
        total = np.concatenate([total, np.where(np.isfinite(t), t, -np.inf)])[order]
        ramp_of = np.concatenate([ramp_of, r])[order]
        return True

    wanted: list[NDArray[np.int64]] = []
    u = u0 + np.arange(count) * LOG_STEP
    in_prior = (np.exp(u) >= window_hz[0]) & (np.exp(u) <= window_hz[1]) if window_hz is not None else None
    if in_prior is not None:
        wanted.append(np.flatnonzero(in_prior))  # a prior's window is where the answer usually lies: all of it
    teeth = None if kin is None else kin.teeth
    strides_done = np.zeros(coarse.size, dtype=bool)
    while True:
        refine(wanted)
        chosen = [int(np.argmax(total))]
        if in_prior is not None and in_prior[at].any():
            inside = np.flatnonzero(in_prior[at])
            chosen.append(int(inside[np.argmax(total[inside])]))
        wanted, level = [], np.inf
        for i in chosen:
            wanted += needed(int(at[i]))
            # and the peaks it would name as alternatives, at full resolution too
            alternatives = _alternatives(np.exp(u[at]), total, i, float(ramp_of[i]), teeth)
            for c in alternatives:
                wanted.append(around(int(round((math.log(c.shaft_hz) - u0) / LOG_STEP)), REFINE_HALF))
            # every stretch whose ceiling reaches the best rival (or a quarter of the best score:
            # the alternatives worth naming; a rival under 0 counts as 0) may hide a better
            # candidate or rival: all of it too
            rival = max((c.score for c in alternatives), default=-np.inf)
            best_score = float(total[i])
            level = min(level, max(min(rival, ALTERNATIVE_SHARE * best_score), min(best_score, 0.0)))
        walk = np.flatnonzero((ceiling_bound >= level) & ~ceiling_known)
        if walk.size:
            (c,), _ = ceilings.best(coarse[walk])
            ceiling[walk] = np.where(np.isfinite(c), c, -np.inf)
            ceiling_known[walk] = True
        stretches = np.flatnonzero((ceiling >= level) & ~strides_done)
        strides_done[stretches] = True
        wanted += [around(int(coarse[j]), RAMP_STRIDE // 2) for j in stretches]
        if not refine(wanted):
            break
    speeds = np.exp(u[at])

    def judged(i: int) -> tuple[tuple[Candidate, ...], float, float]:
        """The alternatives of candidate i, its significance and its confidence: the relative
        margin over the best alternative, times how far it stands out of the score's background."""
        alternatives = _alternatives(speeds, total, i, float(ramp_of[i]), teeth)
        significance = (float(total[i]) - background) / spread
        rival = max((c.score for c in alternatives), default=0.0)
        margin = 1.0 - max(rival, 0.0) / total[i] if total[i] > 0 else 0.0
        return alternatives, significance, float(np.clip(margin / CLEAR_MARGIN, 0.0, 1.0) *
                                                 np.clip((significance - SIGNIFICANT) / SIGNIFICANT, 0.0, 1.0))

    best = int(np.argmax(total))
    alternatives, significance, confidence = judged(best)
    in_window = True
    if window_hz is not None:
        inside = (speeds >= window_hz[0]) & (speeds <= window_hz[1])
        # the prior stands unless a speed outside it explains the record confidently and at least
        # twice as well as the best inside (a gearless record's best comb must not drag it away)
        inside_best = int(np.flatnonzero(inside)[np.argmax(total[inside])]) if inside.any() else None
        # (or the best inside is one of its relatives f/3, f/2, 2f, 3f, which it beat already)
        relative = inside_best is not None and any(
            abs(math.log(speeds[inside_best] / (speeds[best] * r))) <= SAME_SPEED for r in (1 / 3, 0.5, 2.0, 3.0))
        leave = not inside[best] and confidence >= LEAVE_PRIOR_CONFIDENCE and \
            (inside_best is None or relative or total[best] >= 2.0 * max(total[inside_best], 0.0))
        if not inside[best] and not leave and inside_best is not None:
            best = inside_best
            alternatives, significance, confidence = judged(best)
        in_window = bool(inside[best])
    search = SpeedSearch(float(speeds[best]), float(ramp_of[best]), float(total[best]), confidence, alternatives,
                         background, significance, tuple(mains), {}, window_hz, in_window, duration)
    levels = _line_levels(dbs, mask, df, times, search, kin)
    return replace(search, line_levels=levels)


def _alternatives(speeds: NDArray[np.float64], total: NDArray[np.float64], best: int, ramp: float,
                  teeth: int | None = None, n: int = 4) -> tuple[Candidate, ...]:
    """The best local maxima not within SAME_SPEED (plus half the ramp: the speeds the machine
    passes through) of the chosen speed, and the relatives f/3, f/2, 2f, 3f and f/teeth, teeth f
    (a comb alone cannot tell a shaft at f from one at teeth f; the best candidate within
    SAME_SPEED / 2 of each), best first."""
    f = speeds[best]
    same = SAME_SPEED + abs(ramp) / 2
    score = np.where(np.isfinite(total), total, -np.inf)
    out: dict[float, float] = {}
    ratios = (1 / 3, 0.5, 2.0, 3.0) + (() if teeth is None else (1 / teeth, float(teeth)))
    for ratio in ratios:
        near = np.flatnonzero(np.abs(np.log(speeds / (f * ratio))) <= SAME_SPEED / 2)
        if near.size:
            i = near[np.argmax(score[near])]
            out[float(speeds[i])] = float(score[i])
    peaks = np.flatnonzero((score[1:-1] >= score[:-2]) & (score[1:-1] >= score[2:])) + 1
    peaks = peaks[(np.abs(np.log(speeds[peaks] / f)) > same) & (score[peaks] > 0)]
    chosen: list[int] = []
    for i in peaks[np.argsort(score[peaks])[::-1]]:
        # a distinct hypothesis: the score dips to half of it between it and every one taken
        # (a shoulder of the best peak is the same speed, blurred by the spectrum's resolution)
        distinct = all(abs(math.log(speeds[i] / speeds[j])) > same and
                       score[min(i, j):max(i, j) + 1].min() < 0.5 * score[i] for j in [best, *chosen])
        if distinct:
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
    orders = np.arange(1, MESH_HARMONICS + 1) * kin.teeth if kin is not None else np.arange(1, SHAFT_HARMONICS + 1)
    orders = orders[(orders + 0.5) * speeds.max() <= min(fmax, BAND_FRACTION * 2 * df * (dbs.shape[1] - 1))]
    # (order, segment): the tracking band's bins and the line's
    lo = np.floor((orders[:, None] - 0.5) * speeds[None, :] / df).astype(np.int64)
    hi = np.ceil((orders[:, None] + 0.5) * speeds[None, :] / df).astype(np.int64)
    masked = np.concatenate([[0], np.cumsum(mask)])
    touched = (masked[np.minimum(hi + 1, mask.size)] - masked[np.minimum(lo, mask.size)] > 0).any(axis=1)
    i = np.rint(orders[:, None] * speeds[None, :] / df).astype(np.int64)
    rows = np.arange(dbs.shape[0])[None, :]
    peak = np.max([dbs[rows, np.clip(i + d, 0, dbs.shape[1] - 1)] for d in (-1, 0, 1)], axis=0)
    return {float(o): float(np.mean(p)) for o, p, t in zip(orders, peak, touched) if not t}
