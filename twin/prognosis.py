"""Bayesian update of the twin's wear law from inspections and vibration records, and the prognosis
to the wear limit (docs/model.md section 4, "A twin that learns").

Unknowns: the wear-rate scale s (the true wear coefficient over the twin's; log-normal prior), a
factor f on the twin's friction coefficient (log-normal prior; it changes the shape of the wear
law, which s cannot), and an asset-level offset b (um) and gain c of every vibration depth of the
asset (calibration error plus model discrepancy; normal priors). The true maximum depth at record i
is h_i(s, f), integrated over the load history by :mod:`twin.wear_law`. An inspection j measures
its member's depth with Gaussian error of its own uncertainty; a vibration record i contributes its
single-record log-likelihood profile l_i(x) at x = (1 + c) h_i(s, f) + b. The posterior is
evaluated on a grid over (log s, log f) and, at each of its points, on a grid over (b, c) centred
where that point's (b, c) posterior lies (s and c trade off along a ridge as thin as the records
are many: a grid over (b, c) common to every s has no node on it). Exact up to the grids, no
sampling. Pure arrays in, a frozen result out (no service).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import SpecError
from twin.wear_law import WearRateTable, integrate_segments, rate_clock, row_interp

#: Records are pooled into at most this many consecutive groups (profiles summed). Group k of level
#: j holds records B_j(k) to B_j(k + 1) - 1, B_j(k) = floor(4^j k^2 GROUP_CURVE + 2^j k), at the
#: lowest level that keeps the groups within MAX_GROUPS: the groups grow along the record count
#: because wear slows (a group's depth must change little against its records' profile widths, and
#: the first hours change most: 10,000 hourly records are 47 groups of 36 to 396 h, not 40 of 256 h;
#: up to 16 records every record is its own group). B_{j+1}(k) = B_j(2k), so a new record joins the last group or opens
#: one, the groups made so far stay as they were, and a level up merges neighbouring pairs. A group's
#: summed profile is read at the mean of its records' model depths (:attr:`RecordGroups.reading`),
#: where a sum of Gaussian profiles of equal width has its maximum: only the trend within each group
#: is lost.
MAX_GROUPS = 64
GROUP_CURVE = 1.0 / 256.0
#: Points of the wear-rate scale's grid: the coarse pass over +-GRID_SIGMAS prior sigma, then the
#: fine passes over where the last one has mass.
COARSE_SCALE_POINTS = 25
SCALE_POINTS = 33
#: The bias and gain at each (s, f): LOCAL_POINTS x LOCAL_POINTS over +-LOCAL_SIGMAS in the axes of
#: the Gaussian that the groups' quadratic parts and the priors give them, widened LOCAL_WIDEN
#: times (a stored profile is not quadratic; a sum over a grid of spacing 1.2 sigma integrates a
#: Gaussian to 1e-6).
LOCAL_POINTS = 11
#: The passes before the last only find where s has mass: 7 x 7 (b, c) points (spacing 2 sigma) suffice.
COARSE_LOCAL_POINTS = 7
LOCAL_SIGMAS = 4.0
LOCAL_WIDEN = 1.5
#: A group's quadratic part is fitted to its summed profile where it is within this many nats of
#: its maximum (and at least at the maximum's node and its two neighbours).
QUADRATIC_NATS = 8.0
#: The friction factor's grid: this many points over +-FRICTION_SIGMAS prior sigma (within the
#: table's tabulated factors), fixed (the records and inspections inform it weakly).
FRICTION_POINTS = 5
FRICTION_SIGMAS = 3.0
#: Gauss-Hermite points of the future load factor's uncertainty.
LOAD_POINTS = 7
#: Each friction's fine grid of s spans its last grid's points within this many nats of their
#: maximum (and one more point each side): 20 nats leave out less than 1e-8 of the mass.
SUPPORT_NATS = 20.0
#: A friction point whose posterior maximum on the first fine grid lies this far below the best
#: one's carries less than 1e-11 of the mass: the last pass leaves it out.
DEAD_NATS = 30.0
#: The scale's coarse grid half-width in prior standard deviations.
GRID_SIGMAS = 4.5


@dataclass(frozen=True, slots=True)
class Prior:
    """s ~ LogNormal(log median, log_sigma); b ~ Normal(0, bias_sigma_um); the vibration depths'
    gain c ~ Normal(0, gain_sigma); the friction factor f ~ LogNormal(0, friction_log_sigma).

    log_sigma 0.7 (chosen wide): the asperity-load variants alone span 1.7-27 um at the same
    inputs. bias_sigma_um 1 um: chosen before the gain, when b carried the relative error too
    (calibrated synthetic estimates under twin mismatch err by a median of up to 6 %,
    bench_closed_loop.py, about 0.6 um at 10 um, plus path drift); wide for an offset alone.
    gain_sigma 0.06: the same figure read as a relative error, which it is (the error of a
    calibration, a path or a load grows with the depth). friction_log_sigma 0.2: the spread of the
    twin's friction coefficient that the friction-mismatch benchmark assumes (bench_closed_loop.py
    --mismatch, and the accuracy benchmark's machines: so these are the best case for this prior).
    """

    scale_median: float = 1.0
    scale_log_sigma: float = 0.7
    bias_sigma_um: float = 1.0
    gain_sigma: float = 0.06
    friction_log_sigma: float = 0.2

    def __post_init__(self) -> None:
        for name in ("scale_median", "scale_log_sigma", "bias_sigma_um", "gain_sigma", "friction_log_sigma"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SpecError(name, v, "must be a finite number > 0")


@dataclass(frozen=True, slots=True)
class RecordGroups:
    """The records' part of the update, which the inspections do not change (so a caller can keep
    it while only inspections change, and extend it by :func:`append_records` as records arrive:
    pooling 10,000 records costs more than the rest of the update).

    ``record_*`` (N,): hours (increasing) and the operating point from that record to the next.
    ``level``: the grouping's level j (MAX_GROUPS), M groups, the last one partial. Per group, the
    sums that appending a record or merging two groups adds exactly: ``span_hours`` (M,) of the
    intervals ending at its records (the first from 0 h); ``load_sum`` (M, D) of each of those
    intervals' rho row (the point of the record before it; the first record's for the first) times
    its hours, on the table given to :func:`group_records` (:func:`update` must be given the same
    table); ``loglik_sum`` (M, G) of its records' profiles on ``loglik_depth_um``. The update reads
    them through ``end_hours``, ``reading``, ``load_factor`` and ``loglik``.
    """

    record_hours: NDArray[np.float64]
    record_speed_rpm: NDArray[np.float64]
    record_torque_nm: NDArray[np.float64]
    loglik_depth_um: NDArray[np.float64]
    level: int
    span_hours: NDArray[np.float64]
    load_sum: NDArray[np.float64]
    loglik_sum: NDArray[np.float64]

    @property
    def starts(self) -> NDArray[np.intp]:
        """(M,) each group's first record."""
        return group_starts(self.level, self.record_hours.size)

    @property
    def end_hours(self) -> NDArray[np.float64]:
        """(M,) the last record's hours of each group."""
        return self.record_hours[np.append(self.starts[1:], self.record_hours.size)[:self.span_hours.size] - 1]

    @property
    def reading(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Where each group's profile is read, hours and weights (M, 2): the two-point Gauss rule of
        its records' hours (their mean, variance and skewness matched; the hours lie within the
        group's first and last record's), whose weighted depth is its records' mean depth for a
        depth cubic in time. From the records' hours, centred per group (raw power sums of 1e5 h
        would lose a group of two records 1 h apart to rounding)."""
        n, starts = self.record_hours.size, self.starts
        if not n:
            return np.zeros((0, 2)), np.zeros((0, 2))
        counts = np.diff(np.append(starts, n))
        mean = np.add.reduceat(self.record_hours, starts) / counts
        dev = self.record_hours - np.repeat(mean, counts)
        var = np.add.reduceat(dev**2, starts) / counts
        sd = np.sqrt(var)
        spread = sd > 1e-9 * (np.abs(mean) + 1.0)  # else one hour (rounding): no skewness to read
        skew = np.divide(np.add.reduceat(dev**3, starts) / counts, sd**3, out=np.zeros_like(sd), where=spread)
        root = np.sqrt(skew**2 + 4.0)
        lo, hi = 0.5 * (skew - root), 0.5 * (skew + root)  # the standardised nodes: lo * hi = -1
        hours = mean[:, None] + sd[:, None] * np.stack([lo, hi], axis=1)
        weights = np.stack([hi, -lo], axis=1) / root[:, None]
        return hours, weights

    @property
    def load_factor(self) -> NDArray[np.float64]:
        """(M, D) the time-weighted mean rho row of the intervals each group spans. A group that
        spans no hours ends a segment of no hours in :func:`update`, whose rho is never used: 1 (the
        reference point) keeps it finite."""
        span = self.span_hours[:, None]
        return np.where(span > 0, self.load_sum / np.maximum(span, 1e-300), 1.0)

    @property
    def loglik(self) -> NDArray[np.float64]:
        """(M, G) each group's summed profiles, 0 at each row's maximum."""
        return self.loglik_sum - self.loglik_sum.max(axis=1, keepdims=True, initial=-np.inf)

    def to_arrays(self) -> dict[str, NDArray[np.float64]]:
        return {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[np.float64]]) -> RecordGroups:
        values = {f.name: np.asarray(arrays[f.name], dtype=float) for f in fields(cls) if f.name != "level"}
        return cls(**values, level=int(arrays["level"]))


def group_starts(level: int, n: int) -> NDArray[np.intp]:
    """The first record of each group of ``n`` records at ``level`` (:data:`MAX_GROUPS`): the
    B(k) < n. Exact in floating point (powers of two times integers below 2^53)."""
    if n <= 0:
        return np.zeros(0, dtype=np.intp)
    a, c = 2.0**level, 4.0**level * GROUP_CURVE
    count = int(math.ceil((-a + math.sqrt(a * a + 4 * c * n)) / (2 * c))) + 2  # the root of c k^2 + a k = n, and a margin
    b = np.floor(c * np.arange(count, dtype=float) ** 2 + a * np.arange(count)).astype(np.intp)
    return b[b < n]


def _empty_groups(table: WearRateTable, loglik_depth_um: NDArray[np.float64]) -> RecordGroups:
    none = np.zeros(0)
    return RecordGroups(none, none, none, loglik_depth_um, 0, none, np.zeros((0, table.depth_um.size)),
                        np.zeros((0, loglik_depth_um.size)))


def group_records(table: WearRateTable, record_hours: NDArray[np.float64], record_speed_rpm: NDArray[np.float64],
                  record_torque_nm: NDArray[np.float64], loglik_depth_um: NDArray[np.float64],
                  loglik: NDArray[np.float64]) -> RecordGroups:
    """Pool the records into at most MAX_GROUPS consecutive groups for :func:`update`: the records
    appended to no records, so that pooling at once and appending give the same groups.

    ``record_*`` (N,) as in :class:`RecordGroups`; ``loglik`` (N, G) the records' log-likelihood
    profiles on ``loglik_depth_um`` (uniform, G >= 4: the update reads them by cubic
    interpolation), or N = 0. An interval ending at record i ran
    at record i-1's point (the first at record 0's).
    """
    g = loglik_depth_um
    if g.size < 4 or not np.allclose(np.diff(g), g[1] - g[0]) or g[1] <= g[0]:
        raise SpecError("loglik_depth_um", g.size, "must be a uniform increasing grid of at least 4 points")
    return append_records(table, _empty_groups(table, g), record_hours, record_speed_rpm, record_torque_nm, loglik)


def _merged(x: NDArray[np.float64], factor: int) -> NDArray[np.float64]:
    """Groups' sums with each run of ``factor`` neighbours (the last run partial) merged into one."""
    return np.add.reduceat(x, np.arange(0, x.shape[0], factor), axis=0) if x.shape[0] and factor > 1 else x


def append_records(table: WearRateTable, groups: RecordGroups, record_hours: NDArray[np.float64],
                   record_speed_rpm: NDArray[np.float64], record_torque_nm: NDArray[np.float64],
                   loglik: NDArray[np.float64]) -> RecordGroups:
    """``groups`` with K more records after its last one (``record_*`` (K,) as in
    :class:`RecordGroups`, hours from the last one's on; ``loglik`` (K, G) on the groups' grid):
    they fill the last group and open new ones, and when the groups would pass MAX_GROUPS,
    neighbouring ones merge (the level goes up) until they do not. ``table``: the one the
    groups were made on."""
    k = record_hours.size
    if record_speed_rpm.size != k or record_torque_nm.size != k or loglik.shape[0] != k:
        raise SpecError("records", k, "need hours, speed, torque and a likelihood row per record")
    if loglik.shape[1] != groups.loglik_depth_um.size:
        raise SpecError("loglik", loglik.shape, f"must be rows on the groups' grid of {groups.loglik_depth_um.size} points")
    if not np.all(np.isfinite(loglik)):
        raise SpecError("loglik", loglik[~np.isfinite(loglik)][:3].tolist(), "must be finite (a floor, not -inf, for an impossible depth)")
    if groups.load_sum.shape[1] != table.depth_um.size:
        raise SpecError("groups", groups.load_sum.shape, f"were made on another table (its depth grid has {table.depth_um.size} points)")
    n0 = groups.record_hours.size
    previous = np.concatenate([groups.record_hours[-1:], record_hours])
    if np.any(np.diff(previous) < 0):
        raise SpecError("record_hours", record_hours[:5].tolist(), "must be increasing, from the groups' last record on")
    if not k:
        return groups
    n = n0 + k
    level = groups.level
    while group_starts(level, n).size > MAX_GROUPS:
        level += 1
    factor = 2 ** (level - groups.level)
    span, load_sum, ll_sum = (_merged(x, factor) for x in (groups.span_hours, groups.load_sum, groups.loglik_sum))
    # the new records' own terms: the interval ending at each ran at the record before it
    rho = table.load_factor(record_speed_rpm, record_torque_nm)  # (K, D)
    before = table.load_factor(groups.record_speed_rpm[-1:], groups.record_torque_nm[-1:]) if n0 else rho[:1]
    run = np.concatenate([before, rho[:-1]])
    dt = np.diff(record_hours, prepend=groups.record_hours[-1] if n0 else 0.0)
    # the chunk split where a group starts (the first piece fills the last kept group, if partial)
    first = group_starts(level, n)
    index = np.arange(n0, n)
    group = np.searchsorted(first, index, side="right") - 1
    starts = np.flatnonzero(np.diff(group, prepend=-1))
    target = group[starts]
    m = first.size
    pad = m - span.shape[0]
    span = np.pad(span, (0, pad))
    load_sum, ll_sum = np.pad(load_sum, ((0, pad), (0, 0))), np.pad(ll_sum, ((0, pad), (0, 0)))
    span[target] += np.add.reduceat(dt, starts)
    load_sum[target] += np.add.reduceat(run * dt[:, None], starts, axis=0)
    ll_sum[target] += np.add.reduceat(loglik, starts, axis=0)
    return RecordGroups(np.concatenate([groups.record_hours, record_hours]),
                        np.concatenate([groups.record_speed_rpm, record_speed_rpm]),
                        np.concatenate([groups.record_torque_nm, record_torque_nm]),
                        groups.loglik_depth_um, level, span, load_sum, ll_sum)


@dataclass(frozen=True, slots=True)
class Observations:
    """What the update sees; hours are operating hours. ``records`` from :func:`group_records`;
    ``inspection_*`` (K,): hours, measured depth, 1-sigma uncertainty, member (0 driver, 1 driven).
    """

    records: RecordGroups
    inspection_hours: NDArray[np.float64]
    inspection_depth_um: NDArray[np.float64]
    inspection_sigma_um: NDArray[np.float64]
    inspection_member: NDArray[np.intp]

    def __post_init__(self) -> None:
        k = self.inspection_hours.size
        if not (self.inspection_depth_um.size == self.inspection_sigma_um.size == self.inspection_member.size == k):
            raise SpecError("inspections", k, "need hours, depth, uncertainty and member per inspection")
        if k and np.any(self.inspection_sigma_um <= 0):
            raise SpecError("inspection_sigma_um", self.inspection_sigma_um.tolist(), "must be > 0")


def gaussian_loglik(depth_grid_um: ArrayLike, depth_um: ArrayLike, ci95_um: ArrayLike) -> NDArray[np.float64]:
    """The fallback profile of an estimate that has no likelihood profile: Gaussian with sigma from
    its 95 % interval, (hi - lo) / 3.92. Rows (N, G)."""
    grid = np.asarray(depth_grid_um, dtype=float)[None, :]
    ci = np.asarray(ci95_um, dtype=float).reshape(-1, 2)
    sigma = np.maximum((ci[:, 1] - ci[:, 0]) / 3.92, 1e-3)[:, None]
    return -0.5 * ((grid - np.asarray(depth_um, dtype=float).reshape(-1, 1)) / sigma) ** 2


@dataclass(frozen=True, slots=True)
class Summary:
    median: float | None
    ci90: tuple[float | None, float | None]


@dataclass(frozen=True, slots=True)
class Prognosis:
    """Posterior summaries; hours are operating hours from ``now_hours``. ``hours_to_limit`` ends
    are None beyond ``horizon_h``. ``depth_ahead_um`` pairs hours ahead with depth summaries."""

    wear_rate_scale: Summary
    bias_um: Summary
    gain: Summary
    friction_factor: Summary
    expected_depth_um: Summary
    hours_to_limit: Summary
    depth_ahead_um: tuple[tuple[float, Summary], ...]
    now_hours: float


def _weighted_quantiles(values: NDArray[np.float64], weights: NDArray[np.float64], q: ArrayLike) -> NDArray[np.float64]:
    """Quantiles ``q`` of the points ``values`` of ``weights`` (midpoint CDF, linear between). Points
    of no weight (below 1e-12 of the total) are left out: between them and the first point of
    weight the CDF is flat at 0, and a low quantile was read between their value and its (the
    frictions the last pass leaves out, and those a few nats above that cut)."""
    keep = weights > 1e-12 * weights.sum()
    order = np.argsort(values[keep], kind="stable")
    v, w = values[keep][order], weights[keep][order]
    cdf = np.cumsum(w) - 0.5 * w
    cdf /= w.sum()
    return np.interp(np.asarray(q, dtype=float), cdf, v)


def _summary(values: NDArray[np.float64], weights: NDArray[np.float64], horizon: float = math.inf) -> Summary:
    lo, mid, hi = (float(x) for x in _weighted_quantiles(values, weights, [0.05, 0.5, 0.95]))
    cap = (lambda x: None if x > horizon else x)
    return Summary(cap(mid), (cap(lo), cap(hi)))


def _quadratic_parts(rows: NDArray[np.float64], depth_um: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Each summed profile (M, G), 0 at its maximum, as -kappa/2 (x - y)^2 + r(x): the vertex y
    (M,), the curvature kappa (M,) (> 0; a profile with no concave top gets ~0 and its own maximum)
    and the rest r on the grid (M, G), read by cubic interpolation (:class:`_RestSum`). A sum of
    Gaussian profiles is quadratic, r = 0, and reading it is exact however narrow it is (read by
    linear interpolation alone, 256 records of 0.5 um on a 0.5 um grid are out by up to 30 nats
    between the nodes); the quadratic parts also locate the bias and gain (:func:`_local_grid`)."""
    m, g = rows.shape
    step = depth_um[1] - depth_um[0]
    top = rows.argmax(axis=1)
    centre = np.clip(top, 1, g - 2)
    u = np.arange(g)[None, :] - centre[:, None]  # steps from the centre node
    use = (rows >= -QUADRATIC_NATS) | (np.abs(u) <= 1)
    finite = np.where(use, rows, 0.0)
    basis = np.stack([np.ones((m, g)), u, u * u], axis=-1) * use[..., None]  # (M, G, 3)
    a = np.linalg.solve(np.einsum("mgi,mgj->mij", basis, basis), np.einsum("mgi,mg->mi", basis, finite)[..., None])[..., 0]
    concave = a[:, 2] < -1e-12
    curvature = np.where(concave, -2.0 * a[:, 2], 1e-12) / step**2  # per um^2
    vertex = np.where(concave, depth_um[centre] - step * a[:, 1] / (2.0 * np.where(concave, a[:, 2], -1.0)), depth_um[top])
    peak = np.where(concave, a[:, 0] - a[:, 1] ** 2 / (4.0 * np.where(concave, a[:, 2], -1.0)), 0.0)
    rest = rows - peak[:, None] + 0.5 * curvature[:, None] * (depth_um[None, :] - vertex[:, None]) ** 2
    # a sum of Gaussian profiles leaves rounding alone, relative to the rows' own size
    return vertex, curvature, np.where(np.abs(rest) <= 1e-9 * np.abs(rows) + 1e-6, 0.0, rest)


class _RestSum:
    """sum over the groups g of r_g((1 + c) h_g + b), the groups' non-quadratic rest
    (:func:`_quadratic_parts`) read at the vibration depths, at (S, Z) points of (b, c) per row of
    depths; 0 without one (Gaussian profiles).

    Read by cubic (four-node Lagrange) interpolation, not linear: a group's rest is a sum of its
    records' rests read at one depth, so the error of reading each between the nodes adds up
    instead of averaging out (for 256 records of a profile of 0.3 um on one side and 0.8 um on the
    other, on a 0.25 um grid, linear reading is out by up to 10 nats between the nodes). The
    cubic's coefficients per grid interval are made once; each read gathers four and sums them by
    Horner's rule. Constant beyond the grid's ends, where the quadratic part goes on: a Gaussian
    profile reads as itself there, a stored profile cut off at its grid's end as the quadratic
    fitted near its maximum (the release before held the whole profile constant beyond the grid).

    The work arrays (S, Z, G), about 2 MB each, are allocated once per update and reused by every
    friction and pass: fresh ones per call were returned to the system and page-faulted in anew
    each time, which was most of the update's time (the answer for 10,000 records and 5 inspections:
    131 ms p50 with fresh arrays, 46 ms with these, at a load average of 1.8 on 2 cores).
    """

    def __init__(self, rest: NDArray[np.float64], depth_um: NDArray[np.float64], size: int) -> None:
        self.none = not np.any(rest)
        self._start, self._step = float(depth_um[0]), float(depth_um[1] - depth_um[0])
        self._last = rest.shape[1] - 1
        # interval j (1 <= j <= last - 2) through nodes j-1 .. j+2, in u = q - j: c0 + c1 u + c2 u^2 + c3 u^3
        p0, p1, p2, p3 = (rest[:, k:k + self._last - 2] for k in range(4))
        self._coef = [np.ascontiguousarray(c).ravel() for c in (
            p1, -p0 / 3 - p1 / 2 + p2 - p3 / 6, p0 / 2 - p1 + p2 / 2, (p3 - p0) / 6 + (p1 - p2) / 2)]
        self._rows = rest.shape[0]
        n = 0 if self.none else size
        self._q, self._a, self._out = np.empty(n), np.empty(n), np.empty(n)
        self._index = np.empty(n, dtype=np.intp)

    def __call__(self, h: NDArray[np.float64], bias: NDArray[np.float64], gain: NDArray[np.float64]) -> NDArray[np.float64]:
        """``h`` (S, G) depths, ``bias`` and ``gain`` (S, Z): (S, Z)."""
        if self.none:
            return np.zeros(bias.shape)
        shape = bias.shape + (h.shape[1],)
        n = math.prod(shape)
        q, a, out = (x[:n].reshape(shape) for x in (self._q, self._a, self._out))
        index = self._index[:n].reshape(shape)
        # the position on the profiles' grid, in steps: ((1 + c) h + b - start) / step
        np.multiply((h / self._step)[:, None, :], (1.0 + gain)[..., None], out=q)
        q += ((bias - self._start) / self._step)[..., None]
        np.clip(q, 0.0, self._last, out=q)
        np.copyto(index, q, casting="unsafe")  # floor: q >= 0
        np.clip(index, 1, self._last - 2, out=index)
        q -= index  # u, in [-1, 2] at the grid's ends
        index += np.arange(self._rows) * (self._last - 2) - 1  # flat: row g's interval j at g (last - 2) + j - 1
        c0, c1, c2, c3 = self._coef
        np.take(c3, index, out=out)
        for c in (c2, c1, c0):
            out *= q
            np.take(c, index, out=a)
            out += a
        return out.sum(axis=-1)


def _local_grid(h: NDArray[np.float64], vertex: NDArray[np.float64], curvature: NDArray[np.float64], prior: Prior,
                points: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The (b, c) grid at each (s, f), from the groups' depths ``h`` (S, F, M) and quadratic parts:
    the groups' vertices read y_g = (1 + c) h_g + b with precision kappa_g, so (b, c) given (s, f)
    is Gaussian (weighted least squares with the priors); the grid spans its axes. Returns b and c
    (S, F, Z), the log of each grid's cell area over the standard one (S, F), and the quadratic
    parts' log-likelihood at the points (S, F, Z), Z = ``points`` squared."""
    k = curvature
    d = vertex - h  # what b + c h must explain
    k0, k1, k2 = k.sum(), h @ k, (h * h) @ k
    d0, d1, dd = d @ k, (h * d) @ k, (d * d) @ k
    n00, n01, n11 = k0 + prior.bias_sigma_um**-2, k1, k2 + prior.gain_sigma**-2
    det = n00 * n11 - n01**2
    mean_b, mean_c = (n11 * d0 - n01 * d1) / det, (n00 * d1 - n01 * d0) / det
    # the Cholesky factor of the covariance N^-1
    l00 = np.sqrt(n11 / det)
    l10 = -n01 / det / l00
    l11 = np.sqrt(np.maximum(n00 / det - l10**2, 0.0)) + 1e-300
    z = np.linspace(-LOCAL_SIGMAS, LOCAL_SIGMAS, points)
    z0, z1 = (x.ravel() for x in np.meshgrid(z, z, indexing="ij"))
    w = LOCAL_WIDEN
    bias = mean_b[..., None] + w * l00[..., None] * z0
    gain = mean_c[..., None] + w * (l10[..., None] * z0 + l11[..., None] * z1)
    quadratic = -0.5 * (dd[..., None] - 2 * bias * d0[..., None] - 2 * gain * d1[..., None] + bias**2 * k0
                        + 2 * bias * gain * k1[..., None] + gain**2 * k2[..., None])
    return bias, gain, np.log(w * w * l00 * l11), quadratic


def update(table: WearRateTable, obs: Observations, now_hours: float, limit_um: float,
           future_load_factor: NDArray[np.float64], prior: Prior | None = None, horizon_h: float = 2.0e5,
           ahead_h: tuple[float, ...] = (720.0, 4380.0), future_load_log_sigma: float = 0.0) -> Prognosis:
    """Posterior over (s, f, b, c) and the prognosis at ``now_hours`` under ``future_load_factor``
    (the rho row, over ``table.depth_um``, of the load spectrum expected from now on).
    ``future_load_log_sigma``: the uncertainty (log, 1 sigma) of that spectrum's mean load factor
    as a forecast of the future's (the recent spectrum is a sample of the load); the future rate is
    multiplied by a log-normal factor of it, marginalised by Gauss-Hermite quadrature.

    A vibration record reads x_i = (1 + c) h_i(s, f) + b; an inspection reads its member's share of
    h(s, f). f (the friction factor) is a fixed grid of FRICTION_POINTS over the table's friction
    range; s a coarse grid over the prior, then a fine one where the posterior has mass; b and c a
    grid at each (s, f) where their posterior given (s, f) lies (:func:`_local_grid`).
    """
    prior = prior or Prior()
    if not (math.isfinite(limit_um) and limit_um > 0):
        raise SpecError("limit_um", limit_um, "must be > 0")
    if not (math.isfinite(future_load_log_sigma) and future_load_log_sigma >= 0):
        raise SpecError("future_load_log_sigma", future_load_log_sigma, "must be a finite number >= 0")
    # evaluation times: the end of each record group and its two reading hours, each inspection
    # and now. A segment ending at a group's end or reading hour runs at the group's mean load
    # factor; a segment ending at an inspection or now at the point of the last record before it.
    rec = obs.records
    if rec.load_sum.shape[1] != table.depth_um.size:
        raise SpecError("records", rec.load_sum.shape, f"were grouped on another table (its depth grid has {table.depth_um.size} points)")
    n_groups = rec.end_hours.size
    read, read_weights = rec.reading
    all_hours = np.concatenate([rec.end_hours, read[:, 0], read[:, 1], obs.inspection_hours, [now_hours]])
    order = np.argsort(all_hours, kind="stable")
    t_sorted = all_hours[order]
    rho_sorted = np.empty((t_sorted.size, table.depth_um.size))
    is_group = order < 3 * n_groups
    if n_groups:
        rho_sorted[is_group] = rec.load_factor[order[is_group] % n_groups]
        previous = np.maximum(np.searchsorted(rec.record_hours, t_sorted[~is_group], side="left") - 1, 0)
        rho_sorted[~is_group] = table.load_factor(rec.record_speed_rpm[previous], rec.record_torque_nm[previous])
    else:
        rho_sorted[:] = np.asarray(future_load_factor, dtype=float)[None]
    durations = np.diff(t_sorted, prepend=0.0)
    vertex, curvature, rest = _quadratic_parts(rec.loglik, rec.loglik_depth_um)
    rest_sum = _RestSum(rest, rec.loglik_depth_um, max(COARSE_SCALE_POINTS * COARSE_LOCAL_POINTS**2, SCALE_POINTS * LOCAL_POINTS**2) * n_groups)
    member = table.member_fraction[obs.inspection_member]  # (K, D)

    # the friction grid: +-FRICTION_SIGMAS prior sigma, within the tabulated factors
    nodes = np.log(table.friction_factors)
    if nodes.size > 1:
        reach = min(FRICTION_SIGMAS * prior.friction_log_sigma, -nodes[0], nodes[-1])
        log_f = np.linspace(-reach, reach, FRICTION_POINTS)
    else:
        log_f = np.zeros(1)
    f_rate = table.reference_rate_at_friction(log_f)  # (F, D)
    lp_f = -0.5 * (log_f / prior.friction_log_sigma) ** 2

    def depths(log_s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Depth at each evaluation time, in input order: (S, F, T), ``log_s`` (F, S) each friction's."""
        out = np.empty((log_s.shape[1], log_f.size, t_sorted.size))
        for k in range(log_f.size):
            out[:, k][:, order] = integrate_segments(table, durations, rho_sorted, np.exp(log_s[k]), f_rate[k])
        return out

    def log_posterior(log_s: NDArray[np.float64], points: int, live: NDArray[np.bool_]) -> tuple[NDArray[np.float64], ...]:
        """On the (log s, log f) grid (``log_s`` (F, S) each friction's): the log posterior at the
        (b, c) points (S, F, Z), the log of their cell area (S, F), the points b and c (S, F, Z) and
        the depth now (S, F). The frictions not ``live`` lack the profiles' rest (their weight is 0)."""
        lp_s = -0.5 * ((log_s.T - math.log(prior.scale_median)) / prior.scale_log_sigma) ** 2
        at = depths(log_s)
        m = n_groups
        group_depth = read_weights[:, 0] * at[..., m:2 * m] + read_weights[:, 1] * at[..., 2 * m:3 * m]
        inspect_depth = at[..., 3 * m:-1]
        lp_sf = lp_s + lp_f[None, :]
        if obs.inspection_hours.size:
            flat = inspect_depth.reshape(-1, inspect_depth.shape[-1])
            frac_k = row_interp(member, table.depth_um, flat)
            z = (flat * frac_k - obs.inspection_depth_um[None, :]) / obs.inspection_sigma_um[None, :]
            lp_sf = lp_sf - 0.5 * (z**2).sum(axis=1).reshape(lp_sf.shape)
        bias, gain, log_area, quadratic = _local_grid(group_depth, vertex, curvature, prior, points)
        lp = lp_sf[..., None] + quadratic - 0.5 * (bias / prior.bias_sigma_um) ** 2 - 0.5 * (gain / prior.gain_sigma) ** 2
        if m and not rest_sum.none:
            for k in np.flatnonzero(live):  # one friction at a time: (S, Z, G) at most
                lp[:, k] += rest_sum(group_depth[:, k], bias[:, k], gain[:, k])
        return lp, log_area, bias, gain, at[..., -1]

    # a coarse grid of s over the prior, then twice a fine one over where the last grid's posterior
    # has mass, at each friction apart: s and f trade off, so that each friction's s has a
    # posterior of its own, narrower than their union (10,000 records fix s within a percent at
    # one friction, and two frictions' modes lie 40 % apart); the second pass resolves a posterior
    # narrower than the first fine grid's spacing. Each friction's s integrated over its own grid.
    log_s = np.tile(math.log(prior.scale_median) + prior.scale_log_sigma * np.linspace(-GRID_SIGMAS, GRID_SIGMAS, COARSE_SCALE_POINTS),
                    (log_f.size, 1))  # (F, S)
    live = np.ones(log_f.size, dtype=bool)
    # (refine the s grids first; the points of (b, c); then find the frictions without weight)
    passes = ((COARSE_LOCAL_POINTS, False), (COARSE_LOCAL_POINTS, True), (LOCAL_POINTS, False))
    for index, (points, prune) in enumerate(passes):
        lp, log_area, bias, gain, now_depth = log_posterior(log_s, points, live)
        top = lp.max(axis=-1)
        step = np.log(np.maximum(log_s[:, 1] - log_s[:, 0], 1e-300))  # (F,): each friction's grid spacing
        log_marginal = top + np.log(np.exp(lp - top[..., None]).sum(axis=-1)) + log_area + step[None, :]  # (S, F)
        log_marginal[:, ~live] = -np.inf
        if prune:  # on the first fine grid (the coarse one can miss a friction's narrow peak by many nats)
            # a friction whose best is DEAD_NATS below the best of all has no weight: the last pass
            # leaves out its profiles' rest (most of the update's time with stored profiles)
            live &= log_marginal.max(axis=0) > log_marginal.max() - DEAD_NATS
        if index + 1 < len(passes):  # the next, fine grid spans where this one's posterior has mass
            mass = log_marginal > log_marginal.max(axis=0) - SUPPORT_NATS  # (S, F)
            first, last = mass.argmax(axis=0), mass.shape[0] - 1 - mass[::-1].argmax(axis=0)
            rows = np.arange(log_f.size)
            lo, hi = log_s[rows, np.maximum(first - 1, 0)], log_s[rows, np.minimum(last + 1, log_s.shape[1] - 1)]
            log_s = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, SCALE_POINTS)[None, :]
    s = np.exp(log_s.T)  # (S, F)
    w_sf = np.exp(log_marginal - log_marginal.max())
    w_sf /= w_sf.sum()
    w_point = np.exp(lp + (log_area + step[None, :])[..., None] - log_marginal.max())  # (S, F, Z): sums to w_sf over Z
    w_point[:, ~live] = 0.0
    w_point /= w_point.sum()

    # time to the limit from the depth now at the expected load: T(h) = integral of dh / (g_ref,f rho)
    rho_future = np.asarray(future_load_factor, dtype=float)
    rate = f_rate * rho_future[None, :]  # (F, D)
    clock = rate_clock(table.depth_um, rate)  # (F, D)
    d = table.depth_um

    def future_clock(h: NDArray[np.float64]) -> NDArray[np.float64]:
        """Hours at the future load to reach depth h (S, F) from 0, per friction."""
        out = np.empty_like(h)
        for k in range(log_f.size):
            beyond = clock[k, -1] + (h[:, k] - d[-1]) / rate[k, -1]
            out[:, k] = np.where(h[:, k] > d[-1], beyond, np.interp(h[:, k], d, clock[k]))
        return out

    def future_depth(c: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.empty_like(c)
        for k in range(log_f.size):
            beyond = d[-1] + (c[:, k] - clock[k, -1]) * rate[k, -1]
            out[:, k] = np.where(c[:, k] > clock[k, -1], beyond, np.interp(c[:, k], clock[k], d))
        return out

    now_clock = future_clock(now_depth)
    to_limit = np.maximum(future_clock(np.full_like(now_depth, float(limit_um))) - now_clock, 0.0) / s
    w = w_sf.ravel()
    if future_load_log_sigma > 0:
        z, wz = np.polynomial.hermite_e.hermegauss(LOAD_POINTS)
        load = np.exp(future_load_log_sigma * z)  # the future rate's factor
        wz = wz / wz.sum()
    else:
        load, wz = np.ones(1), np.ones(1)
    w_all = (w[:, None] * wz[None, :]).ravel()
    ahead = tuple((float(a), _summary(np.stack([future_depth(now_clock + s * a * q).ravel() for q in load], axis=1).ravel(),
                                      w_all)) for a in ahead_h)
    s_all = s.ravel()
    f_all = np.broadcast_to(np.exp(log_f)[None, :], w_sf.shape).ravel()
    return Prognosis(_summary(s_all, w), _summary(bias.ravel(), w_point.ravel()), _summary(gain.ravel(), w_point.ravel()),
                     _summary(f_all, w), _summary(now_depth.ravel(), w),
                     _summary((to_limit.ravel()[:, None] / load[None, :]).ravel(), w_all, horizon_h),
                     ahead, float(now_hours))
