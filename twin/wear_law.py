"""The twin's wear law over a load history (docs/model.md section 4, "Wear over a load history").

:func:`tabulate_wear_rate` runs :func:`twin.wear.simulate_wear` once per point of a speed x torque
grid and keeps the rate of the maximum depth, g(h_max, speed, torque) in um/h, as a function of the
depth reached (wear slows as the flank conforms, so g falls with h_max). :func:`depth_history_um`
integrates dh/dt = s g(h, n_i, T_i) over a piecewise-constant load history for many wear-rate scales
s at once (s multiplies the wear coefficient, so it rescales time).

The integration runs on the reference point's clock: with g(h, op) = g_ref(h) rho(h, op), the
depth after u reference hours is H_ref(u), and an interval of length dt at op adds
s rho(h_mid, op) dt reference hours. rho (the load factor) varies slowly with h, so it is taken at
the interval's mid depth, found by fixed-point iteration: second order in the depth change of one
interval, exact at the reference point. The depth dependence of g between records is what carries
the worn profile; the profile's shape at a given h_max is that grown at the interval's own point
(checked against simulate_wear with the profile carried, tests/twin/test_wear_law.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import SpecError
from twin.geometry import MeshGeometry
from twin.spec import GearPair, Lubricant, OperatingPoint
from twin.wear import WearSettings, simulate_wear

#: Fixed-point sweeps for the mid-interval depth; the change after the third is below 1e-4 of the
#: depth on the paper's gearbox under +-25 % torque steps.
MIDPOINT_SWEEPS = 4


@dataclass(frozen=True, slots=True)
class WearRateTable:
    """g(h_max, speed, torque) on a grid: ``rate_um_h`` has shape (speed, torque, depth).

    ``depth_um`` is uniform from 0. ``member_fraction`` (2, depth) is each member's maximum depth
    over the overall maximum at the reference point (driver, driven), to compare an inspection of
    either member. ``reference`` indexes the reference (nominal) point in the grid.
    ``friction_factors`` (F,), increasing and including 1, are factors on the twin's friction
    coefficient and ``friction_rate_um_h`` (F, depth) the rate at the reference point with each: the
    friction dimension of the prognosis (friction enters the flash temperature, so it changes how the
    rate falls with depth, which a scale cannot). The load factor rho is the twin's friction's at
    every friction (rho's own change with friction, about 5 % at +-25 % torque for friction x 0.7,
    mostly cancels over a load spectrum around the nominal). None: the twin's friction alone.
    """

    depth_um: NDArray[np.float64]
    speed_rpm: NDArray[np.float64]
    torque_nm: NDArray[np.float64]
    rate_um_h: NDArray[np.float64]
    member_fraction: NDArray[np.float64]
    reference: tuple[int, int]
    friction_factors: NDArray[np.float64] | None = None
    friction_rate_um_h: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.friction_factors is None:
            object.__setattr__(self, "friction_factors", np.ones(1))
            object.__setattr__(self, "friction_rate_um_h", self.rate_um_h[self.reference][None, :].copy())
        f, fr = self.friction_factors, self.friction_rate_um_h
        if (f.ndim != 1 or f.size < 1 or np.any(f <= 0) or np.any(np.diff(f) <= 0) or not np.any(np.isclose(f, 1.0))
                or fr is None or fr.shape != (f.size, self.depth_um.size) or not np.all(np.isfinite(fr)) or np.any(fr <= 0)):
            raise SpecError("friction_factors", np.asarray(f).tolist(), "must be increasing factors > 0 including 1.0, "
                            "with a positive rate row each")
        d = self.depth_um
        if d.ndim != 1 or d.size < 3 or d[0] != 0.0 or not np.allclose(np.diff(d), d[1] - d[0]):
            raise SpecError("depth_um", d.shape, "must be a uniform grid from 0 with at least 3 values")
        shape = (self.speed_rpm.size, self.torque_nm.size, d.size)
        if self.rate_um_h.shape != shape or not np.all(np.isfinite(self.rate_um_h)) or np.any(self.rate_um_h <= 0):
            raise SpecError("rate_um_h", self.rate_um_h.shape, f"must be {shape} finite values > 0")
        for name in ("speed_rpm", "torque_nm"):
            v = getattr(self, name)
            if v.ndim != 1 or v.size < 1 or np.any(v <= 0) or np.any(np.diff(v) <= 0):
                raise SpecError(name, v.tolist(), "must be increasing values > 0")

    @property
    def reference_rate_um_h(self) -> NDArray[np.float64]:
        return self.rate_um_h[self.reference]

    @property
    def reference_hours(self) -> NDArray[np.float64]:
        """Hours at the reference point to reach each depth of the grid (trapezoid on 1/g)."""
        return rate_clock(self.depth_um, self.reference_rate_um_h)

    def reference_rate_at_friction(self, log_factor: ArrayLike) -> NDArray[np.float64]:
        """The reference point's rate (um/h) at friction factors exp(``log_factor``): (F, depth), log
        rate linear in log friction between the tabulated factors, clamped to their range."""
        lf = np.atleast_1d(np.asarray(log_factor, dtype=float))
        if self.friction_factors.size == 1:
            return np.repeat(self.friction_rate_um_h, lf.size, axis=0)
        i0, f = _bracket(self.friction_factors, np.exp(lf))
        log_rate = np.log(self.friction_rate_um_h)
        return np.exp(log_rate[i0] * (1 - f)[:, None] + log_rate[i0 + 1] * f[:, None])

    def _corners(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """The four grid points around each operating point (flat speed x torque indices) and their
        weights: (points, 4) each. Bilinear in log speed and log torque (wear rates follow power
        laws of the load to first order), clamped to the grid's edges beyond it, where corners
        coincide."""
        speed = np.atleast_1d(np.asarray(speed_rpm, dtype=float))
        torque = np.atleast_1d(np.asarray(torque_nm, dtype=float))
        n_s, n_t = self.speed_rpm.size, self.torque_nm.size
        i0, fi = _bracket(self.speed_rpm, speed)
        j0, fj = _bracket(self.torque_nm, torque)
        i1, j1 = np.minimum(i0 + 1, n_s - 1), np.minimum(j0 + 1, n_t - 1)
        index = np.stack([i0 * n_t + j0, i0 * n_t + j1, i1 * n_t + j0, i1 * n_t + j1], axis=1)
        return index, np.stack([(1 - fi) * (1 - fj), (1 - fi) * fj, fi * (1 - fj), fi * fj], axis=1)

    @property
    def load_factors(self) -> NDArray[np.float64]:
        """rho(h, op) = g(h, op) / g_ref(h) at each grid point: (speed x torque, depth)."""
        return (self.rate_um_h / self.reference_rate_um_h[None, None, :]).reshape(-1, self.depth_um.size)

    def load_factor(self, speed_rpm: ArrayLike, torque_nm: ArrayLike) -> NDArray[np.float64]:
        """rho(h, op) for each operating point: (points, depth). Log rho bilinear in log speed and
        log torque: exact for a power law. (Linear rho, as before, overestimates between grid points:
        rho grows as about T^1.8 on the paper's gearbox, and the chord of that between 0.75 and 1
        times the nominal lies 3 % above it midway; over a +-25 % spectrum that made the integrated
        wear 2 % faster than simulate_wear's, benchmarks/RESULTS.md "Twin prognosis".)"""
        index, w = self._corners(speed_rpm, torque_nm)
        log_rho = np.log(self.load_factors)
        # the four corner rows gathered, not a dense (points, 15) weight matrix (11 of each row's
        # 15 weights zero) times the table: 30 instead of 47 ms for 10,000 points, most of it the exp
        out = w[:, :1] * log_rho[index[:, 0]]
        for k in range(1, 4):
            out += w[:, k:k + 1] * log_rho[index[:, k]]
        return np.exp(out, out=out)

    def to_arrays(self) -> dict[str, NDArray[np.float64]]:
        return {"depth_um": self.depth_um, "speed_rpm": self.speed_rpm, "torque_nm": self.torque_nm,
                "rate_um_h": self.rate_um_h, "member_fraction": self.member_fraction,
                "reference": np.asarray(self.reference, dtype=float), "friction_factors": self.friction_factors,
                "friction_rate_um_h": self.friction_rate_um_h}

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray[np.float64]]) -> WearRateTable:
        ref = np.asarray(arrays["reference"]).astype(int)
        friction = {k: np.asarray(arrays[k], float) for k in ("friction_factors", "friction_rate_um_h") if k in arrays}
        return cls(np.asarray(arrays["depth_um"], float), np.asarray(arrays["speed_rpm"], float),
                   np.asarray(arrays["torque_nm"], float), np.asarray(arrays["rate_um_h"], float),
                   np.asarray(arrays["member_fraction"], float), (int(ref[0]), int(ref[1])), **friction)


def _bracket(grid: NDArray[np.float64], x: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Lower index and fraction of ``x`` on ``grid`` in log space, clamped to the grid."""
    if grid.size == 1:
        return np.zeros(x.size, dtype=np.intp), np.zeros(x.size)
    lg = np.log(grid)
    lx = np.log(np.clip(x, grid[0], grid[-1]))
    i0 = np.clip(np.searchsorted(lg, lx, side="right") - 1, 0, grid.size - 2)
    return i0, np.clip((lx - lg[i0]) / (lg[i0 + 1] - lg[i0]), 0.0, 1.0)


@dataclass(frozen=True, slots=True)
class TableGrid:
    """Where the wear rate is tabulated: factors on the nominal speed and torque, the depth grid,
    and the hours each run is sampled at, each run stopping once past ``depth_max_um`` (one that stays
    shallower keeps its last rate beyond: wear slows with depth, so that errs towards an earlier limit).
    ``friction_factors``: factors on the friction coefficient at which the reference point is run
    again (one run each): the prognosis's friction dimension, +-3 prior sigma of 0.2 in log."""

    speed_factors: tuple[float, ...] = (0.75, 1.0, 1.25)
    torque_factors: tuple[float, ...] = (0.5, 0.75, 1.0, 1.25, 1.5)
    depth_max_um: float = 40.0
    depth_step_um: float = 0.25
    hours: tuple[float, ...] = tuple(float(h) for h in np.geomspace(2.0, 40000.0, 36))
    friction_factors: tuple[float, ...] = tuple(round(float(np.exp(x)), 6) for x in (-0.6, -0.3, 0.0, 0.3, 0.6))

    def __post_init__(self) -> None:
        for name in ("speed_factors", "torque_factors", "friction_factors"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.size < 1 or np.any(v <= 0) or np.any(np.diff(v) <= 0) or not np.any(np.isclose(v, 1.0)):
                raise SpecError(name, list(v), "must be increasing factors > 0 that include 1.0")
        if not (0 < self.depth_step_um < self.depth_max_um and math.isfinite(self.depth_max_um)):
            raise SpecError("depth_step_um", (self.depth_step_um, self.depth_max_um), "must be in (0, depth_max_um)")


def tabulate_wear_rate(geom: MeshGeometry, pair: GearPair, nominal: OperatingPoint, lubricant: Lubricant,
                       grid: TableGrid | None = None, settings: WearSettings | None = None) -> WearRateTable:
    """g(h_max, speed, torque) from one :func:`simulate_wear` run per grid point (with ``settings``;
    the wear coefficient is the twin's, s = 1)."""
    grid = grid or TableGrid()
    settings = settings or WearSettings()
    depth = np.arange(0.0, grid.depth_max_um + 0.5 * grid.depth_step_um, grid.depth_step_um)
    speeds = nominal.speed_rpm * np.asarray(grid.speed_factors)
    torques = nominal.torque_nm * np.asarray(grid.torque_factors)
    rate = np.empty((speeds.size, torques.size, depth.size))
    ref = (int(np.argmin(np.abs(np.asarray(grid.speed_factors) - 1))), int(np.argmin(np.abs(np.asarray(grid.torque_factors) - 1))))
    fraction = np.ones((2, depth.size))
    friction = np.asarray(grid.friction_factors, dtype=float)
    friction_rate = np.empty((friction.size, depth.size))
    for k, factor in enumerate(friction):
        if math.isclose(factor, 1.0):
            continue
        run = replace(settings, friction_coefficient=settings.friction_coefficient * float(factor))
        result = simulate_wear(geom, pair, nominal, lubricant, grid.hours, run, stop_depth_m=grid.depth_max_um * 1e-6)
        friction_rate[k] = _rate_on_grid(np.concatenate([[0.0], result.hours]), np.concatenate([[0.0], result.max_depth_m * 1e6]), depth)
    for i, n in enumerate(speeds):
        for j, torque in enumerate(torques):
            op = replace(nominal, speed_rpm=float(n), torque_nm=float(torque))
            result = simulate_wear(geom, pair, op, lubricant, grid.hours, settings, stop_depth_m=grid.depth_max_um * 1e-6)
            h = np.concatenate([[0.0], result.max_depth_m * 1e6])
            t = np.concatenate([[0.0], result.hours])
            rate[i, j] = _rate_on_grid(t, h, depth)
            if (i, j) == ref:
                fr = result.depth_m.reshape(result.hours.size, 2, -1).max(axis=2) / np.maximum(result.max_depth_m, 1e-30)[:, None]
                per_member = np.concatenate([fr[:1], fr])  # the shape of the first sample at 0 um
                for m in range(2):
                    fraction[m] = np.interp(depth, h, per_member[:, m])
    friction_rate[np.isclose(friction, 1.0)] = rate[ref]
    return WearRateTable(depth, speeds, torques, rate, fraction, ref, friction, friction_rate)


def _rate_on_grid(t_h: NDArray[np.float64], h_um: NDArray[np.float64], depth_um: NDArray[np.float64]) -> NDArray[np.float64]:
    """dh/dt at each grid depth from a run's (hours, depth) samples: the slope of each sample
    interval placed at its mid depth, interpolated; the last slope beyond the deepest sample."""
    keep = np.concatenate([[True], np.diff(h_um) > 0])
    t_h, h_um = t_h[keep], h_um[keep]
    slope = np.diff(h_um) / np.diff(t_h)
    mid = 0.5 * (h_um[1:] + h_um[:-1])
    return np.interp(depth_um, mid, slope)


def rate_clock(depth_um: NDArray[np.float64], rate_um_h: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hours to reach each depth of the uniform grid at the rate row(s) ``rate_um_h`` (trapezoid on 1/g)."""
    inv = 1.0 / rate_um_h
    step = depth_um[1] - depth_um[0]
    cum = np.cumsum(0.5 * (inv[..., 1:] + inv[..., :-1]) * step, axis=-1)
    return np.concatenate([np.zeros(cum.shape[:-1] + (1,)), cum], axis=-1)


def _reference_depth(table: WearRateTable, u_h: NDArray[np.float64], rate_um_h: NDArray[np.float64] | None = None
                     ) -> NDArray[np.float64]:
    """H_ref(u): the depth after ``u_h`` hours at the reference point (constant rate beyond the grid),
    at the reference rate row ``rate_um_h`` (default the twin's)."""
    rate = table.reference_rate_um_h if rate_um_h is None else rate_um_h
    clock = rate_clock(table.depth_um, rate)
    d = table.depth_um
    inside = np.interp(u_h, clock, d)
    beyond = d[-1] + (u_h - clock[-1]) * rate[-1]
    return np.where(u_h > clock[-1], beyond, inside)


def row_interp(rows: NDArray[np.float64], depth_um: NDArray[np.float64], h: NDArray[np.float64]) -> NDArray[np.float64]:
    """rows[j](h[..., j]) by linear interpolation on the uniform ``depth_um``, constant beyond it.
    ``rows`` is (M, D), ``h`` is (..., M)."""
    q = (h - depth_um[0]) / (depth_um[1] - depth_um[0])  # in grid steps
    last = rows.shape[1] - 1
    np.clip(q, 0.0, last, out=q)
    index, lo, out = np.empty(q.shape, dtype=np.intp), np.empty(q.shape), np.empty(q.shape)
    # in place where it can be, and values[1:] for the upper neighbours: the update runs this on
    # millions of points, and each pass and temporary array left out is a tenth of its time
    np.copyto(index, q, casting="unsafe")  # floor: q >= 0
    np.minimum(index, last - 1, out=index)
    q -= index  # the fraction
    index += np.arange(rows.shape[0]) * rows.shape[1]  # flat indices: np.take beats 2-D fancy indexing
    values = np.ascontiguousarray(rows).ravel()
    np.take(values, index, out=lo)
    np.take(values[1:], index, out=out)
    out -= lo
    out *= q
    out += lo
    return out


def integrate_segments(table: WearRateTable, durations_h: ArrayLike, load_factors: NDArray[np.float64],
                       scale: ArrayLike, reference_rate_um_h: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Depth (um) at the end of each of M consecutive segments from 0 h and 0 um, for each scale.

    ``durations_h`` (M,), ``load_factors`` (M, D) the rho rows of each segment's operating point,
    ``scale`` (S,): returns (S, M). ``reference_rate_um_h`` (D,): the reference point's rate row
    (another friction's, :meth:`WearRateTable.reference_rate_at_friction`; default the twin's).
    """
    dt = np.asarray(durations_h, dtype=float)
    s = np.atleast_1d(np.asarray(scale, dtype=float))[:, None]
    end = np.zeros((s.shape[0], dt.size))
    for _ in range(MIDPOINT_SWEEPS):
        start = np.concatenate([np.zeros((s.shape[0], 1)), end[:, :-1]], axis=1)
        rho = row_interp(load_factors, table.depth_um, 0.5 * (start + end))
        end = _reference_depth(table, np.cumsum(s * rho * dt[None, :], axis=1), reference_rate_um_h)
    return end


def depth_history_um(table: WearRateTable, hours: Sequence[float] | ArrayLike, speed_rpm: ArrayLike,
                     torque_nm: ArrayLike, scale: ArrayLike = 1.0) -> NDArray[np.float64]:
    """Maximum depth (um) at each of ``hours`` (increasing, from a new flank at 0 h), the point
    ``(speed_rpm[i], torque_nm[i])`` running from ``hours[i]`` to ``hours[i+1]`` (and the first one
    from 0 h): shape (scales, hours)."""
    t = np.asarray(hours, dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or t[0] < 0 or np.any(np.diff(t) < 0):
        raise SpecError("hours", t.tolist()[:10], "must be increasing finite values >= 0")
    rho = table.load_factor(speed_rpm, torque_nm)
    if rho.shape[0] != t.size:
        raise SpecError("speed_rpm/torque_nm", rho.shape[0], f"need one operating point per hour ({t.size})")
    # the segment ending at hours[k] ran at the point of record k-1 (the first at record 0's)
    ops = np.concatenate([[0], np.arange(t.size - 1)])
    return integrate_segments(table, np.diff(t, prepend=0.0), rho[ops], scale)
