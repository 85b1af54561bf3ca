"""Bayesian update of the twin's wear law from inspections and vibration records, and the prognosis
to the wear limit (docs/model.md section 4, "A twin that learns").

Unknowns: the wear-rate scale s (the true wear coefficient over the twin's; log-normal prior) and
an asset-level bias b (um) added to every vibration depth of the asset (calibration error plus model
discrepancy; normal prior). The true maximum depth at record i is h_i(s), integrated over the load
history by :mod:`twin.wear_law`. An inspection j measures its member's depth with Gaussian error of
its own uncertainty; a vibration record i contributes its single-record log-likelihood profile
l_i(x) at x = h_i(s) + b. The posterior is evaluated on a grid over (log s, b): exact up to the
grid, no sampling. Pure arrays in, a frozen result out (no service).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import SpecError
from twin.wear_law import WearRateTable, integrate_segments, row_interp

#: Records are pooled into at most this many consecutive groups (profiles summed, evaluated at the
#: group's mean hours); below it every record is its own group. 10,000 hourly records in 64 groups
#: is 157 h per group: the profiles of a group are evaluated at its mean depth (its trend is lost, the
#: trajectory's shape over 64 groups is not).
MAX_GROUPS = 64
SCALE_POINTS = 49
BIAS_POINTS = 25
#: The fine grid spans the coarse grid's points within this many nats of its maximum (and one more
#: point each side): 20 nats leave out less than 1e-8 of the mass.
SUPPORT_NATS = 20.0
#: Grid half-width in prior standard deviations.
GRID_SIGMAS = 4.5


@dataclass(frozen=True, slots=True)
class Prior:
    """s ~ LogNormal(log median, log_sigma); b ~ Normal(0, bias_sigma_um).

    log_sigma 0.7 (the issue's choice): the asperity-load variants alone span 1.7-27 um at the same
    inputs. bias_sigma_um 1 um: calibrated synthetic estimates under twin mismatch err by a median
    of up to 6 % (bench_closed_loop.py), about 0.6 um at 10 um; 1 um leaves room for path drift.
    """

    scale_median: float = 1.0
    scale_log_sigma: float = 0.7
    bias_sigma_um: float = 1.0

    def __post_init__(self) -> None:
        for name in ("scale_median", "scale_log_sigma", "bias_sigma_um"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SpecError(name, v, "must be a finite number > 0")


@dataclass(frozen=True, slots=True)
class Observations:
    """What the update sees; hours are operating hours, increasing for the records.

    ``record_*`` (N,): hours, and the operating point from that record to the next. ``loglik`` (N, G)
    the records' log-likelihood profiles on ``loglik_depth_um`` (uniform, G >= 2), or N = 0.
    ``inspection_*`` (K,): hours, measured depth, 1-sigma uncertainty, member (0 driver, 1 driven).
    """

    record_hours: NDArray[np.float64]
    record_speed_rpm: NDArray[np.float64]
    record_torque_nm: NDArray[np.float64]
    loglik_depth_um: NDArray[np.float64]
    loglik: NDArray[np.float64]
    inspection_hours: NDArray[np.float64]
    inspection_depth_um: NDArray[np.float64]
    inspection_sigma_um: NDArray[np.float64]
    inspection_member: NDArray[np.intp]

    def __post_init__(self) -> None:
        n = self.record_hours.size
        if self.record_speed_rpm.size != n or self.record_torque_nm.size != n or self.loglik.shape[0] != n:
            raise SpecError("records", n, "need hours, speed, torque and a likelihood row per record")
        if n and np.any(np.diff(self.record_hours) < 0):
            raise SpecError("record_hours", self.record_hours[:5].tolist(), "must be increasing")
        g = self.loglik_depth_um
        if g.size < 2 or self.loglik.shape[1] != g.size or not np.allclose(np.diff(g), g[1] - g[0]) or g[1] <= g[0]:
            raise SpecError("loglik_depth_um", g.size, "must be a uniform increasing grid matching the profiles")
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


def update(table: WearRateTable, obs: Observations, now_hours: float, limit_um: float,
           future_load_factor: NDArray[np.float64], prior: Prior | None = None, horizon_h: float = 2.0e5,
           ahead_h: tuple[float, ...] = (720.0, 4380.0)) -> Prognosis:
    """Posterior over (s, b) and the prognosis at ``now_hours`` under ``future_load_factor`` (the
    rho row, over ``table.depth_um``, of the load spectrum expected from now on)."""
    prior = prior or Prior()
    if not (math.isfinite(limit_um) and limit_um > 0):
        raise SpecError("limit_um", limit_um, "must be > 0")
    # evaluation times: the end of each record group, each inspection and now. The segment ending
    # at a group's end runs at the time-weighted mean point of the intervals it spans (an interval
    # ending at record i ran at record i-1's point, the first at record 0's); a segment ending at an
    # inspection or now at the point of the last record before it.
    n = obs.record_hours.size
    factors = table.load_factors
    size = max(1, math.ceil(n / MAX_GROUPS))
    starts = np.arange(0, n, size)
    n_groups = starts.size
    ends = obs.record_hours[np.minimum(starts + size, n) - 1] if n else np.zeros(0)
    all_hours = np.concatenate([ends, obs.inspection_hours, [now_hours]])
    order = np.argsort(all_hours, kind="stable")
    t_sorted = all_hours[order]
    rho_sorted = np.empty((t_sorted.size, table.depth_um.size))
    is_end = order < n_groups
    if n:
        weights = table.corner_weights(obs.record_speed_rpm, obs.record_torque_nm)
        dt = np.diff(obs.record_hours, prepend=0.0)
        run = weights[np.maximum(np.arange(n) - 1, 0)]
        span = np.add.reduceat(dt, starts)
        pooled = np.add.reduceat(run * dt[:, None], starts, axis=0)
        pooled = np.where(span[:, None] > 0, pooled / np.maximum(span, 1e-300)[:, None], run[np.minimum(starts + size, n) - 1])
        rho_sorted[is_end] = pooled[order[is_end]] @ factors
        previous = np.maximum(np.searchsorted(obs.record_hours, t_sorted[~is_end], side="left") - 1, 0)
        rho_sorted[~is_end] = weights[previous] @ factors
    else:
        rho_sorted[:] = np.asarray(future_load_factor, dtype=float)[None]
    durations = np.diff(t_sorted, prepend=0.0)
    if n:
        # group profiles summed; a group is evaluated at its depth interpolated to its mean hours
        pooled_ll = np.add.reduceat(obs.loglik, starts, axis=0)
        pooled_ll -= pooled_ll.max(axis=1, keepdims=True)
        mean_hours = np.add.reduceat(obs.record_hours, starts) / np.diff(np.append(starts, n))
        begins = np.concatenate([[0.0], ends[:-1]])
        frac = np.where(ends > begins, (mean_hours - begins) / np.maximum(ends - begins, 1e-300), 1.0)
    grid = obs.loglik_depth_um
    member = table.member_fraction[obs.inspection_member]  # (K, D)

    def log_posterior(log_s: NDArray[np.float64], bias: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Log posterior on the (log s, b) grid, and the depth now at each s."""
        lp = -0.5 * ((log_s - math.log(prior.scale_median)) / prior.scale_log_sigma) ** 2
        lp = lp[:, None] - 0.5 * (bias / prior.bias_sigma_um)[None, :] ** 2  # (S, B)
        depth = integrate_segments(table, durations, rho_sorted, np.exp(log_s))  # (S, T)
        at = np.empty_like(depth)
        at[:, order] = depth
        group_depth, inspect_depth = at[:, :n_groups], at[:, n_groups:-1]
        if n:
            prev = np.concatenate([np.zeros((log_s.size, 1)), group_depth[:, :-1]], axis=1)
            h_group = prev + (group_depth - prev) * frac[None, :]
            x = h_group[:, None, :] + bias[None, :, None] - grid[0]  # (S, B, C)
            lp = lp + row_interp(pooled_ll, grid - grid[0], x).sum(axis=-1)
        if obs.inspection_hours.size:
            frac_k = row_interp(member, table.depth_um, inspect_depth)  # (S, K)
            z = (inspect_depth * frac_k - obs.inspection_depth_um[None, :]) / obs.inspection_sigma_um[None, :]
            lp = lp - 0.5 * (z**2).sum(axis=1)[:, None]
        return lp, at[:, -1]

    # a coarse grid over the prior, then a fine one over where the coarse posterior has mass
    log_s = math.log(prior.scale_median) + prior.scale_log_sigma * np.linspace(-GRID_SIGMAS, GRID_SIGMAS, SCALE_POINTS)
    bias = prior.bias_sigma_um * np.linspace(-GRID_SIGMAS, GRID_SIGMAS, BIAS_POINTS)
    log_post, _ = log_posterior(log_s, bias)
    mass = log_post > log_post.max() - SUPPORT_NATS
    i = np.flatnonzero(mass.any(axis=1))
    j = np.flatnonzero(mass.any(axis=0))
    log_s = np.linspace(log_s[max(i[0] - 1, 0)], log_s[min(i[-1] + 1, log_s.size - 1)], SCALE_POINTS)
    bias = np.linspace(bias[max(j[0] - 1, 0)], bias[min(j[-1] + 1, bias.size - 1)], BIAS_POINTS)
    log_post, now_depth = log_posterior(log_s, bias)
    s = np.exp(log_s)
    post = np.exp(log_post - log_post.max())
    post /= post.sum()
    w_s, w_b = post.sum(axis=1), post.sum(axis=0)

    # time to the limit from the depth now at the expected load: T(h) = integral of dh / (g_ref rho)
    rho_future = np.asarray(future_load_factor, dtype=float)
    rate = table.reference_rate_um_h * rho_future
    clock = np.concatenate([[0.0], np.cumsum(0.5 * (1 / rate[1:] + 1 / rate[:-1]) * (table.depth_um[1] - table.depth_um[0]))])

    def future_clock(h: NDArray[np.float64]) -> NDArray[np.float64]:
        beyond = clock[-1] + (h - table.depth_um[-1]) / rate[-1]
        return np.where(h > table.depth_um[-1], beyond, np.interp(h, table.depth_um, clock))

    def future_depth(c: NDArray[np.float64]) -> NDArray[np.float64]:
        beyond = table.depth_um[-1] + (c - clock[-1]) * rate[-1]
        return np.where(c > clock[-1], beyond, np.interp(c, clock, table.depth_um))

    to_limit = np.maximum(future_clock(np.full(1, float(limit_um)))[0] - future_clock(now_depth), 0.0) / s
    ahead = tuple((float(a), _summary(future_depth(future_clock(now_depth) + s * a), w_s)) for a in ahead_h)
    return Prognosis(_summary(s, w_s), _summary(bias, w_b), _summary(now_depth, w_s),
                     _summary(to_limit, w_s, horizon_h), ahead, float(now_hours), s, w_s)
