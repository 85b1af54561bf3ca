"""Bayesian update of the twin's wear law from inspections and vibration records, and the prognosis
to the wear limit (docs/model.md section 4, "A twin that learns").

Unknowns: the wear-rate scale s (the true wear coefficient over the twin's; log-normal prior), a
factor f on the twin's friction coefficient (log-normal prior; it changes the shape of the wear
law, which s cannot), and an asset-level offset b (um) and gain c of every vibration depth of the
asset (calibration error plus model discrepancy; normal priors). The true maximum depth at record i
is h_i(s, f), integrated over the load history by :mod:`twin.wear_law`. An inspection j measures
its member's depth with Gaussian error of its own uncertainty; a vibration record i contributes its
single-record log-likelihood profile l_i(x) at x = (1 + c) h_i(s, f) + b. The posterior is
evaluated on a grid over (log s, log f, b, c): exact up to the grid, no sampling. Pure arrays in, a
frozen result out (no service).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import SpecError
from twin.wear_law import WearRateTable, integrate_segments, interp_in_steps, rate_clock, row_interp

#: Records are pooled into at most this many consecutive groups (profiles summed, evaluated at the
#: group's mean hours); below it every record is its own group. The groups hold a power of two of
#: records each (the last one partial), the smallest that keeps their count within MAX_GROUPS, so
#: that a new record joins the last group or opens one and the groups made so far stay as they were
#: (when the count would pass MAX_GROUPS, neighbouring pairs merge): 10,000 hourly records are 40
#: groups of 256 h. The profiles of a group are evaluated at its mean depth (its trend is lost, the
#: trajectory's shape over 33-64 groups is not).
MAX_GROUPS = 64
SCALE_POINTS = 33
BIAS_POINTS = 13
GAIN_POINTS = 9
#: The coarse grid only finds where the posterior has mass (its points within SUPPORT_NATS of the
#: maximum, and one more each side, bound the fine grid): (s, b, c) points.
COARSE_POINTS = (25, 9, 7)
#: The friction factor's grid: this many points over +-FRICTION_SIGMAS prior sigma (within the
#: table's tabulated factors), fixed (the records and inspections inform it weakly).
FRICTION_POINTS = 5
FRICTION_SIGMAS = 3.0
#: Gauss-Hermite points of the future load factor's uncertainty.
LOAD_POINTS = 7
#: The fine grid spans the coarse grid's points within this many nats of its maximum (and one more
#: point each side): 20 nats leave out less than 1e-8 of the mass.
SUPPORT_NATS = 20.0
#: Grid half-width in prior standard deviations.
GRID_SIGMAS = 4.5


@dataclass(frozen=True, slots=True)
class Prior:
    """s ~ LogNormal(log median, log_sigma); b ~ Normal(0, bias_sigma_um); the vibration depths'
    gain c ~ Normal(0, gain_sigma); the friction factor f ~ LogNormal(0, friction_log_sigma).

    log_sigma 0.7 (the issue's choice): the asperity-load variants alone span 1.7-27 um at the same
    inputs. bias_sigma_um 1 um: chosen before the gain, when b carried the relative error too
    (calibrated synthetic estimates under twin mismatch err by a median of up to 6 %,
    bench_closed_loop.py, about 0.6 um at 10 um, plus path drift); wide for an offset alone.
    gain_sigma 0.06: the same figure read as a relative error, which it is (the error of a
    calibration, a path or a load grows with the depth). friction_log_sigma 0.2: the spread of the
    twin's friction coefficient that issue 13's mismatch benchmark assumes (bench_closed_loop.py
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
    ``group_size``: records per group, the smallest power of two that keeps M = ceil(N / group_size)
    consecutive groups within MAX_GROUPS, the last one partial. Per group, the sums that appending a record or merging
    two groups adds exactly: ``hours_sum`` (M,) of its records' hours; ``span_hours`` (M,) of the
    intervals ending at its records (the first from 0 h); ``load_sum`` (M, D) of each of those
    intervals' rho row (the point of the record before it; the first record's for the first) times
    its hours, on the table given to :func:`group_records` (:func:`update` must be given the same
    table); ``loglik_sum`` (M, G) of its records' profiles on ``loglik_depth_um``. The update reads
    them through ``end_hours``, ``fraction``, ``load_factor`` and ``loglik``.
    """

    record_hours: NDArray[np.float64]
    record_speed_rpm: NDArray[np.float64]
    record_torque_nm: NDArray[np.float64]
    loglik_depth_um: NDArray[np.float64]
    group_size: int
    hours_sum: NDArray[np.float64]
    span_hours: NDArray[np.float64]
    load_sum: NDArray[np.float64]
    loglik_sum: NDArray[np.float64]

    @property
    def end_hours(self) -> NDArray[np.float64]:
        """(M,) the last record's hours of each group."""
        n = self.record_hours.size
        return self.record_hours[np.minimum(np.arange(1, self.hours_sum.size + 1) * self.group_size, n) - 1]

    @property
    def fraction(self) -> NDArray[np.float64]:
        """(M,) where each group's mean hours lie between the previous group's end and its own."""
        n, size = self.record_hours.size, self.group_size
        counts = np.minimum(np.arange(1, self.hours_sum.size + 1) * size, n) - np.arange(self.hours_sum.size) * size
        ends = self.end_hours
        begins = np.concatenate([[0.0], ends[:-1]])
        return np.where(ends > begins, (self.hours_sum / np.maximum(counts, 1) - begins) / np.maximum(ends - begins, 1e-300), 1.0)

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
        values = {f.name: np.asarray(arrays[f.name], dtype=float) for f in fields(cls) if f.name != "group_size"}
        return cls(**values, group_size=int(arrays["group_size"]))


def _empty_groups(table: WearRateTable, loglik_depth_um: NDArray[np.float64]) -> RecordGroups:
    none = np.zeros(0)
    return RecordGroups(none, none, none, loglik_depth_um, 1, none, none, np.zeros((0, table.depth_um.size)),
                        np.zeros((0, loglik_depth_um.size)))


def group_records(table: WearRateTable, record_hours: NDArray[np.float64], record_speed_rpm: NDArray[np.float64],
                  record_torque_nm: NDArray[np.float64], loglik_depth_um: NDArray[np.float64],
                  loglik: NDArray[np.float64]) -> RecordGroups:
    """Pool the records into at most MAX_GROUPS consecutive groups for :func:`update`: the records
    appended to no records, so that pooling at once and appending give the same groups.

    ``record_*`` (N,) as in :class:`RecordGroups`; ``loglik`` (N, G) the records' log-likelihood
    profiles on ``loglik_depth_um`` (uniform, G >= 2), or N = 0. An interval ending at record i ran
    at record i-1's point (the first at record 0's).
    """
    g = loglik_depth_um
    if g.size < 2 or not np.allclose(np.diff(g), g[1] - g[0]) or g[1] <= g[0]:
        raise SpecError("loglik_depth_um", g.size, "must be a uniform increasing grid")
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
    neighbouring ones merge (the group size doubles) until they do not. ``table``: the one the
    groups were made on."""
    k = record_hours.size
    if record_speed_rpm.size != k or record_torque_nm.size != k or loglik.shape[0] != k:
        raise SpecError("records", k, "need hours, speed, torque and a likelihood row per record")
    if loglik.shape[1] != groups.loglik_depth_um.size:
        raise SpecError("loglik", loglik.shape, f"must be rows on the groups' grid of {groups.loglik_depth_um.size} points")
    if groups.load_sum.shape[1] != table.depth_um.size:
        raise SpecError("groups", groups.load_sum.shape, f"were made on another table (its depth grid has {table.depth_um.size} points)")
    n0 = groups.record_hours.size
    previous = np.concatenate([groups.record_hours[-1:], record_hours])
    if np.any(np.diff(previous) < 0):
        raise SpecError("record_hours", record_hours[:5].tolist(), "must be increasing, from the groups' last record on")
    if not k:
        return groups
    n = n0 + k
    size = groups.group_size
    while -(-n // size) > MAX_GROUPS:
        size *= 2
    factor = size // groups.group_size
    hours_sum, span, load_sum, ll_sum = (_merged(x, factor) for x in (groups.hours_sum, groups.span_hours,
                                                                       groups.load_sum, groups.loglik_sum))
    # the new records' own terms: the interval ending at each ran at the record before it
    rho = table.load_factor(record_speed_rpm, record_torque_nm)  # (K, D)
    before = table.load_factor(groups.record_speed_rpm[-1:], groups.record_torque_nm[-1:]) if n0 else rho[:1]
    run = np.concatenate([before, rho[:-1]])
    dt = np.diff(record_hours, prepend=groups.record_hours[-1] if n0 else 0.0)
    # the chunk split where a group starts (the first piece fills the last kept group, if partial)
    index = np.arange(n0, n)
    starts = np.flatnonzero((index % size == 0) | (index == n0))
    target = index[starts] // size
    m = -(-n // size)
    pad = m - hours_sum.shape[0]
    hours_sum, span = np.pad(hours_sum, (0, pad)), np.pad(span, (0, pad))
    load_sum, ll_sum = np.pad(load_sum, ((0, pad), (0, 0))), np.pad(ll_sum, ((0, pad), (0, 0)))
    hours_sum[target] += np.add.reduceat(record_hours, starts)
    span[target] += np.add.reduceat(dt, starts)
    load_sum[target] += np.add.reduceat(run * dt[:, None], starts, axis=0)
    ll_sum[target] += np.add.reduceat(loglik, starts, axis=0)
    return RecordGroups(np.concatenate([groups.record_hours, record_hours]),
                        np.concatenate([groups.record_speed_rpm, record_speed_rpm]),
                        np.concatenate([groups.record_torque_nm, record_torque_nm]),
                        groups.loglik_depth_um, size, hours_sum, span, load_sum, ll_sum)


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
    scale_grid: NDArray[np.float64]
    scale_weights: NDArray[np.float64]


def _weighted_quantiles(values: NDArray[np.float64], weights: NDArray[np.float64], q: ArrayLike) -> NDArray[np.float64]:
    order = np.argsort(values, kind="stable")
    v, w = values[order], weights[order]
    cdf = np.cumsum(w) - 0.5 * w
    cdf /= w.sum()
    return np.interp(np.asarray(q, dtype=float), cdf, v)


def _summary(values: NDArray[np.float64], weights: NDArray[np.float64], horizon: float = math.inf) -> Summary:
    lo, mid, hi = (float(x) for x in _weighted_quantiles(values, weights, [0.05, 0.5, 0.95]))
    cap = (lambda x: None if x > horizon else x)
    return Summary(cap(mid), (cap(lo), cap(hi)))


class _ProfileSum:
    """sum over the groups g of l_g((1 + c) h_g + b), the groups' pooled profiles read at the
    vibration depths, on an (S, B, C) grid (:func:`twin.wear_law.interp_in_steps`).

    The work arrays (S, B, C, G), about 2 MB each, are allocated once per update and reused by every
    friction and pass: fresh ones per call were returned to the system and page-faulted in anew
    each time, which was most of the update's time (the answer for 10,000 records and 5 inspections:
    131 ms p50 with fresh arrays, 46 ms with these, at a load average of 1.8 on 2 cores).
    """

    def __init__(self, loglik: NDArray[np.float64], depth_um: NDArray[np.float64], size: int) -> None:
        self._rows = np.ascontiguousarray(loglik)
        self._start, self._step = float(depth_um[0]), float(depth_um[1] - depth_um[0])
        self._q, self._lo, self._out = np.empty(size), np.empty(size), np.empty(size)
        self._index = np.empty(size, dtype=np.intp)

    def __call__(self, h: NDArray[np.float64], bias: NDArray[np.float64], gain: NDArray[np.float64]) -> NDArray[np.float64]:
        """``h`` (S, G) depths, ``bias`` (B,), ``gain`` (C,): (S, B, C)."""
        shape = (h.shape[0], bias.size, gain.size, h.shape[1])
        n = math.prod(shape)
        q, lo, out = (a[:n].reshape(shape) for a in (self._q, self._lo, self._out))
        index = self._index[:n].reshape(shape)
        # the position on the profiles' grid, in steps: ((1 + c) h + b - start) / step
        np.multiply((h / self._step)[:, None, None, :], (1.0 + gain)[None, None, :, None], out=q)
        q += ((bias - self._start) / self._step)[None, :, None, None]
        return interp_in_steps(self._rows, q, (index, lo, out)).sum(axis=-1)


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
    range; s, b and c a coarse grid over the prior, then a fine one where the posterior has mass.
    """
    prior = prior or Prior()
    if not (math.isfinite(limit_um) and limit_um > 0):
        raise SpecError("limit_um", limit_um, "must be > 0")
    if not (math.isfinite(future_load_log_sigma) and future_load_log_sigma >= 0):
        raise SpecError("future_load_log_sigma", future_load_log_sigma, "must be a finite number >= 0")
    # evaluation times: the end of each record group, each inspection and now. The segment ending
    # at a group's end runs at the group's mean load factor; a segment ending at an inspection or
    # now at the point of the last record before it.
    rec = obs.records
    if rec.load_sum.shape[1] != table.depth_um.size:
        raise SpecError("records", rec.load_sum.shape, f"were grouped on another table (its depth grid has {table.depth_um.size} points)")
    n_groups = rec.end_hours.size
    all_hours = np.concatenate([rec.end_hours, obs.inspection_hours, [now_hours]])
    order = np.argsort(all_hours, kind="stable")
    t_sorted = all_hours[order]
    rho_sorted = np.empty((t_sorted.size, table.depth_um.size))
    is_end = order < n_groups
    if n_groups:
        rho_sorted[is_end] = rec.load_factor[order[is_end]]
        previous = np.maximum(np.searchsorted(rec.record_hours, t_sorted[~is_end], side="left") - 1, 0)
        rho_sorted[~is_end] = table.load_factor(rec.record_speed_rpm[previous], rec.record_torque_nm[previous])
    else:
        rho_sorted[:] = np.asarray(future_load_factor, dtype=float)[None]
    durations = np.diff(t_sorted, prepend=0.0)
    frac = rec.fraction
    profile_sum = _ProfileSum(rec.loglik, rec.loglik_depth_um,
                              max(math.prod(COARSE_POINTS), SCALE_POINTS * BIAS_POINTS * GAIN_POINTS) * n_groups)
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

    def depths(log_s: NDArray[np.float64], fk: NDArray[np.intp]) -> NDArray[np.float64]:
        """Depth at each evaluation time, in input order: (S, F, T) at the friction points ``fk``."""
        s = np.exp(log_s)
        out = np.empty((s.size, fk.size, t_sorted.size))
        for j, k in enumerate(fk):
            out[:, j][:, order] = integrate_segments(table, durations, rho_sorted, s, f_rate[k])
        return out

    def log_posterior(log_s: NDArray[np.float64], fk: NDArray[np.intp], bias: NDArray[np.float64],
                      gain: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Log posterior on the (log s, log f[fk], b, c) grid, and the depth now at each (s, f)."""
        lp_s = -0.5 * ((log_s - math.log(prior.scale_median)) / prior.scale_log_sigma) ** 2
        lp_b = -0.5 * (bias / prior.bias_sigma_um) ** 2
        lp_c = -0.5 * (gain / prior.gain_sigma) ** 2
        at = depths(log_s, fk)
        group_depth, inspect_depth = at[..., :n_groups], at[..., n_groups:-1]
        lp_sf = lp_s[:, None] + lp_f[None, fk]
        if obs.inspection_hours.size:
            flat = inspect_depth.reshape(-1, inspect_depth.shape[-1])
            frac_k = row_interp(member, table.depth_um, flat)
            z = (flat * frac_k - obs.inspection_depth_um[None, :]) / obs.inspection_sigma_um[None, :]
            lp_sf = lp_sf - 0.5 * (z**2).sum(axis=1).reshape(lp_sf.shape)
        lp = (lp_sf[:, :, None, None] + lp_b[None, None, :, None] + lp_c[None, None, None, :])  # (S, F, B, C)
        if n_groups:
            prev = np.concatenate([np.zeros(group_depth.shape[:-1] + (1,)), group_depth[..., :-1]], axis=-1)
            h_group = prev + (group_depth - prev) * frac  # (S, F, G)
            for j in range(fk.size):  # one friction at a time: (S, B, C, G) at most
                lp[:, j] += profile_sum(h_group[:, j], bias, gain)
        return lp, at[..., -1]

    def refined(values: NDArray[np.float64], mass: NDArray[np.bool_], axis: int, points: int) -> NDArray[np.float64]:
        i = np.flatnonzero(mass.any(axis=tuple(a for a in range(4) if a != axis)))
        return np.linspace(values[max(i[0] - 1, 0)], values[min(i[-1] + 1, values.size - 1)], points)

    # a coarse grid over the prior (the friction grid's ends and middle), then twice a fine one over
    # where the last grid's posterior has mass: the second pass resolves a posterior narrower than the
    # first fine grid's spacing (10,000 records fix s within a percent)
    log_s = math.log(prior.scale_median) + prior.scale_log_sigma * np.linspace(-GRID_SIGMAS, GRID_SIGMAS, COARSE_POINTS[0])
    bias = prior.bias_sigma_um * np.linspace(-GRID_SIGMAS, GRID_SIGMAS, COARSE_POINTS[1])
    gain = prior.gain_sigma * np.linspace(-GRID_SIGMAS, GRID_SIGMAS, COARSE_POINTS[2])
    every = np.arange(log_f.size)
    fk = np.unique([0, log_f.size // 2, log_f.size - 1])
    for points in (COARSE_POINTS, (SCALE_POINTS, BIAS_POINTS, GAIN_POINTS), (SCALE_POINTS, BIAS_POINTS, GAIN_POINTS)):
        if points is not COARSE_POINTS:
            mass = log_post > log_post.max() - SUPPORT_NATS
            log_s, bias, gain = refined(log_s, mass, 0, points[0]), refined(bias, mass, 2, points[1]), refined(gain, mass, 3, points[2])
            fk = every
        log_post, now_depth = log_posterior(log_s, fk, bias, gain)
    s = np.exp(log_s)
    post = np.exp(log_post - log_post.max())
    post /= post.sum()
    w_sf = post.sum(axis=(2, 3))  # (S, F)
    w_b, w_c = post.sum(axis=(0, 1, 3)), post.sum(axis=(0, 1, 2))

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
    to_limit = np.maximum(future_clock(np.full_like(now_depth, float(limit_um))) - now_clock, 0.0) / s[:, None]
    w = w_sf.ravel()
    if future_load_log_sigma > 0:
        z, wz = np.polynomial.hermite_e.hermegauss(LOAD_POINTS)
        load = np.exp(future_load_log_sigma * z)  # the future rate's factor
        wz = wz / wz.sum()
    else:
        load, wz = np.ones(1), np.ones(1)
    w_all = (w[:, None] * wz[None, :]).ravel()
    ahead = tuple((float(a), _summary(np.stack([future_depth(now_clock + s[:, None] * a * q).ravel() for q in load], axis=1).ravel(),
                                      w_all)) for a in ahead_h)
    s_all = np.broadcast_to(s[:, None], w_sf.shape).ravel()
    f_all = np.broadcast_to(np.exp(log_f)[None, :], w_sf.shape).ravel()
    return Prognosis(_summary(s_all, w), _summary(bias, w_b), _summary(gain, w_c), _summary(f_all, w),
                     _summary(now_depth.ravel(), w), _summary((to_limit.ravel()[:, None] / load[None, :]).ravel(), w_all, horizon_h),
                     ahead, float(now_hours), s, w_sf.sum(axis=1))
