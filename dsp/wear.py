"""Wear estimate by matching measured mesh harmonics against a twin curve.

The curve arrives as plain arrays (:class:`CurveArrays`): wear depth (um) -> expected sensor
amplitude per harmonic, over a torque axis (the operating point is a nuisance of the fit). The
transfer path between gear and sensor is unknown, so an asset is calibrated from baseline records
at a known wear state, each against the curve at its own torque: the gains are the path and
nothing else (measured over expected, geometric mean over baselines), tied to frequency (the
baseline's harmonic frequencies), so a record at another speed reads the path where its harmonics
fall. The fit works in log amplitude over a depth x torque grid:

    r_k(d, T) = log(A_k / g_k) - log C_k(d, T)
    chi^2(d, T) = r^T Sigma^-1 r + ((log T - log T0) / sigma_T)^2      (the prior: given torque)
    Sigma = D + U U^T,   D_kk = (stderr_k / A_k)^2 + sigma_gain,k^2 + sigma_reading,k^2 + sigma_model^2

``U`` is the model discrepancy: a column per alternative twin (the uncertain parameters at the
ends of their ranges, each end two standard deviations away: scale 1/2 per end), the change of
log amplitude from the baseline's state (its depth, on the twin at its own speed) to the record's
(d, on the twin at the record's speed) that the alternative predicts beyond the nominal twin: a
machine whose resonances are not the twin's also responds otherwise to a change of speed. Harmonics
that move together under a parameter change count as one witness there, not as many (Woodbury's
identity keeps the solve at J x J per depth). sigma_reading: a record at another speed reads the
baselines' gains at other frequencies, and whether a gain belongs to the frequency (the path) or
to the harmonic (the twin's error of that harmonic's excitation) is unknown; half the difference
of the two readings is one standard deviation. Torque is profiled out (``operating_point``
reports its fit); the 95 % depth interval is {d : chi^2_prof(d) - chi^2_min <= 3.84 s^2},
s^2 = max(1, r / r_typical) with r = chi^2_min / dof and r_typical the median of its reference
distribution (a Birge ratio against a typical machine's fit).
Goodness of fit: r against its reference distribution, found by simulating records of machines the
twin claims to cover (``GOF_LOG_MEDIAN``, ``GOF_LOG_SIGMA``; r is not chi^2(dof) / dof because the
per-harmonic standard errors are conservative and no machine is the twin); a record with a p-value
below ``GOF_ALPHA`` is one the twin cannot explain at any admissible torque.
Without calibration the overall gain is a free parameter (a broad column of U) and each harmonic
carries the path's unknown per-harmonic gain (``UNCALIBRATED_PATH_SIGMA``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from dsp.errors import DSPError
from dsp.marginal_chi2 import torque_depth_chi2

#: Relative model error per harmonic assumed in every fit, beyond the alternatives' correlated
#: discrepancy: what no alternative twin spans (masses, lubricant, their combinations). Chosen on
#: the continuous mismatch of seed set 17 (benchmarks/bench_closed_loop.py --mismatch; 0.05-0.2
#: tried, 0.12 the narrowest intervals that cover) and checked on seed set 18 (docs/model.md).
MODEL_SIGMA = 0.12
#: Spread of an unknown transfer path's per-harmonic gain (log-normal sigma), used uncalibrated.
UNCALIBRATED_PATH_SIGMA = 0.5
#: Prior width of the overall log gain without calibration: wide enough to leave it free.
UNCALIBRATED_GAIN_SIGMA = 5.0
#: Each alternative twin sits at one end of its parameter's plausible range, taken as a 95 % range:
#: two standard deviations from the nominal (a column of U per end).
DISCREPANCY_SCALE = 0.5
#: The standard deviation of a gain read at another frequency, as a share of the difference
#: between its reading by frequency and by harmonic index (module docstring).
PATH_READING_SHARE = 0.5
#: Default uncertainty of a given torque (percent), and of a baseline's torque when none is given
#: (it is then taken as the curve's nominal).
TORQUE_UNCERTAINTY_PCT = 5.0
BASELINE_TORQUE_UNCERTAINTY_PCT = 10.0
#: The reference distribution of the goodness-of-fit statistic r = chi^2_min / dof: log r ~
#: N(GOF_LOG_MEDIAN, GOF_LOG_SIGMA), fitted to simulated records of machines the twin claims to
#: cover (benchmarks/bench_closed_loop.py --mismatch, the continuous mismatch of seed set 17: 40
#: records, r 0.21-1.21; seed set 18: median log r -0.85, r at most 0.94). Not chi^2(dof): the
#: per-harmonic standard errors are conservative and a real machine is never the twin. A fit
#: worse than the median widens the interval by the ratio.
GOF_LOG_MEDIAN = -0.832
GOF_LOG_SIGMA = 0.37
#: The same reference without a calibration, where the path's unknown per-harmonic gains dominate
#: (the uncalibrated fits of the same 40 records: r 0.45-7.9; seed set 18: median log r 0.73).
#: The interval is still widened against the calibrated median: an uncalibrated fit is that much
#: less certain.
GOF_UNCALIBRATED_LOG_MEDIAN = 0.796
GOF_UNCALIBRATED_LOG_SIGMA = 0.595
#: A fit with a p-value below this is a record the twin does not explain.
GOF_ALPHA = 1e-3
def even_grid(lo: float, hi: float, n: int) -> NDArray[np.float64]:
    """``n`` evenly spaced points from ``lo`` to ``hi``, each ``lo + (hi - lo) i / (n - 1)`` (one
    rounding for short-decimal ends: the depth 11.6 um, where ``np.linspace``'s ``lo + i step``
    carries the step's error into 11.600000000000001, an interval end every output then shows)."""
    return lo + (hi - lo) * np.arange(n, dtype=np.float64) / (n - 1)


#: The depth grid of every stored likelihood profile runs from 0 to its curve's end in steps of
#: LOGLIK_STEP_UM (a whole multiple of it past LOGLIK_MAX_POINTS points): profiles of one asset share
#: it, so later estimates (the tracked one, the prognosis) combine analyses without re-reading records,
#: and a profile of a shorter curve is the head of a longer one's.
LOGLIK_STEP_UM = 0.1
LOGLIK_MAX_POINTS = 601
#: Below this probability of its most probable band an estimate's state is ``uninformative``:
#: the largest cut-off that names the true band in >= 90 % of the rest and leaves at most one record
#: in nine (one to spare) uninformative on seed set 23 of benchmarks/bench_closed_loop.py --bands
#: (runs of the paper's gearbox 0 h to the wear limit; 0.4-0.7 meet the targets there), checked on
#: seed set 24 (benchmarks/RESULTS.md).
STATE_MIN_PROBABILITY = 0.65
#: The bands integrate the profile likelihood raised to this power (a tempered likelihood; the
#: interval keeps it untempered): 1, the best Brier score of the named band's probability on
#: calibration seed set 26 of benchmarks/bench_closed_loop.py --bands (0.5-3 tried), checked on set 27.
#: The width is right on average over machines; a machine's mismatch biases all its estimates one
#: way, so a few machines scatter a bin's share past its binomial interval (docs/model.md).
BAND_LOGLIK_EXPONENT = 1.0
DEPTH_GRID_POINTS = 401
TORQUE_GRID_POINTS = 33
#: Default state thresholds on the wear depth (um): a convention of gearwatch, not a standard.
DEFAULT_THRESHOLDS_UM = (5.0, 10.0, 20.0)
STATES = ("healthy", "mild", "moderate", "severe")


@dataclass(frozen=True, slots=True)
class CurveArrays:
    """A twin curve as arrays: ``depth_um`` (states,), ``hours`` (states,), ``amplitudes``
    (harmonics, states) in the sensor's unit at the nominal torque ``nominal_torque_nm``;
    ``alternatives`` (twins, harmonics, states) the alternative twins there. ``torque_nm`` (T,)
    with ``torque_amplitudes`` (T, harmonics, states): the nominal twin over the torque range the
    fit may use (without them the torque is known). ``mesh_hz``: the curve's mesh frequency;
    ``end_reason`` why its deepest state is its last (e.g. "1.5 x wear limit"). ``position``: the
    sensor position it holds; ``more``: the curves of further positions from the same solves."""

    depth_um: NDArray[np.float64]
    hours: NDArray[np.float64]
    amplitudes: NDArray[np.float64]
    alternatives: NDArray[np.float64] | None = None
    alternative_labels: tuple[str, ...] = ()
    torque_nm: NDArray[np.float64] | None = None
    torque_amplitudes: NDArray[np.float64] | None = None
    nominal_torque_nm: float = float("nan")
    mesh_hz: float = float("nan")
    end_reason: str = ""
    position: str = "driven_y"
    more: tuple[CurveArrays, ...] = ()

    def __post_init__(self) -> None:
        d = np.asarray(self.depth_um, dtype=float)
        a = np.asarray(self.amplitudes, dtype=float)
        if d.ndim != 1 or d.size < 2 or np.any(np.diff(d) <= 0):
            raise DSPError(f"curve depths {d.tolist()} must be >= 2 increasing values")
        if a.ndim != 2 or a.shape[1] != d.size:
            raise DSPError(f"curve amplitudes of shape {a.shape} must be (harmonics, {d.size})")
        if np.any(~np.isfinite(a)) or np.any(a <= 0):
            raise DSPError("curve amplitudes must be finite and > 0")
        if self.alternatives is not None:
            alt = np.asarray(self.alternatives, dtype=float)
            if alt.ndim != 3 or alt.shape[1:] != a.shape or np.any(~np.isfinite(alt)) or np.any(alt <= 0):
                raise DSPError(f"curve alternatives of shape {alt.shape} must be (n, {a.shape[0]}, {a.shape[1]}), finite, > 0")
        if (self.torque_nm is None) != (self.torque_amplitudes is None):
            raise DSPError("a curve's torque axis needs both torque_nm and torque_amplitudes")
        if self.torque_nm is not None:
            t = np.asarray(self.torque_nm, dtype=float)
            ta = np.asarray(self.torque_amplitudes, dtype=float)
            if t.ndim != 1 or t.size < 2 or np.any(~np.isfinite(t)) or np.any(t <= 0) or np.any(np.diff(t) <= 0):
                raise DSPError(f"curve torques {t.tolist()} must be >= 2 increasing positive values")
            if ta.shape != (t.size, *a.shape) or np.any(~np.isfinite(ta)) or np.any(ta <= 0):
                raise DSPError(f"curve torque amplitudes of shape {ta.shape} must be ({t.size}, {a.shape[0]}, "
                               f"{a.shape[1]}), finite, > 0")
            if not (math.isfinite(self.nominal_torque_nm) and t[0] <= self.nominal_torque_nm <= t[-1]):
                raise DSPError(f"the nominal torque {self.nominal_torque_nm!r} N m must lie in the curve's "
                               f"torque range {t[0]:g}-{t[-1]:g} N m")

    @property
    def harmonics(self) -> int:
        return int(np.asarray(self.amplitudes).shape[0])

    @property
    def positions(self) -> tuple[str, ...]:
        return (self.position, *[c.position for c in self.more])

    def for_position(self, position: str) -> CurveArrays:
        """The curve of one of its positions (DSPError naming the ones it holds otherwise)."""
        for c in (self, *self.more):
            if c.position == position:
                return c
        raise DSPError(f"the curve holds no sensor at {position!r}; it holds {', '.join(self.positions)}")

    @property
    def depth_end_um(self) -> float:
        return float(np.asarray(self.depth_um)[-1])

    @property
    def torque_range_nm(self) -> tuple[float, float] | None:
        return None if self.torque_nm is None else (float(self.torque_nm[0]), float(self.torque_nm[-1]))

    def log_table(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(log torques (T,), log amplitudes (T, harmonics, states)); T = 1 (the nominal torque, or
        nan when the curve has none) without a torque axis."""
        if self.torque_nm is None:
            return np.array([math.log(self.nominal_torque_nm) if self.nominal_torque_nm > 0 else math.nan]), \
                np.log(np.asarray(self.amplitudes, dtype=float))[None]
        return np.log(np.asarray(self.torque_nm, dtype=float)), np.log(np.asarray(self.torque_amplitudes, dtype=float))

    def at(self, depth_um: float, torque_nm: float | None = None) -> NDArray[np.float64]:
        """Amplitudes at a depth (linear in log amplitude) and a torque (linear in log amplitude over
        log torque, clamped to the axis; default the nominal)."""
        lt, table = self.log_table()
        i, w = _interpolation(np.atleast_1d(float(depth_um)), np.asarray(self.depth_um, dtype=float))
        at_depth = table[:, :, i[0]] * (1 - w[0]) + table[:, :, i[0] + 1] * w[0]  # (T, harmonics)
        if lt.size == 1 or torque_nm is None:
            return np.exp(at_depth[0] if lt.size == 1 else _at_log_torque(at_depth, lt, math.log(self.nominal_torque_nm)))
        return np.exp(_at_log_torque(at_depth, lt, math.log(torque_nm)))


def _at_log_torque(values: NDArray[np.float64], log_torques: NDArray[np.float64], log_t: float) -> NDArray[np.float64]:
    j, w = _interpolation(np.atleast_1d(log_t), log_torques)
    return values[j[0]] * (1 - w[0]) + values[j[0] + 1] * w[0]


@dataclass(frozen=True, slots=True)
class BaselineHarmonics:
    """One baseline record's mesh harmonics (``amplitude``, ``stderr``) and its operating point:
    ``torque_nm`` (None: unknown, taken as the curve's nominal), ``mesh_hz`` (None: the gains
    are by harmonic index) and ``curve``, the twin at its own speed (None: the curve it is
    calibrated on)."""

    amplitude: NDArray[np.float64]
    stderr: NDArray[np.float64]
    torque_nm: float | None = None
    mesh_hz: float | None = None
    curve: CurveArrays | None = None


@dataclass(frozen=True, slots=True)
class Calibration:
    """The transfer path from baselines at ``baseline_depth_um``: per-harmonic gains (measured over
    the curve at each baseline's own torque) and their independent log uncertainty, at the harmonic
    frequencies k x ``mesh_hz`` (nan: the gains are by harmonic index). ``torque_columns`` (harmonics,
    baselines): the correlated part, how an error of each baseline's torque moves every gain at once.
    ``twin_log_amplitude`` (harmonics,) and ``twin_log_alternatives`` (alternatives, harmonics): the
    log amplitudes of the nominal and the alternative twins at the baselines' state, on the curve
    they were calibrated on (its speed, its nominal torque), by harmonic index."""

    gains: NDArray[np.float64]
    log_sigma: NDArray[np.float64]
    baseline_depth_um: float
    baselines: int
    mesh_hz: float = float("nan")
    torque_columns: NDArray[np.float64] | None = None
    twin_log_amplitude: NDArray[np.float64] | None = None
    twin_log_alternatives: NDArray[np.float64] | None = None

    def _by_frequency(self, mesh_hz: float | None) -> bool:
        """Whether the gains are read by frequency for a mesh at ``mesh_hz`` (else by index)."""
        return mesh_hz is not None and math.isfinite(self.mesh_hz) and math.isfinite(mesh_hz) and mesh_hz > 0

    def covered_harmonics(self, mesh_hz: float | None) -> int:
        """How many harmonics of a mesh at ``mesh_hz`` lie within the baselines' harmonic frequencies."""
        if not self._by_frequency(mesh_hz):
            return int(self.gains.size)
        return int(min(self.gains.size, math.floor(self.gains.size * self.mesh_hz / mesh_hz * (1 + 1e-9))))

    def at(self, mesh_hz: float | None, harmonics: int
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(gains, log sigma, torque columns (harmonics, baselines)) of the first ``harmonics``
        harmonics of a mesh at ``mesh_hz``: the path read at their frequencies, interpolated in log
        gain between the baseline's harmonics (with an interpolation error growing with the gain
        step between neighbours, and ``PATH_READING_SHARE`` of the difference from the gain of the
        same harmonic index)."""
        k = harmonics
        if self.gains.size < k:
            raise DSPError(f"the calibration has {self.gains.size} harmonics, the fit needs {k}")
        cols = np.zeros((self.gains.size, 0)) if self.torque_columns is None else np.asarray(self.torque_columns)
        if not self._by_frequency(mesh_hz):
            return self.gains[:k], self.log_sigma[:k], cols[:k]
        i, w = _interpolation(np.arange(1, k + 1) * mesh_hz, np.arange(1, self.gains.size + 1) * self.mesh_hz)
        lg = np.log(self.gains)
        read = lg[i] * (1 - w) + lg[i + 1] * w
        sigma = np.sqrt((self.log_sigma[i] * (1 - w)) ** 2 + (self.log_sigma[i + 1] * w) ** 2
                        + (np.abs(lg[i + 1] - lg[i]) * np.minimum(w, 1 - w)) ** 2
                        + (PATH_READING_SHARE * (read - lg[:k])) ** 2)
        gains = np.exp(read)
        return gains, sigma, cols[i] * (1 - w)[:, None] + cols[i + 1] * w[:, None]


def calibrate(measured: Sequence[BaselineHarmonics], curve: CurveArrays, baseline_depth_um: float = 0.0) -> Calibration:
    """The path from one or more baselines at a known depth, each against the twin at its own speed
    (its ``curve``, else ``curve``) and its own torque (a torque not given: the nominal,
    +- ``BASELINE_TORQUE_UNCERTAINTY_PCT``)."""
    if not measured:
        raise DSPError("calibration needs at least one baseline record")
    if not curve.depth_um[0] <= baseline_depth_um <= curve.depth_um[-1]:
        raise DSPError(f"baseline depth {baseline_depth_um} um is outside the curve's range "
                       f"{curve.depth_um[0]:g}-{curve.depth_um[-1]:g} um")
    twins = [b.curve if b.curve is not None else curve for b in measured]
    k = min(min(c.harmonics for c in twins), min(np.asarray(b.amplitude).size for b in measured))
    if len({None if c.alternatives is None else np.asarray(c.alternatives).shape[0] for c in twins}) > 1:
        raise DSPError("the baselines' curves must have the same alternative twins")
    meshes = [b.mesh_hz for b in measured if b.mesh_hz is not None and math.isfinite(b.mesh_hz) and b.mesh_hz > 0]
    ref_hz = float(np.mean(meshes)) if len(meshes) == len(measured) else float("nan")
    logs, var, cols = [], [], []
    for b, twin in zip(measured, twins):
        amp, err = np.asarray(b.amplitude, float)[:k], np.asarray(b.stderr, float)[:k]
        if np.any(~np.isfinite(amp)) or np.any(amp <= 0):
            raise DSPError("a baseline has a zero harmonic amplitude: it cannot calibrate that harmonic")
        torque = b.torque_nm if b.torque_nm is not None else twin.nominal_torque_nm
        pct = TORQUE_UNCERTAINTY_PCT if b.torque_nm is not None else BASELINE_TORQUE_UNCERTAINTY_PCT
        lg = np.log(amp) - np.log(twin.at(baseline_depth_um, torque if math.isfinite(torque) else None)[:k])
        v = (err / amp) ** 2
        col = _torque_column(twin, baseline_depth_um, torque, pct)[:k]
        if math.isfinite(ref_hz):  # onto the common frequencies of the baselines' harmonics
            i, w = _interpolation(np.arange(1, k + 1) * ref_hz, np.arange(1, k + 1) * float(b.mesh_hz))
            lg, v, col = (x[i] * (1 - w) + x[i + 1] * w for x in (lg, v, col))
        logs.append(lg)
        var.append(v)
        cols.append(col)
    logs_a, var_a = np.array(logs), np.array(var)
    n = len(measured)
    spread = logs_a.var(axis=0, ddof=1) if n > 1 else np.zeros(k)
    sigma = np.sqrt(var_a.mean(axis=0) / n + spread / n)
    # the twins' state at the baselines (their speeds, the nominal torque), averaged as the gains are
    base = np.array([float(baseline_depth_um)])
    nominal = np.mean([_on_depths(np.log(np.asarray(c.amplitudes, dtype=float))[:k], np.asarray(c.depth_um, dtype=float), base)[:, 0]
                       for c in twins], axis=0)
    alternatives = None if twins[0].alternatives is None else np.mean(
        [_on_depths(np.log(np.asarray(c.alternatives, dtype=float))[:, :k], np.asarray(c.depth_um, dtype=float), base)[..., 0] for c in twins], axis=0)
    # each baseline's torque error moves all its gains together: a column each, weighted 1/n as the
    # mean of the baselines' log gains weighs it
    return Calibration(np.exp(logs_a.mean(axis=0)), sigma, float(baseline_depth_um), n, ref_hz,
                       np.stack(cols, axis=1) / n, nominal, alternatives)


def _torque_column(curve: CurveArrays, depth_um: float, torque_nm: float, pct: float) -> NDArray[np.float64]:
    """How the log amplitudes move with a torque known to +- ``pct``: one standard deviation of log
    torque times the slope d log C_k / d log T (first order)."""
    if curve.torque_nm is None or not math.isfinite(torque_nm):
        return np.zeros(curve.harmonics)
    step = math.log1p(pct / 100)
    lo, hi = max(torque_nm * math.exp(-step), curve.torque_nm[0]), min(torque_nm * math.exp(step), curve.torque_nm[-1])
    if hi <= lo:
        return np.zeros(curve.harmonics)
    slope = (np.log(curve.at(depth_um, hi)) - np.log(curve.at(depth_um, lo))) / math.log(hi / lo)
    return slope * step


@dataclass(frozen=True, slots=True)
class OperatingPointFit:
    """The record's torque: ``torque_nm`` with ``torque_ci95_nm``; ``source`` "given" (a prior
    from the record) or "fitted" (from the vibration alone, over the curve's torque range)."""

    torque_nm: float
    torque_ci95_nm: tuple[float, float]
    source: str
    at_range_edge: bool = False


@dataclass(frozen=True, slots=True)
class WearEstimate:
    """The estimate: ``depth_um`` with ``ci95_um`` (lo, hi); ``hours_equivalent`` at the curve's
    reference condition; ``state``; ``fit_residual`` (RMS of the normalised residuals);
    ``expected``/``measured`` per harmonic (measured divided by the calibration gains);
    ``at_range_edge`` where the best fit sits at an end of the curve; ``operating_point`` the
    fitted torque; ``gof_statistic`` (chi^2 / dof) with ``gof_p_value`` against its reference;
    ``loglik`` the profile log-likelihood on ``loglik_depth_um`` (:func:`loglik_grid`, 0 at its
    maximum); ``bands`` the bands' probabilities from it, tempered by :data:`BAND_LOGLIK_EXPONENT`;
    ``beyond_curve`` where the interval reaches the curve's deep end (the truth may lie past it: the
    interval's top is the curve's end)."""

    depth_um: float
    ci95_um: tuple[float, float]
    hours_equivalent: float
    state: str
    calibrated: bool
    fit_residual: float
    expected: NDArray[np.float64]
    measured: NDArray[np.float64]
    at_range_edge: bool
    chi2: float
    operating_point: OperatingPointFit
    gof_statistic: float
    gof_p_value: float
    loglik: NDArray[np.float64]
    loglik_depth_um: NDArray[np.float64]
    bands: Bands
    beyond_curve: bool
    model: str = "nominal"
    plausible_models: tuple[str, ...] = ("nominal",)

    @property
    def poor_fit(self) -> bool:
        return self.gof_p_value < GOF_ALPHA


def loglik_grid(end_um: float) -> NDArray[np.float64]:
    """The likelihood profile's depth grid of a curve ending at ``end_um`` (um): 0 to at most the
    end, step :data:`LOGLIK_STEP_UM` (or a whole multiple of it, to stay within
    :data:`LOGLIK_MAX_POINTS` points)."""
    if not (math.isfinite(end_um) and end_um > 0):
        raise DSPError(f"curve end {end_um!r} um must be a positive number")
    step = LOGLIK_STEP_UM * max(1, math.ceil(end_um / LOGLIK_STEP_UM / (LOGLIK_MAX_POINTS - 1) - 1e-9))
    return np.round(np.arange(int(math.floor(end_um / step + 1e-9)) + 1) * step, 10)


@dataclass(frozen=True, slots=True)
class Bands:
    """How probable each band is (``probabilities`` over :data:`STATES`, summing to 1) and that the
    depth exceeds the wear limit (``p_over_limit``), from a likelihood profile under a flat prior."""

    probabilities: tuple[float, float, float, float]
    p_over_limit: float

    @property
    def state(self) -> str:
        return STATES[int(np.argmax(self.probabilities))]

    @property
    def state_probability(self) -> float:
        return float(max(self.probabilities))

    def as_dict(self) -> dict[str, float]:
        return dict(zip(STATES, self.probabilities))


def band_probabilities(depth_um: NDArray[np.float64], loglik: NDArray[np.float64],
                       thresholds_um: tuple[float, float, float] = DEFAULT_THRESHOLDS_UM,
                       wear_limit_um: float = DEFAULT_THRESHOLDS_UM[2]) -> Bands:
    """The bands' probabilities of a profile log-likelihood ``loglik`` on ``depth_um`` under a flat
    prior on the curve's span: the likelihood (linear between grid points) integrated over each band
    (split exactly at the thresholds and the limit) and normalised."""
    a, b, c = thresholds_um
    if not a < b < c:
        raise DSPError(f"state thresholds {thresholds_um} must increase")
    if not (math.isfinite(wear_limit_um) and wear_limit_um > 0):
        raise DSPError(f"wear limit {wear_limit_um!r} um must be a positive number")
    d = np.asarray(depth_um, dtype=float)
    ll = np.asarray(loglik, dtype=float)
    if d.ndim != 1 or d.size < 2 or ll.shape != d.shape or np.any(np.diff(d) <= 0) or not np.all(np.isfinite(ll)):
        raise DSPError(f"a likelihood profile needs >= 2 increasing depths and as many finite values, "
                       f"got {d.shape}, {ll.shape}")
    cuts = np.array([a, b, c, wear_limit_um])
    x = np.union1d(d, cuts[(cuts > d[0]) & (cuts < d[-1])])
    y = np.interp(x, d, np.exp(ll - ll.max()))
    cell = 0.5 * (y[1:] + y[:-1]) * np.diff(x)  # trapezoids, each inside one band
    mid = 0.5 * (x[1:] + x[:-1])
    total = cell.sum()
    band = np.searchsorted(cuts[:3], mid, side="right")
    probs = np.bincount(band, weights=cell, minlength=4) / total
    return Bands(tuple(float(p) for p in probs), float(cell[mid > wear_limit_um].sum() / total))


def classify(depth_um: float, thresholds_um: tuple[float, float, float] = DEFAULT_THRESHOLDS_UM) -> str:
    """healthy / mild / moderate / severe by the thresholds (default below 5 / 10 / 20 um and above)."""
    a, b, c = thresholds_um
    if not a < b < c:
        raise DSPError(f"state thresholds {thresholds_um} must increase")
    return STATES[int(np.searchsorted([a, b, c], depth_um, side="right"))]


def _interpolation(x: NDArray[np.float64], xp: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Left indices and weights of linear interpolation at ``x`` in increasing ``xp`` (clamped to its
    ends, as numpy.interp): one computation serves every harmonic row."""
    x = np.clip(x, xp[0], xp[-1])
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, xp.size - 2)
    return i, (x - xp[i]) / (xp[i + 1] - xp[i])


def _on_depths(log_amplitudes: NDArray[np.float64], depth_um: NDArray[np.float64], grid: NDArray[np.float64]) -> NDArray[np.float64]:
    """Log amplitudes (..., states) interpolated onto the depth grid: (..., grid)."""
    i, w = _interpolation(grid, depth_um)
    return log_amplitudes[..., i] * (1 - w) + log_amplitudes[..., i + 1] * w


def _interval(within: NDArray[np.bool_], best: int) -> tuple[int, int]:
    """The connected run of ``within`` around ``best``, or the whole plausible span when there are
    several minima."""
    lo = hi = best
    while lo > 0 and within[lo - 1]:
        lo -= 1
    while hi < within.size - 1 and within[hi + 1]:
        hi += 1
    inside = np.flatnonzero(within)
    if inside.size and not (inside[0] >= lo and inside[-1] <= hi):
        lo, hi = int(inside[0]), int(inside[-1])
    return lo, hi


def estimate_wear(amplitudes: NDArray[np.float64], stderr: NDArray[np.float64], curve: CurveArrays,
                  calibration: Calibration | None = None, *, torque_nm: float | None = None,
                  torque_uncertainty_pct: float = TORQUE_UNCERTAINTY_PCT, mesh_hz: float | None = None,
                  thresholds_um: tuple[float, float, float] = DEFAULT_THRESHOLDS_UM,
                  wear_limit_um: float = DEFAULT_THRESHOLDS_UM[2],
                  model_sigma: float = MODEL_SIGMA, grid_points: int = DEPTH_GRID_POINTS) -> WearEstimate:
    """Best-fitting wear depth and its 95 % interval with the torque profiled out and the model
    discrepancy of the alternative twins as a correlated error (module docstring). ``torque_nm``:
    the record's torque when known (a prior, +- ``torque_uncertainty_pct``); ``mesh_hz``: the
    record's measured mesh frequency (where its harmonics read the calibrated path);
    ``wear_limit_um`` the limit whose probability of being exceeded the estimate states."""
    if torque_nm is not None and not (math.isfinite(torque_nm) and torque_nm > 0):
        raise DSPError(f"torque {torque_nm!r} N m must be a positive number")
    if not (math.isfinite(torque_uncertainty_pct) and 0 < torque_uncertainty_pct < 100):
        raise DSPError(f"torque uncertainty {torque_uncertainty_pct!r} % must be between 0 and 100")
    k = min(curve.harmonics, np.asarray(amplitudes).size)
    if calibration is not None:  # only harmonics whose frequencies the baselines' path covers
        k = min(k, calibration.covered_harmonics(mesh_hz))
    amp = np.asarray(amplitudes, dtype=float)[:k]
    err = np.asarray(stderr, dtype=float)[:k]
    if k < 2 or np.any(~np.isfinite(amp)) or np.any(amp <= 0):
        raise DSPError("measured harmonic amplitudes must be >= 2, finite and > 0 to estimate wear")
    depth = np.asarray(curve.depth_um, dtype=float)
    grid = even_grid(depth[0], depth[-1], grid_points)
    lt_curve, table = curve.log_table()
    on_grid = _on_depths(table[:, :k], depth, grid)  # (T, k, G)
    if lt_curve.size > 1:
        lt = np.linspace(lt_curve[0], lt_curve[-1], TORQUE_GRID_POINTS)
        lo, w = _interpolation(lt, lt_curve)
    else:
        lt, lo, w = lt_curve, np.zeros(1, dtype=np.intp), np.zeros(1)
    hi = np.minimum(lo + 1, lt_curve.size - 1)

    def model_at(m: int) -> NDArray[np.float64]:
        """The twin at the m-th torque of ``lt``: (k, G), linear in log torque between the curve's."""
        return on_grid[lo[m]] * (1 - w[m]) + on_grid[hi[m]] * w[m]

    var = (err / amp) ** 2 + model_sigma**2
    nominal = _on_depths(np.log(np.asarray(curve.amplitudes, dtype=float))[:k], depth, grid)  # (k, G)
    columns = []
    if calibration is not None:
        gains, gain_sigma, torque_columns = calibration.at(mesh_hz, k)
        target = np.log(amp / gains)
        var = var + gain_sigma**2
        columns += [np.broadcast_to(c, (grid.size, k)) for c in torque_columns.T]
        base = np.array([calibration.baseline_depth_um])
        # the change from the baselines' state on their twin (at their speed) to the record's
        twin_at_base = calibration.twin_log_amplitude
        same_twins = twin_at_base is not None and curve.alternatives is not None and \
            calibration.twin_log_alternatives is not None and \
            calibration.twin_log_alternatives.shape[0] == np.asarray(curve.alternatives).shape[0]
        nominal_change = nominal - (twin_at_base[:k, None] if same_twins else _on_depths(nominal, grid, base))
    else:
        target = np.log(amp)
        var = var + UNCALIBRATED_PATH_SIGMA**2
        columns.append(np.full((grid.size, k), UNCALIBRATED_GAIN_SIGMA))
    alternatives = [] if curve.alternatives is None else list(np.log(np.asarray(curve.alternatives, dtype=float))[:, :k])
    alt_on_grid = [_on_depths(a, depth, grid) for a in alternatives]
    for j, a in enumerate(alt_on_grid):
        if calibration is not None:
            at_base = calibration.twin_log_alternatives[j, :k, None] if same_twins else _on_depths(a, grid, base)
            delta = (a - at_base) - nominal_change
        else:
            delta = a - nominal
        columns.append(DISCREPANCY_SCALE * delta.T)  # (G, k)
    chi2, given = torque_depth_chi2(target, on_grid, var, columns, lo, hi, w, lt, torque_nm, torque_uncertainty_pct)
    profile = chi2.min(axis=0)
    best = int(np.argmin(profile))
    best_m = int(np.argmin(chi2[:, best]))
    chi2_min = float(profile[best])
    dof = max(1, k - 1 - (1 if lt.size > 1 and not given else 0) - (1 if calibration is None else 0))
    statistic = chi2_min / dof
    scale = max(1.0, statistic / math.exp(GOF_LOG_MEDIAN))
    lo_i, hi_i = _interval(profile - chi2_min <= 3.84 * scale, best)
    torque_profile = chi2.min(axis=1)
    t_lo, t_hi = _interval(torque_profile - chi2_min <= 3.84 * scale, best_m)
    source = "given" if torque_nm is not None else "fitted"
    if math.isfinite(lt[best_m]):
        op = OperatingPointFit(float(math.exp(lt[best_m])), (float(math.exp(lt[t_lo])), float(math.exp(lt[t_hi]))),
                               source, lt.size > 1 and best_m in (0, lt.size - 1))
    else:  # a curve without a torque axis or a nominal torque
        op = OperatingPointFit(float("nan"), (float("nan"), float("nan")), source)
    scaled = -0.5 * (profile - chi2_min) / scale
    stored_grid = loglik_grid(float(depth[-1]))
    loglik = np.interp(stored_grid, grid, scaled)
    loglik = loglik - loglik.max()  # 0 at the stored grid's best point
    d = float(grid[best])
    fitted = model_at(best_m)  # (k, G)
    expected = np.exp(fitted[:, best])
    if calibration is not None:
        measured = amp / gains
    else:
        measured = amp / math.exp(float(np.sum((target - fitted[:, best]) / var) / np.sum(1 / var)))
    labels, plausible = _plausible_models(curve, target, var, fitted, nominal, alt_on_grid, grid,
                                          None if calibration is None else base, scale)
    return WearEstimate(d, (float(grid[lo_i]), float(grid[hi_i])), float(np.interp(d, depth, curve.hours)),
                        classify(d, thresholds_um), calibration is not None, float(math.sqrt(chi2_min / k)), expected,
                        measured, best in (0, grid.size - 1), chi2_min, op, statistic,
                        gof_p_value(statistic, calibration is not None), loglik, stored_grid,
                        band_probabilities(stored_grid, BAND_LOGLIK_EXPONENT * loglik, thresholds_um, wear_limit_um),
                        hi_i == grid.size - 1,
                        labels, plausible)


def gof_p_value(statistic: float, calibrated: bool = True) -> float:
    """P(r >= statistic) under the reference distribution of the goodness of fit (log-normal), of a
    calibrated fit or an uncalibrated one."""
    if not statistic > 0:
        return 1.0
    median, sigma = (GOF_LOG_MEDIAN, GOF_LOG_SIGMA) if calibrated else (GOF_UNCALIBRATED_LOG_MEDIAN, GOF_UNCALIBRATED_LOG_SIGMA)
    return float(stats.norm.sf((math.log(statistic) - median) / sigma))


def _plausible_models(curve: CurveArrays, target: NDArray[np.float64], var: NDArray[np.float64],
                      model: NDArray[np.float64], nominal: NDArray[np.float64], alternatives: list[NDArray[np.float64]],
                      grid: NDArray[np.float64], base: NDArray[np.float64] | None,
                      scale: float) -> tuple[str, tuple[str, ...]]:
    """Which twins fit about as well as the nominal one at the fitted torque (each calibrated
    against itself, independent errors): the twin the data point to, and the plausible set."""
    if not alternatives:
        return "nominal", ("nominal",)

    def best_chi2(m: NDArray[np.float64], shift: NDArray[np.float64]) -> float:
        r = (target + shift)[:, None] - m
        if base is None:  # a free gain
            r = r - (r / var[:, None]).sum(axis=0) / (1 / var).sum()
        return float(((r**2) / var[:, None]).sum(axis=0).min())

    torque_shift = model - nominal  # the fitted torque's effect, carried to every twin
    fits = [best_chi2(model, np.zeros_like(target))]
    for a in alternatives:
        shift = np.zeros_like(target) if base is None else (_on_depths(a, grid, base) - _on_depths(nominal, grid, base))[:, 0]
        fits.append(best_chi2(a + torque_shift, shift))
    names = ("nominal", *[curve.alternative_labels[j] if j < len(curve.alternative_labels) else f"alternative {j + 1}"
                          for j in range(len(alternatives))])
    chi = np.array(fits)
    best = int(np.argmin(chi))
    plausible = [i for i in range(chi.size) if chi[i] - chi[best] <= 3.84 * scale]
    chosen = 0 if 0 in plausible else best  # the nominal twin stands unless another fits significantly better
    return names[chosen], tuple(names[i] for i in plausible)


@dataclass(frozen=True, slots=True)
class TrackedEstimate:
    """The wear depth at the newest of a run of records, from all of them: ``depth_um`` with
    ``ci95_um``, over ``records`` records."""

    depth_um: float
    ci95_um: tuple[float, float]
    records: int


RATE_GRID_POINTS = 25


def track(loglik: NDArray[np.float64], hours: NDArray[np.float64], max_rate_um_per_h: float,
          depth_um: NDArray[np.float64]) -> TrackedEstimate:
    """The tracked estimate from the records' profile log-likelihoods (N, G) on the uniform grid
    ``depth_um`` (G,) (:func:`loglik_grid`), oldest first, at ``hours`` (N,): the posterior of the newest depth
    under a wear path that does not decrease and moves slowly. Between two records the depth grows
    by an amount uniform on [0, 2 rho dt]: the run's mean rate ``rho`` (flat on [0,
    ``max_rate_um_per_h``], marginalised) with each interval free to run from a stop to twice it,
    as load and stops make it. A forward filter per rate (the uniform growth a box filter by
    cumulative sums), the rates weighted by their evidence; the interval is the posterior's 2.5 and
    97.5 % quantiles, the depth its median.

    Why not a straight line through the run (a common rate): a machine that stops and then runs
    hard leaves it outside its interval; why not any monotone path within a rate bound (the profile
    over paths): the old records then say almost nothing about now."""
    ll = np.asarray(loglik, dtype=float)
    t = np.asarray(hours, dtype=float)
    grid = np.asarray(depth_um, dtype=float)
    if grid.ndim != 1 or grid.size < 2 or np.any(np.diff(grid) <= 0):
        raise DSPError(f"tracking needs an increasing depth grid, got {grid.size} points")
    if ll.ndim != 2 or ll.shape[1] != grid.size or t.shape != (ll.shape[0],) or ll.shape[0] == 0:
        raise DSPError(f"tracking needs (N, {grid.size}) likelihoods and N hours, got {ll.shape} and {t.shape}")
    if not (math.isfinite(max_rate_um_per_h) and max_rate_um_per_h > 0):
        raise DSPError(f"maximum wear rate {max_rate_um_per_h!r} um/h must be > 0")
    step = float(grid[1] - grid[0])
    rates = np.linspace(0.0, max_rate_um_per_h, RATE_GRID_POINTS)
    size = grid.size
    peak = ll.max(axis=1)
    like = np.exp(ll - peak[:, None])  # each record's likelihood, 1 at its best depth
    p = np.broadcast_to(like[0], (rates.size, size)) / like[0].sum()
    log_evidence = np.full(rates.size, math.log(like[0].sum()) + peak[0])
    below = np.arange(size)
    for n in range(1, ll.shape[0]):
        dt = max(0.0, float(t[n] - t[n - 1]))
        width = np.minimum(size - 1, np.rint(2 * rates * dt / step)).astype(np.int64)  # (R,)
        c = np.concatenate([np.zeros((rates.size, 1)), np.cumsum(p, axis=1)], axis=1)
        lo = np.maximum(below[None, :] - width[:, None], 0)
        p = (c[:, 1:] - np.take_along_axis(c, lo, axis=1)) / (width + 1)[:, None]  # mean over the admissible start depths
        q = p * like[n]
        total = q.sum(axis=1)
        log_evidence += np.log(np.maximum(total, 1e-300)) + peak[n]
        p = q / np.maximum(total, 1e-300)[:, None]
    weight = np.exp(log_evidence - log_evidence.max())
    posterior = weight @ p
    cdf = np.cumsum(posterior) / posterior.sum()
    lo_i, mid, hi_i = (min(size - 1, int(np.searchsorted(cdf, q))) for q in (0.025, 0.5, 0.975))
    return TrackedEstimate(float(grid[mid]), (float(grid[lo_i]), float(grid[hi_i])), int(ll.shape[0]))
