"""Synthetic vibration records: the test bench for the DSP.

A record is the sensor's steady response for one wear state, repeated at the instantaneous mesh
phase of a shaft whose speed fluctuates slightly, seen through a transfer path, plus the other
stages' meshes and broadband noise, with a once-per-revolution tachometer on the reference shaft
(the driving member's shaft of the monitored pair; its mesh sits at order = its tooth count).

Randomness only through explicit generators: ``path_seed`` draws the transfer path (a function of
frequency, :func:`transfer_path`, and the other meshes' levels), so a baseline and a later record on
the same machine share it, also at another speed, where the harmonics read it at other frequencies;
``seed`` draws only the noise and the speed fluctuation. Several sensors of one machine (one
period per position, from one dynamic solution) share the shaft's speed and each has a transfer
path and noise of its own (the streams of channel 0 are those of a one-sensor record).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.errors import SpecError

#: Spread of the path's smooth gain ripple (log-normal sigma) and of the other meshes' levels.
PATH_GAIN_SIGMA = 0.3
#: The path's structural resonances: how many, their band (Hz) and damping ratios.
PATH_RESONANCES = 3
PATH_RESONANCE_BAND_HZ = (800.0, 9000.0)
PATH_DAMPING_RANGE = (0.08, 0.25)
#: Rise and fall time of the tacho pulses, in samples.
TACHO_RISE_SAMPLES = 3.0


@dataclass(frozen=True, slots=True)
class SynthesisSpec:
    """What to synthesise. ``snr_db``: mean power of the deterministic signal (this mesh and the
    other meshes) over that of the white noise. ``speed_fluctuation_pct``: RMS of a slow random
    speed wander (0.1-1 Hz); ``speed_drift_pct``: a linear change of speed over the record.
    ``other_mesh_orders``: the other stages' meshes in orders of the reference shaft,
    ``other_mesh_level``: their amplitude relative to this mesh's first harmonic."""

    duration_s: float
    fs_hz: float
    snr_db: float = 20.0
    gain: float = 1.0
    path_seed: int = 0
    seed: int = 0
    speed_fluctuation_pct: float = 0.2
    speed_drift_pct: float = 0.0
    other_mesh_orders: tuple[float, ...] = ()
    other_mesh_level: float = 0.5
    tacho_volts: float = 5.0
    tacho_duty: float = 0.05

    def __post_init__(self) -> None:
        checks = [
            ("duration_s", self.duration_s, 0 < self.duration_s <= 3600),
            ("fs_hz", self.fs_hz, 100 <= self.fs_hz <= 1e6),
            ("snr_db", self.snr_db, -40 <= self.snr_db <= 200),
            ("gain", self.gain, 0 < self.gain < 1e9),
            ("speed_fluctuation_pct", self.speed_fluctuation_pct, 0 <= self.speed_fluctuation_pct <= 10),
            ("speed_drift_pct", self.speed_drift_pct, -50 <= self.speed_drift_pct <= 50),
            ("other_mesh_level", self.other_mesh_level, 0 <= self.other_mesh_level <= 100),
            ("tacho_duty", self.tacho_duty, 0 < self.tacho_duty < 1),
        ]
        for name, value, ok in checks:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise SpecError(name, value, "is outside its valid range")
        for name in ("seed", "path_seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise SpecError(name, value, "must be an integer >= 0")
        if any(not (math.isfinite(o) and o > 0) for o in self.other_mesh_orders):
            raise SpecError("other_mesh_orders", self.other_mesh_orders, "must be positive orders")


@dataclass(frozen=True, slots=True)
class SyntheticRecord:
    """A synthetic record and its ground truth. ``vibration`` in m/s^2, ``tacho`` in volts."""

    fs_hz: float
    vibration: NDArray[np.float32]
    tacho: NDArray[np.float32]
    shaft_hz: float
    mesh_order: int
    mesh_frequency_hz: float
    wear_depth_um: float
    hours: float
    seed: int
    path_seed: int
    path_gains: NDArray[np.float64]  # |path| at the mesh harmonics 1..64 (or fewer, below Nyquist)
    #: the second and later sensors' channels (m/s^2), each through its own path
    more_vibration: tuple[NDArray[np.float32], ...] = ()

    @property
    def duration_s(self) -> float:
        return self.vibration.size / self.fs_hz


def _stream(seed: int, stream: int, channel: int) -> np.random.Generator:
    """The random stream ``stream`` of ``seed`` for sensor ``channel`` (channel 0: the one-sensor stream)."""
    return np.random.default_rng([seed, stream] if channel == 0 else [seed, stream, channel])


def transfer_path(frequency_hz: NDArray[np.float64], path_seed: int, channel: int = 0) -> NDArray[np.complex128]:
    """The transfer path from mesh to sensor at ``frequency_hz``: smooth in frequency, as a structure
    is, with a few resonances (unit-gain single-degree-of-freedom responses, frequencies
    log-uniform over ``PATH_RESONANCE_BAND_HZ``) on a random ripple of sigma ``PATH_GAIN_SIGMA`` in
    log gain over log frequency. Normalised to a median gain of 1 over 100 Hz-10 kHz, so ``gain``
    of :class:`SynthesisSpec` sets the level."""
    rng = _stream(path_seed, 3, channel)
    f = np.asarray(frequency_hz, dtype=float)
    lo, hi = PATH_RESONANCE_BAND_HZ
    fr = np.exp(rng.uniform(math.log(lo), math.log(hi), PATH_RESONANCES))
    zeta = rng.uniform(*PATH_DAMPING_RANGE, PATH_RESONANCES)
    share = rng.uniform(0.2, 0.6, PATH_RESONANCES)  # how much of the response each mode carries
    ripple_k = rng.uniform(0.5, 3.0, 4)  # cycles per decade
    ripple_phase = rng.uniform(0, 2 * np.pi, 4)

    def response(x: NDArray[np.float64]) -> NDArray[np.complex128]:
        r = np.ones_like(x, dtype=complex)
        for fn, z, a in zip(fr, zeta, share):
            u = x / fn
            r = r * (1.0 + a * u**2 / (1.0 - u**2 + 2j * z * u))  # 1 below the mode, a peak at it, 1 - a above
        decade = np.log10(np.maximum(x, 1.0))
        ripple = PATH_GAIN_SIGMA / math.sqrt(2.0) * np.sum(np.cos(2 * np.pi * ripple_k[:, None] * decade + ripple_phase[:, None]), axis=0)
        return r * np.exp(ripple)

    norm = float(np.median(np.abs(response(np.geomspace(100.0, 10000.0, 400)))))
    return response(f) / norm


def _speed_profile(t: NDArray[np.float64], spec: SynthesisSpec, rng: np.random.Generator) -> NDArray[np.float64]:
    """Relative speed 1 + wander(t) + drift(t): a sum of slow sinusoids with random phases."""
    rel = np.ones_like(t)
    if spec.speed_fluctuation_pct > 0:
        freqs = rng.uniform(0.1, 1.0, 4)
        phases = rng.uniform(0, 2 * np.pi, 4)
        wander = np.sum(np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None]), axis=0)
        rel += spec.speed_fluctuation_pct / 100 * wander / math.sqrt(2.0)  # 4 unit sines: RMS sqrt(2)
    if spec.speed_drift_pct:
        rel += spec.speed_drift_pct / 100 * (t / max(t[-1], 1e-12))
    return rel


def synthesize(
    sensor_period_m_s2: NDArray[np.float64],
    shaft_hz: float,
    mesh_order: int,
    spec: SynthesisSpec,
    *,
    wear_depth_um: float = float("nan"),
    hours: float = float("nan"),
    periods: int = 1,
) -> SyntheticRecord:
    """A record of the sensor signal ``sensor_period_m_s2`` (one mesh period, equally spaced samples
    of the steady response; (sensors, samples) for several sensors) on a shaft turning at
    ``shaft_hz`` with ``mesh_order`` teeth. ``periods`` > 1: the signal spans that many mesh periods
    from the tacho's zero (imperfect gears, :mod:`twin.imperfections`); the path treats each line as
    the mesh harmonic nearest to it."""
    period = np.asarray(sensor_period_m_s2, dtype=float)
    rows = period if period.ndim == 2 else period[None]
    if period.ndim not in (1, 2) or rows.shape[0] < 1 or rows.shape[1] < 8 or not np.all(np.isfinite(rows)):
        raise SpecError("sensor_period_m_s2", period.shape, "must be finite periods of >= 8 samples, 1-D or (sensors, samples)")
    if not (math.isfinite(shaft_hz) and shaft_hz > 0):
        raise SpecError("shaft_hz", shaft_hz, "must be > 0")
    n = int(round(spec.duration_s * spec.fs_hz))
    if n < 16:
        raise SpecError("duration_s", spec.duration_s, "gives fewer than 16 samples at this fs")
    rng = np.random.default_rng([spec.seed, 2])
    t = np.arange(n) / spec.fs_hz
    rel = _speed_profile(t, spec, rng)
    if np.any(rel <= 0):
        raise SpecError("speed_drift_pct", spec.speed_drift_pct, "makes the speed reach zero")
    # shaft angle in revolutions, by trapezoidal integration of the speed
    revs = np.concatenate([[0.0], np.cumsum(0.5 * (rel[1:] + rel[:-1]) / spec.fs_hz)]) * shaft_hz
    mesh_hz_max = shaft_hz * mesh_order * float(rel.max())
    if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
        raise SpecError("periods", periods, "must be an integer >= 1")
    k_max = int(min(rows.shape[1] // 2 - 1, math.floor(0.5 * spec.fs_hz / mesh_hz_max * periods * 0.98)))
    if k_max < 1:
        raise SpecError("fs_hz", spec.fs_hz, f"is below twice the mesh frequency ({mesh_hz_max:.1f} Hz)")
    # a span of several mesh periods starts at the first tacho edge a trigger can see (revolution 1;
    # the edge at t = 0 has no low level before it), so the tooth count starts there
    mesh_phase = np.mod((revs - 1 if periods > 1 else revs) * mesh_order / periods, 1.0)
    signals = []
    for c, row in enumerate(rows):
        noise_rng = rng if c == 0 else _stream(spec.seed, 2, c)
        signals.append(_channel(row, c, revs, rel, mesh_phase, shaft_hz, mesh_order, periods, k_max, spec, noise_rng))
    # pulse edges ramp over TACHO_RISE_SAMPLES, as a DAQ's anti-alias filter leaves them: a sampled
    # perfect step would hide where within the sample interval the edge fell (+-0.5 sample jitter)
    per_sample = shaft_hz * rel / spec.fs_hz  # revolutions per sample
    u = np.mod(revs, 1.0)
    to_rise = (np.mod(u + 0.5, 1.0) - 0.5) / per_sample
    to_fall = (np.mod(u - spec.tacho_duty + 0.5, 1.0) - 0.5) / per_sample
    up = np.clip(0.5 + to_rise / TACHO_RISE_SAMPLES, 0.0, 1.0)
    down = np.clip(0.5 - to_fall / TACHO_RISE_SAMPLES, 0.0, 1.0)
    tacho = spec.tacho_volts * np.minimum(up, down)
    return SyntheticRecord(spec.fs_hz, signals[0], tacho.astype(np.float32), shaft_hz,
                           mesh_order, shaft_hz * mesh_order, wear_depth_um, hours, spec.seed, spec.path_seed,
                           np.abs(spec.gain * transfer_path(np.arange(1, min(64, k_max // periods) + 1) * shaft_hz
                                                            * mesh_order, spec.path_seed)), tuple(signals[1:]))


def _channel(period: NDArray[np.float64], channel: int, revs: NDArray[np.float64], rel: NDArray[np.float64],
             mesh_phase: NDArray[np.float64], shaft_hz: float, mesh_order: int, periods: int, k_max: int,
             spec: SynthesisSpec, noise_rng: np.random.Generator) -> NDArray[np.float32]:
    """One sensor's channel: its period through its own path, the other meshes and its noise."""
    path_rng = _stream(spec.path_seed, 1, channel)
    coeff = np.fft.rfft(period - period.mean()) / period.size
    k = np.arange(1, k_max + 1)
    # each line at its own frequency through the path (a span of several periods has lines between
    # the mesh harmonics); the path at the mean speed, which the record's slow wander barely moves
    path = spec.gain * transfer_path(k * shaft_hz * mesh_order / periods, spec.path_seed, channel)
    # the path-shaped period, band-limited below Nyquist, read at the instantaneous mesh phase
    shaped = np.zeros(period.size // 2 + 1, dtype=complex)
    shaped[k] = coeff[k] * path
    table = np.fft.irfft(shaped * period.size, n=period.size)
    phase = mesh_phase * period.size
    i0 = phase.astype(np.int64) % period.size
    frac = phase - np.floor(phase)
    signal = table[i0] * (1 - frac) + table[(i0 + 1) % period.size] * frac
    h1 = 2 * abs(shaped[periods])
    for order in spec.other_mesh_orders:
        if order * shaft_hz * float(rel.max()) < 0.5 * spec.fs_hz:
            level = spec.other_mesh_level * h1 * math.exp(PATH_GAIN_SIGMA * path_rng.standard_normal())
            signal = signal + level * np.cos(2 * np.pi * order * revs + path_rng.uniform(0, 2 * np.pi))
    power = float(np.mean(signal**2))
    n = signal.size
    noise = noise_rng.standard_normal(n) * math.sqrt(power / 10 ** (spec.snr_db / 10)) if power > 0 else np.zeros(n)
    return (signal + noise).astype(np.float32)
