"""One wear estimate from every sensor of a gearbox: one depth and one torque, shared by the channels.

Each channel c (a sensor position with its own twin curve, calibration and discrepancy, as
:func:`dsp.wear.estimate_wear` builds them for one channel) contributes its residuals
r_c(d, T) = log(A_c / g_c) - log C_c(d, T). The channels' residuals are stacked and fitted
together, with a covariance that is not block-diagonal:

    Sigma = D + U U^T + L L^T
    U: a column per alternative twin spanning every channel (one twin is wrong at every position at
       once: the alternative's predicted change per position), a column per baseline torque error
       spanning every calibrated channel (the baselines are the same records), and an uncalibrated
       channel's free gain in its own block;
    L: a column per harmonic index h, lambda_c sigma_model at channel c's h-th harmonic, with
       D_c reduced by lambda_c^2 sigma_model^2: the model error no alternative spans, correlated
       between channels as rho_cc' = lambda_c lambda_c' (a one-factor model);
    N: a column per harmonic index h, kappa_c s_ch (s_ch channel c's relative standard error at
       its h-th harmonic), with D_c reduced by kappa_c^2 s_ch^2: the measurement error the
       channels share (a speed or load wander within the record), kappa_c kappa_c' = q_cc'.

rho_cc' (between-channel correlation of the model error) cannot be estimated from one or two
baselines. One mesh force drives every position: a linear structure carries it to each sensor
through that sensor's own path, and the calibration divides the path out, so what is left of a
model error in a channel's calibrated change is the mesh force's error, the same at every
position; a position's own share is only how its path moves between the baselines' speed and the
record's and the friction force's part across the line of action. The twin witnesses this:
    rho_alt: the correlation, over alternatives, harmonics and depths, of the alternatives'
             predicted change at the two positions (how alike a model error moves both),
shrunk towards the prior of that argument,
    rho = (n_alt rho_alt + N_PRIOR RHO_PRIOR) / (n_alt + N_PRIOR),
clipped to [0, RHO_MAX]; lambda_c^2 the mean of channel c's rho with the others. A positive rho
makes the channels count as fewer witnesses than their number: the interval narrows less than
independent channels would make it.

q_cc' (between-channel correlation of the measurement error) is what the record's segments show:
the correlation of the segment-to-segment log-amplitude scatter of the two channels over their
common harmonics (noise is each channel's own, a wander within the record moves every position),
clipped to [0, RHO_MAX]; 0 where the segments are not known. The segments witness the
measurement, not the twin: they do not enter rho.

A channel the caller flags (flat, clipped), one without an estimate of its own, or one whose own
goodness of fit says the twin cannot explain it (p < GOF_ALPHA) is left out, with the reason.
With one channel left the answer is that channel's :func:`dsp.wear.estimate_wear`, unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from dsp.errors import DSPError
from dsp.marginal_chi2 import torque_depth_chi2
from dsp.wear import (BAND_LOGLIK_EXPONENT, DEFAULT_THRESHOLDS_UM, DEPTH_GRID_POINTS, DISCREPANCY_SCALE, GOF_LOG_MEDIAN, MODEL_SIGMA,
                      TORQUE_GRID_POINTS, TORQUE_UNCERTAINTY_PCT, UNCALIBRATED_GAIN_SIGMA, UNCALIBRATED_PATH_SIGMA,
                      Calibration, CurveArrays, OperatingPointFit, WearEstimate, _interpolation, _interval,
                      _on_depths, _plausible_models, band_probabilities, classify, estimate_wear, even_grid,
                      gof_p_value, loglik_grid)

#: Prior of the between-channel correlation of the model error and its weight (in witnesses): the
#: mesh force's error is common to every position once the calibration has divided each path out;
#: what a position keeps of its own (its path's move with the speed step between baseline and
#: record, the friction force across the line of action) is the smaller part (module docstring).
RHO_PRIOR = 0.9
N_PRIOR = 6.0
RHO_MAX = 0.95
#: A channel whose samples sit at its two extreme values this often is clipped (a saturated
#: amplifier or ADC); one whose spread is below FLAT_RELATIVE of its level is flat (a dead sensor).
CLIPPED_SHARE = 0.005
FLAT_RELATIVE = 1e-9


@dataclass(frozen=True, slots=True)
class ChannelHarmonics:
    """One channel's measured mesh harmonics and what its fit needs: ``curve`` the twin at its
    position, ``calibration`` its path (None: uncalibrated), ``mesh_hz`` the record's mesh
    frequency, ``segments`` (segments, harmonics) log amplitudes of the record's segments (None:
    not known), ``defect`` why the caller leaves it out (flat, clipped; None: none)."""

    name: str
    amplitude: NDArray[np.float64] | None
    stderr: NDArray[np.float64] | None
    curve: CurveArrays
    calibration: Calibration | None = None
    mesh_hz: float | None = None
    segments: NDArray[np.float64] | None = None
    defect: str | None = None


@dataclass(frozen=True, slots=True)
class JointWearEstimate:
    """The joint estimate (``estimate``), the ``channels`` it used, every channel's own estimate
    (``per_channel``: name -> estimate or None), those ``left_out`` with the reason, and the
    between-channel model-error ``correlation`` it assumed (used x used)."""

    estimate: WearEstimate
    channels: tuple[str, ...]
    per_channel: tuple[tuple[str, WearEstimate | None], ...]
    left_out: tuple[tuple[str, str], ...]
    correlation: NDArray[np.float64]


def channel_defect(signal: NDArray[np.float64]) -> str | None:
    """Why a vibration channel cannot be a sensor's reading: "flat" (no spread) or "clipped" (its
    extremes held for >= CLIPPED_SHARE of the samples); None when it may be."""
    x = np.asarray(signal, dtype=float)
    if x.size == 0 or not np.all(np.isfinite(x)):
        return "not finite"
    lo, hi = float(x.min()), float(x.max())
    if hi - lo <= FLAT_RELATIVE * max(abs(lo), abs(hi), 1e-300):
        return "flat"
    at_edge = np.count_nonzero(x == hi) + np.count_nonzero(x == lo)
    return "clipped" if at_edge >= CLIPPED_SHARE * x.size else None


def between_channel_correlation(deltas: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """rho (channels x channels) of the model error from the alternatives' predicted changes per
    channel (alternatives, harmonics, depths), shrunk to RHO_PRIOR (module docstring)."""
    n = len(deltas)
    rho = np.eye(n)
    for a in range(n):
        for b in range(a + 1, n):
            num, den = N_PRIOR * RHO_PRIOR, N_PRIOR
            k = min(deltas[a].shape[1], deltas[b].shape[1])
            x, y = deltas[a][:, :k].ravel(), deltas[b][:, :k].ravel()
            if x.size > 2 and np.std(x) > 0 and np.std(y) > 0:
                num += deltas[a].shape[0] * float(np.corrcoef(x, y)[0, 1])
                den += deltas[a].shape[0]
            rho[a, b] = rho[b, a] = float(np.clip(num / den, 0.0, RHO_MAX))
    return rho


def measurement_correlation(segments: Sequence[NDArray[np.float64] | None]) -> NDArray[np.float64]:
    """q (channels x channels) of the measurement error from the record's segments per channel
    (segments, harmonics) log amplitudes: their scatter's correlation over common harmonics, 0
    where a channel's segments are not known (module docstring)."""
    n = len(segments)
    q = np.eye(n)
    for a in range(n):
        for b in range(a + 1, n):
            sa, sb = segments[a], segments[b]
            if sa is None or sb is None or sa.shape[0] != sb.shape[0] or sa.shape[0] < 3:
                continue
            k = min(sa.shape[1], sb.shape[1])
            x = (sa[:, :k] - sa[:, :k].mean(axis=0)).ravel()
            y = (sb[:, :k] - sb[:, :k].mean(axis=0)).ravel()
            if np.std(x) > 0 and np.std(y) > 0:
                q[a, b] = q[b, a] = float(np.clip(np.corrcoef(x, y)[0, 1], 0.0, RHO_MAX))
    return q


@dataclass(frozen=True, slots=True)
class _Terms:
    """One channel's part of the joint fit, as :func:`dsp.wear.estimate_wear` forms it."""

    k: int
    amp: NDArray[np.float64]
    target: NDArray[np.float64]
    var: NDArray[np.float64]
    noise: NDArray[np.float64]  # (k,): the relative standard error of each harmonic
    on_grid: NDArray[np.float64]  # (T, k, G)
    nominal: NDArray[np.float64]  # (k, G)
    torque_columns: NDArray[np.float64] | None  # (k, baselines) or None (uncalibrated)
    deltas: NDArray[np.float64]  # (alternatives, k, G): the alternatives' discrepancy
    alt_on_grid: list[NDArray[np.float64]]
    gains: NDArray[np.float64] | None
    base: NDArray[np.float64] | None


def _terms(ch: ChannelHarmonics, grid: NDArray[np.float64], model_sigma: float) -> _Terms:
    curve, calibration, mesh_hz = ch.curve, ch.calibration, ch.mesh_hz
    k = min(curve.harmonics, np.asarray(ch.amplitude).size)
    if calibration is not None:
        k = min(k, calibration.covered_harmonics(mesh_hz))
    amp = np.asarray(ch.amplitude, dtype=float)[:k]
    err = np.asarray(ch.stderr, dtype=float)[:k]
    depth = np.asarray(curve.depth_um, dtype=float)
    _, table = curve.log_table()
    on_grid = _on_depths(table[:, :k], depth, grid)
    var = (err / amp) ** 2 + model_sigma**2
    nominal = _on_depths(np.log(np.asarray(curve.amplitudes, dtype=float))[:k], depth, grid)
    alt_on_grid = [] if curve.alternatives is None else \
        [_on_depths(a, depth, grid) for a in np.log(np.asarray(curve.alternatives, dtype=float))[:, :k]]
    base = gains = cols = None
    if calibration is not None:
        gains, gain_sigma, cols = calibration.at(mesh_hz, k)
        target = np.log(amp / gains)
        var = var + gain_sigma**2
        base = np.array([calibration.baseline_depth_um])
        twin_at_base = calibration.twin_log_amplitude
        same = twin_at_base is not None and curve.alternatives is not None and \
            calibration.twin_log_alternatives is not None and \
            calibration.twin_log_alternatives.shape[0] == np.asarray(curve.alternatives).shape[0]
        nominal_change = nominal - (twin_at_base[:k, None] if same else _on_depths(nominal, grid, base))
        deltas = [(a - (calibration.twin_log_alternatives[j, :k, None] if same else _on_depths(a, grid, base)))
                  - nominal_change for j, a in enumerate(alt_on_grid)]
    else:
        target = np.log(amp)
        var = var + UNCALIBRATED_PATH_SIGMA**2
        deltas = [a - nominal for a in alt_on_grid]
    return _Terms(k, amp, target, var, err / amp, on_grid, nominal, cols,
                  np.array(deltas) if deltas else np.zeros((0, k, grid.size)), alt_on_grid, gains, base)


def estimate_joint(channels: Sequence[ChannelHarmonics], *, torque_nm: float | None = None,
                   torque_uncertainty_pct: float = TORQUE_UNCERTAINTY_PCT,
                   thresholds_um: tuple[float, float, float] = DEFAULT_THRESHOLDS_UM,
                   wear_limit_um: float = DEFAULT_THRESHOLDS_UM[2], model_sigma: float = MODEL_SIGMA,
                   grid_points: int = DEPTH_GRID_POINTS) -> JointWearEstimate:
    """The joint estimate of ``channels`` (module docstring); DSPError when no channel gives one."""
    if not channels:
        raise DSPError("a joint wear estimate needs at least one channel")
    if len({c.name for c in channels}) != len(channels):
        raise DSPError(f"channel names {[c.name for c in channels]} must be distinct")
    per: list[tuple[str, WearEstimate | None]] = []
    left: list[tuple[str, str]] = []
    for ch in channels:
        est = None
        if ch.defect is None and ch.amplitude is not None and ch.stderr is not None:
            try:
                est = estimate_wear(np.asarray(ch.amplitude, float), np.asarray(ch.stderr, float), ch.curve,
                                    ch.calibration, torque_nm=torque_nm, torque_uncertainty_pct=torque_uncertainty_pct,
                                    mesh_hz=ch.mesh_hz, thresholds_um=thresholds_um, wear_limit_um=wear_limit_um,
                                    model_sigma=model_sigma, grid_points=grid_points)
            except DSPError as exc:
                left.append((ch.name, str(exc)))
        elif ch.defect is not None:
            left.append((ch.name, ch.defect))
        else:
            left.append((ch.name, "the gear mesh was not found in it"))
        per.append((ch.name, est))
    fitted = [(ch, est) for ch, (_, est) in zip(channels, per) if est is not None]
    if not fitted:
        raise DSPError("no channel gives a wear estimate: " + "; ".join(f"{n}: {why}" for n, why in left))
    explained = [(ch, est) for ch, est in fitted if not est.poor_fit]
    for ch, est in fitted:
        if est.poor_fit and explained:
            left.append((ch.name, f"the twin does not explain its harmonics (goodness of fit p = {est.gof_p_value:.1e})"))
    used = explained or fitted  # every channel unexplained: the joint fit says so itself
    if len(used) == 1:
        return JointWearEstimate(used[0][1], (used[0][0].name,), tuple(per), tuple(left), np.eye(1))
    joint, rho = _joint([ch for ch, _ in used], torque_nm, torque_uncertainty_pct, thresholds_um, wear_limit_um,
                        model_sigma, grid_points)
    return JointWearEstimate(joint, tuple(ch.name for ch, _ in used), tuple(per), tuple(left), rho)


def _joint(channels: Sequence[ChannelHarmonics], torque_nm: float | None, torque_uncertainty_pct: float,
           thresholds_um: tuple[float, float, float], wear_limit_um: float, model_sigma: float,
           grid_points: int) -> tuple[WearEstimate, NDArray[np.float64]]:
    curve = channels[0].curve
    depth = np.asarray(curve.depth_um, dtype=float)
    for ch in channels[1:]:
        if not np.array_equal(np.asarray(ch.curve.depth_um), depth) or \
                (ch.curve.torque_nm is None) != (curve.torque_nm is None) or \
                (curve.torque_nm is not None and not np.array_equal(ch.curve.torque_nm, curve.torque_nm)):
            raise DSPError(f"channel {ch.name!r}'s curve has other depths or torques than {channels[0].name!r}'s: "
                           "the positions of one gearbox come from the same solves")
    grid = even_grid(depth[0], depth[-1], grid_points)
    terms = [_terms(ch, grid, model_sigma) for ch in channels]
    rho = between_channel_correlation([t.deltas for t in terms])
    loading = np.sqrt(np.clip((rho.sum(axis=1) - 1) / (len(terms) - 1), 0.0, RHO_MAX))
    q = measurement_correlation([ch.segments for ch in channels])
    shared_noise = np.sqrt(np.clip((q.sum(axis=1) - 1) / (len(terms) - 1), 0.0, RHO_MAX))
    sizes = [t.k for t in terms]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    total = int(offsets[-1])
    target = np.concatenate([t.target for t in terms])
    # the correlated share of each channel's model and measurement error moves into the factor
    # columns (a harmonic index at least two channels hold)
    shared = np.array([sum(h < t.k for t in terms) > 1 for h in range(max(sizes))])
    var = np.concatenate([t.var - shared[:t.k] * ((loading[c] * model_sigma) ** 2 + (shared_noise[c] * t.noise) ** 2)
                          for c, t in enumerate(terms)])
    on_grid = np.concatenate([t.on_grid for t in terms], axis=1)  # (T, K, G)
    columns: list[NDArray[np.float64]] = []

    def spanning(parts: Sequence[NDArray[np.float64] | None]) -> NDArray[np.float64]:
        col = np.zeros((grid.size, total))
        for c, p in enumerate(parts):
            if p is not None:
                col[:, offsets[c]:offsets[c + 1]] = p
        return col

    calibrated = [t.torque_columns is not None for t in terms]
    baselines = {t.torque_columns.shape[1] for t in terms if t.torque_columns is not None}
    if len(baselines) == 1:  # the same baseline records: each one's torque error moves every channel
        for b in range(baselines.pop()):
            columns.append(spanning([None if t.torque_columns is None else np.broadcast_to(t.torque_columns[:, b], (grid.size, t.k))
                                     for t in terms]))
    else:
        for c, t in enumerate(terms):
            for b in range(0 if t.torque_columns is None else t.torque_columns.shape[1]):
                columns.append(spanning([np.broadcast_to(t.torque_columns[:, b], (grid.size, t.k)) if i == c else None
                                         for i in range(len(terms))]))
    for c, t in enumerate(terms):
        if not calibrated[c]:  # its own free gain
            columns.append(spanning([np.full((grid.size, t.k), UNCALIBRATED_GAIN_SIGMA) if i == c else None
                                     for i in range(len(terms))]))
    for j in range(min(t.deltas.shape[0] for t in terms)):
        columns.append(spanning([DISCREPANCY_SCALE * t.deltas[j].T for t in terms]))
    for h in np.flatnonzero(shared):
        col = np.zeros((grid.size, total))
        for c, t in enumerate(terms):
            if h < t.k:
                col[:, offsets[c] + h] = loading[c] * model_sigma
        columns.append(col)
        if np.any(shared_noise > 0):
            col = np.zeros((grid.size, total))
            for c, t in enumerate(terms):
                if h < t.k:
                    col[:, offsets[c] + h] = shared_noise[c] * t.noise[h]
            columns.append(col)
    lt_curve, _ = curve.log_table()
    if lt_curve.size > 1:
        lt = np.linspace(lt_curve[0], lt_curve[-1], TORQUE_GRID_POINTS)
        lo, w = _interpolation(lt, lt_curve)
    else:
        lt, lo, w = lt_curve, np.zeros(1, dtype=np.intp), np.zeros(1)
    hi = np.minimum(lo + 1, lt_curve.size - 1)
    chi2, given = torque_depth_chi2(target, on_grid, var, columns, lo, hi, w, lt, torque_nm, torque_uncertainty_pct)
    profile = chi2.min(axis=0)
    best = int(np.argmin(profile))
    best_m = int(np.argmin(chi2[:, best]))
    chi2_min = float(profile[best])
    dof = max(1, total - 1 - (1 if lt.size > 1 and not given else 0) - sum(not c for c in calibrated))
    statistic = chi2_min / dof
    scale = max(1.0, statistic / math.exp(GOF_LOG_MEDIAN))
    lo_i, hi_i = _interval(profile - chi2_min <= 3.84 * scale, best)
    t_lo, t_hi = _interval(chi2.min(axis=1) - chi2_min <= 3.84 * scale, best_m)
    source = "given" if torque_nm is not None else "fitted"
    if math.isfinite(lt[best_m]):
        op = OperatingPointFit(float(math.exp(lt[best_m])), (float(math.exp(lt[t_lo])), float(math.exp(lt[t_hi]))),
                               source, lt.size > 1 and best_m in (0, lt.size - 1))
    else:
        op = OperatingPointFit(float("nan"), (float("nan"), float("nan")), source)
    scaled = -0.5 * (profile - chi2_min) / scale
    stored_grid = loglik_grid(float(depth[-1]))
    loglik = np.interp(stored_grid, grid, scaled)
    loglik = loglik - loglik.max()
    d = float(grid[best])
    # what a page shows per harmonic: the first channel's, at the joint depth and torque
    first = terms[0]
    fitted = first.on_grid[lo[best_m]] * (1 - w[best_m]) + first.on_grid[hi[best_m]] * w[best_m]
    expected = np.exp(fitted[:, best])
    if first.gains is not None:
        measured = first.amp / first.gains
    else:
        measured = first.amp / math.exp(float(np.sum((first.target - fitted[:, best]) / first.var) / np.sum(1 / first.var)))
    labels, plausible = _plausible_models(curve, first.target, first.var, fitted, first.nominal, first.alt_on_grid,
                                          grid, first.base, scale)
    estimate = WearEstimate(d, (float(grid[lo_i]), float(grid[hi_i])), float(np.interp(d, depth, curve.hours)),
                            classify(d, thresholds_um), all(calibrated), float(math.sqrt(chi2_min / total)), expected,
                            measured, best in (0, grid.size - 1), chi2_min, op, statistic,
                            gof_p_value(statistic, all(calibrated)), loglik, stored_grid,
                            band_probabilities(stored_grid, BAND_LOGLIK_EXPONENT * loglik, thresholds_um, wear_limit_um),
                            hi_i == grid.size - 1,
                            labels, plausible)
    return estimate, rho
