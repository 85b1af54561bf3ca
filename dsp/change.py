"""Has this machine changed? A record's features against the reference distribution of its
baselines, as one statistic with one p-value and the features that drive it (docs/model.md,
"Baseline change").

Features (all scale-free, so that a load change inside the operating range, which scales the mesh
vibration, does not move them by itself; and no absolute level, which the load sets):

* ``h{k}_rel_db``: mesh harmonic k of the reference shaft's TSA over the harmonics' RMS, dB;
* ``{shaft}_h{k}_sb{d}_db``: sideband d (+-1, +-2 shaft orders) of mesh harmonic k in the TSA of
  each shaft of the mesh over its carrier, dB;
* ``{shaft}_fm4`` and ``{shaft}_energy_ratio_db`` (difference over regular signal);
* ``band{i}_rel_db``: the record's level in four log-spaced bands over its total, dB.

Each feature is measured on ``SEGMENTS`` consecutive parts of the record (whole revolutions of its
shaft; time for the bands): the mean is the record's value, the segments' scatter over their number
the within-record variance of that mean. Over the baselines the reference mean is their average, its
variance the mean within-record variance over their number plus, with several baselines, the excess
of their between-record scatter over the within-record one. z = (value - mean) / sqrt(record's
variance + reference variance); the statistic is T = sum z^2. The features are correlated (the
sidebands of one shaft move together), so T is not chi-square with d degrees of freedom: with R the
features' correlation over the baselines' segments, T ~ c chi^2(nu) with c = sum R^2 / d and
nu = d^2 / sum R^2 (Satterthwaite's two-moment match), which gives the one p-value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from dsp.errors import DSPError
from dsp.indicators import normalized_moment, rms
from dsp.tsa import tsa_signals

#: Parts each record is cut into for its within-record scatter.
SEGMENTS = 8
#: Revolutions a segment needs at least.
MIN_SEGMENT_REVOLUTIONS = 3
#: ``significant`` at this p-value by default (the contract's).
SIGNIFICANCE_P = 1e-3
MESH_HARMONICS = 4
SIDEBANDS = (-2, -1, 1, 2)
#: Bands of the record's level: log-spaced between these fractions of fs.
BAND_EDGES_FS = (0.02, 0.45)
BANDS = 4
DRIVERS = 5
_TINY = 1e-30


@dataclass(frozen=True, slots=True)
class ShaftSegments:
    """One shaft's record at its angle (revolutions x points) and its gear's tooth count."""

    name: str
    teeth: int
    samples: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FeatureSet:
    """A record's features: ``values`` (name -> mean over segments) and ``variances`` (name ->
    within-record variance of that mean); plain floats so that a service can store them."""

    values: dict[str, float]
    variances: dict[str, float]
    segments: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"values": self.values, "variances": self.variances, "segments": self.segments}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSet:
        try:
            return cls({k: float(v) for k, v in d["values"].items()}, {k: float(v) for k, v in d["variances"].items()},
                       {k: [float(x) for x in v] for k, v in (d.get("segments") or {}).items()})
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise DSPError(f"stored baseline features are not readable: {exc}") from None


def _db(x: float) -> float:
    return 20 * math.log10(max(x, _TINY))


def _tsa_features(name: str, tsa: NDArray[np.float64], teeth: int, *, reference: bool) -> dict[str, float]:
    signals = tsa_signals(tsa, teeth)
    amp = 2 * np.abs(signals.spectrum) / tsa.size
    out: dict[str, float] = {}
    ks = [k for k in range(1, MESH_HARMONICS + 1) if k * teeth + max(SIDEBANDS) < amp.size - 1]
    if reference and ks:
        h = np.array([amp[k * teeth] for k in ks])
        level = float(np.sqrt(np.mean(h**2)))
        for k, a in zip(ks, h):
            out[f"h{k}_rel_db"] = _db(a / level) if level > 0 else 0.0
    for k in ks:
        carrier = amp[k * teeth]
        for d in SIDEBANDS:
            out[f"{name}_h{k}_sb{d:+d}_db"] = _db(amp[k * teeth + d] / carrier) if carrier > 0 else 0.0
    diff, reg = signals.difference, signals.regular
    out[f"{name}_fm4"] = normalized_moment(diff, 4)
    # the strongest tooth-pitch window of the difference signal over the median one: a damaged tooth
    # concentrates it in angle, wear and load do not
    n = diff.size
    edges = np.rint(np.arange(teeth + 1) * n / teeth).astype(np.int64)
    e = np.add.reduceat(diff**2, edges[:-1])
    out[f"{name}_local_db"] = 10 * math.log10(max(float(e.max()), _TINY) / max(float(np.median(e)), _TINY))
    out[f"{name}_energy_ratio_db"] = _db(rms(diff) / rms(reg)) if rms(reg) > 0 else 0.0
    return out


def _band_features(x: NDArray[np.float64], fs_hz: float, parts: int) -> list[dict[str, float]]:
    """The relative band levels of each of ``parts`` consecutive parts of ``x``, cut as
    numpy.array_split cuts it (its first ``extra`` parts one sample longer)."""
    size, extra = divmod(x.size, parts)
    split = extra * (size + 1)
    # one batched rfft per part length: several times faster than an rfft per part
    long = _power(x[:split].reshape(extra, size + 1)) if extra else np.zeros((0, 0))
    short = _power(x[split:].reshape(parts - extra, size))
    # the band edges once per part length (not a frequency axis per part)
    long_edges, short_edges = _band_edges(size + 1, fs_hz), _band_edges(size, fs_hz)
    return [_bands(p, long_edges) for p in long] + [_bands(p, short_edges) for p in short]


def _power(rows: NDArray[np.float64]) -> NDArray[np.float64]:
    """The power spectrum of each row (the bands start well above DC: no mean is subtracted)."""
    z = np.fft.rfft(rows, axis=1)
    return z.real**2 + z.imag**2


def _band_edges(n: int, fs_hz: float) -> NDArray[np.int64]:
    """The first bin of each band (and the end of the last) in the rfft of ``n`` samples: the bins
    of each band [lo, hi) as a slice of the ascending frequencies, not a mask per band."""
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    return np.searchsorted(f, np.geomspace(BAND_EDGES_FS[0] * fs_hz, BAND_EDGES_FS[1] * fs_hz, BANDS + 1))


def _bands(power: NDArray[np.float64], edges: NDArray[np.int64]) -> dict[str, float]:
    total = max(float(power[edges[0]:edges[-1]].sum()), _TINY)
    return {f"band{i + 1}_rel_db": 10 * math.log10(max(float(power[edges[i]:edges[i + 1]].sum()), _TINY) / total)
            for i in range(BANDS)}


def record_features(shafts: list[ShaftSegments], x: NDArray[np.float64], fs_hz: float, *,
                    segments: int = SEGMENTS) -> FeatureSet:
    """The features of one record, each with its within-record variance over ``segments`` parts.
    ``shafts``: the reference shaft first (its mesh harmonics give the harmonic shape)."""
    if not shafts:
        raise DSPError("change features need at least one shaft average")
    revs = min(s.samples.shape[0] for s in shafts)
    n_seg = int(min(segments, revs // MIN_SEGMENT_REVOLUTIONS))
    if n_seg < 2:
        raise DSPError(f"the record covers {revs} revolutions: change features need at least "
                       f"{2 * MIN_SEGMENT_REVOLUTIONS}")
    per: list[dict[str, float]] = [dict() for _ in range(n_seg)]
    for i, s in enumerate(shafts):
        parts = np.array_split(np.arange(s.samples.shape[0]), n_seg)
        for j, idx in enumerate(parts):  # consecutive revolutions: a view, not a copy of the part
            per[j] |= _tsa_features(s.name, s.samples[idx[0]:idx[-1] + 1].mean(axis=0), s.teeth, reference=i == 0)
    for j, bands in enumerate(_band_features(np.asarray(x, float), fs_hz, n_seg)):
        per[j] |= bands
    names = [k for k in per[0] if all(k in p and math.isfinite(p[k]) for p in per)]
    seg = {k: [p[k] for p in per] for k in names}
    values = {k: float(np.mean(v)) for k, v in seg.items()}
    variances = {k: float(np.var(v, ddof=1) / len(v)) for k, v in seg.items()}
    return FeatureSet(values, variances, seg)


@dataclass(frozen=True, slots=True)
class Driver:
    feature: str
    value: float
    baseline: float
    z: float


@dataclass(frozen=True, slots=True)
class ChangeResult:
    """The ``change`` object: ``statistic`` T, ``p_value``, ``significant`` (p < ``alpha``), the
    ``drivers`` (largest |z| first), and the null's scale and degrees of freedom."""

    statistic: float
    p_value: float
    significant: bool
    drivers: tuple[Driver, ...]
    features: int
    dof: float
    scale: float
    baselines: int
    alpha: float = SIGNIFICANCE_P

    def to_dict(self) -> dict[str, Any]:
        return {"statistic": self.statistic, "p_value": self.p_value, "significant": self.significant,
                "drivers": [{"feature": d.feature, "value": d.value, "baseline": d.baseline, "z": d.z}
                            for d in self.drivers],
                "features": self.features, "dof": self.dof, "scale": self.scale, "baselines": self.baselines,
                "alpha": self.alpha}


def _correlation_square_sum(baselines: list[FeatureSet], names: list[str]) -> float:
    """sum_ij R_ij^2 of the features' correlation over the baselines' segments (deviations from
    each record's mean), each off-diagonal r^2 less its sampling bias 1/(n - 1)."""
    rows = []
    for b in baselines:
        seg = np.array([b.segments[k] for k in names], float)  # features x segments
        rows.append(seg - seg.mean(axis=1, keepdims=True))
    dev = np.concatenate(rows, axis=1)
    n = dev.shape[1] - len(baselines)  # degrees of freedom left after the records' means
    d = len(names)
    sd = dev.std(axis=1)
    ok = sd > 0
    if n < 2 or ok.sum() < 2:
        return float(d * d)  # nothing to estimate from: treat the features as one
    r = np.corrcoef(dev[ok])
    off = r[~np.eye(r.shape[0], dtype=bool)] ** 2
    excess = float(np.sum(np.maximum(off - 1.0 / (n - 1), 0.0)))
    return d + excess


def change_test(record: FeatureSet, baselines: list[FeatureSet], *, alpha: float = SIGNIFICANCE_P) -> ChangeResult:
    """The record against the reference distribution of its baselines' features."""
    if not baselines:
        raise DSPError("a change test needs at least one baseline record")
    if not (0 < alpha < 1):
        raise DSPError(f"alpha={alpha!r} must be in (0, 1)")
    names = [k for k in record.values if all(k in b.values and k in b.segments for b in baselines)]
    if not names:
        raise DSPError("the record and its baselines share no feature (another machine or another tooth count?)")
    means = {k: float(np.mean([b.values[k] for b in baselines])) for k in names}
    z = {}
    for k in names:
        within = float(np.mean([b.variances[k] for b in baselines]))
        ref_var = within / len(baselines)
        if len(baselines) > 1:
            between = float(np.var([b.values[k] for b in baselines], ddof=1))
            ref_var += max(between - within, 0.0)
        total = record.variances[k] + ref_var
        z[k] = (record.values[k] - means[k]) / math.sqrt(total) if total > 0 else 0.0
    d = len(names)
    t = float(sum(v * v for v in z.values()))
    r2 = _correlation_square_sum(baselines, names)
    scale, dof = r2 / d, d * d / r2
    p = float(stats.chi2.sf(t / scale, dof))
    top = sorted(names, key=lambda k: -abs(z[k]))[:DRIVERS]
    drivers = tuple(Driver(k, record.values[k], means[k], float(z[k])) for k in top)
    return ChangeResult(t, p, bool(p < alpha), drivers, d, float(dof), float(scale), len(baselines), alpha)
