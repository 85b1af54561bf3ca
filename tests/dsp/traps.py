"""Synthetic speed traps on the twin's records with the tacho removed:
each builder returns (vibration, fs, true mean shaft speed in Hz, true angle function)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from dsp.speed import pulse_times, speed_from_pulses
from dsp.speedsearch import Kinematics
from service.analysis.twin_views import TwinContext, resolve, simulate_record
from twin.synthesis import SynthesisSpec

FS = 25600.0


@dataclass(frozen=True)
class Trap:
    vibration: NDArray[np.float64]
    fs_hz: float
    shaft_hz: float  # the true mean speed
    revs: NDArray[np.float64]  # the true shaft angle at every sample, revolutions
    mesh_amplitude: float  # the strongest mesh harmonic's amplitude


def kinematics(ctx: TwinContext) -> Kinematics:
    """The gearbox's orders as the service passes them (teeth, other shafts, other meshes)."""
    pair = ctx.pair
    return Kinematics(pair.driver.teeth, (pair.driver.teeth / pair.driven.teeth,),
                      ctx.gearbox.other_mesh_orders(ctx.stage_index))


def base(seed: int, *, snr_db: float = 20.0, drift_pct: float = 0.0, fluctuation_pct: float = 0.2,
         duration_s: float = 8.0, speed_rpm: float | None = None, depth_um: float = 4.0,
         preset: str = "paper-gb2-stage1") -> Trap:
    ctx = resolve(preset, speed_rpm=speed_rpm)
    spec = SynthesisSpec(duration_s=duration_s, fs_hz=FS, snr_db=snr_db, seed=seed, path_seed=seed,
                         speed_drift_pct=drift_pct, speed_fluctuation_pct=fluctuation_pct,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(ctx.stage_index))
    rec = simulate_record(ctx, hours=None, depth_um=depth_um, synthesis=spec).record
    profile = speed_from_pulses(pulse_times(rec.tacho.astype(float), FS))
    t = np.arange(rec.vibration.size) / FS
    revs = np.interp(t, profile.knot_t_s, profile.knot_rev)
    # extrapolate linearly beyond the first and last pulse
    revs = np.where(t < profile.knot_t_s[0], (t - profile.knot_t_s[0]) * profile.shaft_hz, revs)
    revs = np.where(t > profile.knot_t_s[-1], profile.knot_rev[-1] + (t - profile.knot_t_s[-1]) * profile.shaft_hz, revs)
    x = rec.vibration.astype(np.float64)
    spec_x = np.abs(np.fft.rfft(x)) * 2 / x.size
    f = np.fft.rfftfreq(x.size, 1 / FS)
    mesh = rec.mesh_frequency_hz * (1 + drift_pct / 200)
    k_max = int(0.45 * FS / mesh)
    # the strongest mesh harmonic: the line power within +-1 % of each harmonic
    amps = [np.sqrt(np.sum(spec_x[(f > k * mesh * 0.99) & (f < k * mesh * 1.01)] ** 2)) for k in range(1, k_max + 1)]
    true_mean = float((revs[-1] - revs[0]) / (t[-1] - t[0]))
    return Trap(x, FS, true_mean, revs, float(max(amps)))


def with_lines(trap: Trap, lines: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]) -> Trap:
    t = np.arange(trap.vibration.size) / trap.fs_hz
    return Trap(trap.vibration + lines(t, trap.revs), trap.fs_hz, trap.shaft_hz, trap.revs, trap.mesh_amplitude)


def mains(trap: Trap, hz: float) -> Trap:
    """Mains at ``hz`` (slightly off nominal) with 10 harmonics, each 20 dB over the strongest mesh harmonic."""
    a = 10 * trap.mesh_amplitude
    return with_lines(trap, lambda t, _: sum(a * np.cos(2 * np.pi * n * hz * t + n) for n in range(1, 11)))


def shaft_harmonics(trap: Trap) -> Trap:
    """Shaft orders 1-10, each twice the strongest mesh harmonic."""
    a = 2 * trap.mesh_amplitude
    return with_lines(trap, lambda _, r: sum(a * np.cos(2 * np.pi * h * r + 0.7 * h) for h in range(1, 11)))


def bearing_comb(trap: Trap, order: float = 3.585, lines: int = 20) -> Trap:
    """A bearing's tone comb (outer-race order 3.585, 20 harmonics) as strong as the strongest mesh harmonic."""
    a = trap.mesh_amplitude
    return with_lines(trap, lambda _, r: sum(a * np.cos(2 * np.pi * k * order * r + k) for k in range(1, lines + 1)))


def without_first_mesh_harmonic(trap: Trap, teeth: int) -> Trap:
    """The first mesh harmonic (+-3 % band) notched out."""
    x = np.fft.rfft(trap.vibration)
    f = np.fft.rfftfreq(trap.vibration.size, 1 / trap.fs_hz)
    m = teeth * trap.shaft_hz
    x[(f > 0.97 * m) & (f < 1.03 * m)] = 0
    return Trap(np.fft.irfft(x, n=trap.vibration.size), trap.fs_hz, trap.shaft_hz, trap.revs, trap.mesh_amplitude)
