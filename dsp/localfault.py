"""Local gear faults (a cracked, chipped or broken tooth): a TSA per shaft, residual and difference
signals, FM4, NA4 and NB4 in their run-history form, amplitude and phase demodulation of the mesh
band, and a finding that names the shaft and, with a tacho, the tooth (docs/model.md, "Local faults").

Each shaft carrying a gear of the monitored mesh gets its own time-synchronous average: the record is
resampled at that shaft's angle (the reference shaft's angle times its order). As the two tooth
counts are coprime (59/13 in the paper's stage), a tooth of one gear meets every tooth of the other
over the hunting period, so the other shaft's average spreads it evenly and only its own shaft's
average keeps it in place.

The finding tests for energy *localised in angle*: a damaged tooth changes the mesh vibration over
its engagement only (about ``engagement_teeth`` tooth pitches), uniform wear and load change it
everywhere. The change signal is the record's TSA minus the baseline's (aligned by circular
correlation and scaled by least squares, which removes what a load change does uniformly), or,
without a baseline, the difference signal. Its energy in a window one engagement long, at every
tooth position, is tested against the TSA's noise (the scatter of the revolutions about their
average): chi-square with the window's independent samples, Bonferroni over the positions; the
strongest window must also stand ``MIN_SEVERITY_DB`` over the median window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from dsp.errors import DSPError
from dsp.indicators import normalized_moment
from dsp.speed import SpeedProfile
from dsp.tsa import AngularRecord, angular_resample, points_per_revolution, tsa_signals

#: The local finding is made at this p-value of the strongest window.
LOCAL_FAULT_P = 1e-3
#: The strongest window over the median window, dB: against a baseline, and alone.
MIN_SEVERITY_DB = 10.0
MIN_SEVERITY_ALONE_DB = 12.0


@dataclass(frozen=True, slots=True)
class ShaftReference:
    """A baseline's TSA of one shaft and the noise variance of one of its samples."""

    name: str
    tsa: NDArray[np.float64]
    noise_var: float

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "tsa": [float(v) for v in self.tsa.astype(np.float32)], "noise_var": self.noise_var}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ShaftReference:
        try:
            return cls(str(d["name"]), np.asarray(d["tsa"], float), float(d["noise_var"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise DSPError(f"a stored shaft average is not readable: {exc}") from None


@dataclass(frozen=True, slots=True)
class ShaftAverage:
    """The TSA of one shaft: ``name`` the member whose gear it carries, ``order`` its speed in orders
    of the reference shaft, ``teeth`` that gear's tooth count (its mesh order in this average),
    ``angular`` the record at this shaft's angle, ``record_samples_per_rev`` the record's samples
    in one of its revolutions (the TSA's independent samples)."""

    name: str
    order: float
    teeth: int
    angular: AngularRecord
    record_samples_per_rev: float

    @property
    def tsa(self) -> NDArray[np.float64]:
        return self.angular.tsa()

    def reference(self, max_points: int | None = None) -> ShaftReference:
        """What a later record's test needs of this average as a baseline (the TSA at most
        ``max_points`` long, by Fourier resampling: the mesh band lies far below its Nyquist)."""
        tsa = self.tsa
        if max_points is not None and tsa.size > max_points:
            tsa = np.fft.irfft(np.fft.rfft(tsa)[: max_points // 2 + 1], n=max_points) * (max_points / tsa.size)
        return ShaftReference(self.name, tsa, self.noise_var)

    @property
    def noise_var(self) -> float:
        """Variance of one TSA sample: the revolutions' scatter about their mean, over their number."""
        a = self.angular.samples
        if a.shape[0] < 2:
            return float("nan")
        # about the TSA already made (numpy.var's own mean is the same mean over the revolutions)
        return float(np.mean(np.var(a, axis=0, ddof=1, mean=self.tsa[None, :])) / a.shape[0])


def shaft_average(x: NDArray[np.float64], fs_hz: float, speed: SpeedProfile, *, name: str, order: float,
                  teeth: int) -> ShaftAverage:
    """The TSA of the shaft turning at ``order`` x the reference shaft (its angle counted from the
    reference shaft's zero)."""
    if not (math.isfinite(order) and order > 0):
        raise DSPError(f"shaft order {order!r} must be > 0")
    shaft = replace(speed, knot_rev=speed.knot_rev * order, shaft_hz=speed.shaft_hz * order)
    ppr = points_per_revolution(fs_hz, shaft.shaft_hz)
    return ShaftAverage(name, float(order), int(teeth), angular_resample(x, fs_hz, shaft, ppr),
                        fs_hz / shaft.shaft_hz)


def _analytic_band(tsa: NDArray[np.float64], centre: int, half: int) -> NDArray[np.complex128]:
    """The analytic signal of the orders centre +- half (frequency-domain Hilbert transform)."""
    full = np.fft.fft(tsa - tsa.mean())
    band = np.zeros_like(full)
    lo, hi = max(1, centre - half), min(tsa.size // 2 - 1, centre + half)
    band[lo:hi + 1] = 2 * full[lo:hi + 1]
    return np.fft.ifft(band)


def demodulation(tsa: NDArray[np.float64], teeth: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Amplitude and phase (rad, the carrier's linear phase removed) of the band of the strongest of
    the first mesh harmonics, +- half a mesh spacing: where a tooth's stiffness or position differs,
    the mesh vibration's envelope dips and its phase jumps."""
    spec = np.abs(np.fft.rfft(tsa))
    ks = [k for k in range(1, 5) if k * teeth + teeth // 2 < tsa.size // 2]
    if not ks:
        raise DSPError(f"the average of {tsa.size} points holds no mesh harmonic of {teeth} teeth")
    k = max(ks, key=lambda q: spec[q * teeth])
    z = _analytic_band(tsa, k * teeth, teeth // 2)
    theta = np.arange(tsa.size) / tsa.size
    phase = np.angle(z * np.exp(-2j * np.pi * k * teeth * theta))
    phase = np.unwrap(phase)
    return np.abs(z), phase - phase.mean()


def _without_low_orders(y: NDArray[np.float64], teeth: int) -> NDArray[np.float64]:
    """``y`` without the orders below half a mesh spacing (run-out and the shaft's own lines, which
    are not local) and without its mean."""
    spec = np.fft.rfft(y)
    spec[: max(1, teeth // 2)] = 0
    return np.fft.irfft(spec, n=y.size)


def _aligned(base: NDArray[np.float64], new: NDArray[np.float64]) -> NDArray[np.float64]:
    """``base`` resampled to ``new``'s length, circularly shifted to best match it, and scaled by
    least squares onto it."""
    if base.size != new.size:  # another fs: the same revolution at new's points
        base = np.fft.irfft(np.fft.rfft(base), n=new.size) * (new.size / base.size)
    corr = np.fft.irfft(np.fft.rfft(new - new.mean()) * np.conj(np.fft.rfft(base - base.mean())), n=new.size)
    shifted = np.roll(base - base.mean(), int(np.argmax(corr)))
    denom = float(shifted @ shifted)
    return shifted * (float((new - new.mean()) @ shifted) / denom if denom > 0 else 0.0)


@dataclass(frozen=True, slots=True)
class ShaftFinding:
    """The localised-energy test of one shaft: ``p_value`` of its strongest window, ``severity_db``
    that window over the median window, ``tooth`` the tooth engaging there (None without an angle
    reference), ``indicators`` FM4, NA4, NB4 and the demodulation depths."""

    name: str
    p_value: float
    severity_db: float
    tooth: int | None
    found: bool
    indicators: dict[str, float]


def _window_energy(y: NDArray[np.float64], teeth: int, engagement_teeth: float) -> tuple[NDArray[np.float64], int]:
    """Energy of ``y`` in a window of ``engagement_teeth`` pitches starting at every half pitch:
    (energies, window samples)."""
    n = y.size
    w = max(1, int(round(engagement_teeth * n / teeth)))
    csum = np.concatenate([[0.0], np.cumsum(np.concatenate([y, y[:w]]) ** 2)])
    starts = np.rint(np.arange(2 * teeth) * n / (2 * teeth)).astype(np.int64)
    return csum[starts + w] - csum[starts], w


def shaft_finding(avg: ShaftAverage, baselines: list[ShaftReference], *, angle_reference: bool,
                  engagement_teeth: float = 1.0) -> ShaftFinding:
    """The local-fault test of one shaft against its baselines' averages (alone without them)."""
    tsa = avg.tsa
    z = avg.teeth
    signals = tsa_signals(tsa, z)
    resid, diff = signals.residual, signals.difference
    env, phase = demodulation(tsa, z)
    ind: dict[str, float] = {"fm4": normalized_moment(diff, 4)}
    base_tsas = [b.tsa for b in baselines]
    if base_tsas:
        # run-history forms (Lebold et al. 2000): the 4th moment over the baselines' mean variance squared
        var_r = float(np.mean([np.var(tsa_signals(b, z).residual) for b in base_tsas]))
        var_e = float(np.mean([np.var(demodulation(b, z)[0]) for b in base_tsas]))
        ind["na4"] = float(np.mean((resid - resid.mean()) ** 4) / var_r**2) if var_r > 0 else float("nan")
        ind["nb4"] = float(np.mean((env - env.mean()) ** 4) / var_e**2) if var_e > 0 else float("nan")
        reference = np.mean([_aligned(b, tsa) for b in base_tsas], axis=0)
        change = _without_low_orders(tsa - tsa.mean() - reference, z)
        noise = avg.noise_var + float(np.mean([b.noise_var for b in baselines])) / len(baselines)
        min_db = MIN_SEVERITY_DB
    else:
        ind["na4"] = normalized_moment(resid, 4)
        ind["nb4"] = normalized_moment(env, 4)
        change = _without_low_orders(diff, z)
        noise = avg.noise_var
        min_db = MIN_SEVERITY_ALONE_DB
    ind["am_depth"] = float((env.max() - env.min()) / env.mean()) if env.mean() > 0 else float("nan")
    ind["pm_peak_rad"] = float(np.max(np.abs(phase)))
    energy, w = _window_energy(change, z, engagement_teeth)
    best = int(np.argmax(energy))
    med = float(np.median(energy))
    severity = 10 * math.log10(energy[best] / med) if med > 0 and energy[best] > 0 else 0.0
    # independent samples of the window: the record's samples it spans (the TSA is interpolated finer)
    dof = max(1.0, w * avg.record_samples_per_rev / tsa.size)
    if noise > 0 and math.isfinite(noise):
        p_one = float(stats.chi2.sf(energy[best] / noise * dof / w, dof))
        p = min(1.0, p_one * teeth_positions(z))
    else:
        p = 1.0
    found = p < LOCAL_FAULT_P and severity >= min_db
    tooth = None
    if angle_reference:
        # the energy's centroid over the strongest window sits half an engagement after the start of
        # the damaged tooth's mesh cycle
        n = change.size
        idx = (np.arange(w) + int(round(best * n / (2 * z)))) % n
        e = change[idx] ** 2
        centre = float(np.sum(idx_unwrapped(idx, n) * e) / np.sum(e)) if np.sum(e) > 0 else float(idx[0])
        tooth = int(round(centre * z / n - engagement_teeth / 2)) % z
        ind["centroid_pitch"] = centre * z / n
    ind["severity_db"] = severity
    return ShaftFinding(avg.name, p, severity, tooth, bool(found), ind)


def idx_unwrapped(idx: NDArray[np.int64], n: int) -> NDArray[np.float64]:
    """Window indices made monotonic across the revolution's end."""
    return np.where(idx < idx[0], idx + n, idx).astype(float)


def teeth_positions(teeth: int) -> int:
    """Windows tested per revolution (every half pitch)."""
    return 2 * teeth


@dataclass(frozen=True, slots=True)
class LocalFault:
    """The ``local_fault`` object of the analysis: ``found``, the ``shaft`` (the member whose gear is
    damaged) and ``tooth`` (None without an angle reference), the ``severity_db`` of the strongest
    shaft, and the indicators of every shaft."""

    found: bool
    shaft: str | None
    tooth: int | None
    severity_db: float
    p_value: float
    shafts: tuple[ShaftFinding, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"found": self.found, "shaft": self.shaft, "tooth": self.tooth,
                "severity_db": _finite(self.severity_db), "p_value": _finite(self.p_value),
                "indicators": {s.name: {k: _finite(v) for k, v in s.indicators.items()} | {"p_value": _finite(s.p_value)}
                               for s in self.shafts}}


def _finite(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def local_fault(averages: list[ShaftAverage], baselines: dict[str, list[ShaftReference]], *,
                angle_reference: bool, engagement_teeth: float = 1.0) -> LocalFault:
    """The finding over the shafts: the shaft whose strongest window is the most significant."""
    if not averages:
        raise DSPError("a local-fault test needs at least one shaft average")
    found = [shaft_finding(a, baselines.get(a.name, []), angle_reference=angle_reference,
                           engagement_teeth=engagement_teeth) for a in averages]
    best = min(found, key=lambda f: (not f.found, f.p_value, -f.severity_db))
    return LocalFault(best.found, best.name if best.found else None, best.tooth if best.found else None,
                      best.severity_db, best.p_value, tuple(found))
