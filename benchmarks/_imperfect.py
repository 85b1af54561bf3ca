"""Synthetic records of one machine with imperfect gears, for the change and local-fault benchmarks:
the repeat-span signal of each (wear depth, damage, torque) is solved once and synthesised for many
seeds (the noise and the speed wander are the only per-record draws)."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np

from dsp.localfault import ShaftAverage, shaft_average
from dsp.speed import pulse_times, speed_from_pulses
from service.twin_views import TwinContext, curve_states, dynamics_spec, imperfect_signal, resolve
from twin.curves import CurveSettings
from twin.dynamics import MeshExcitation, steady_response
from twin.imperfections import GearImperfections, ToothDamage
from twin.spec import OperatingPoint
from twin.stiffness import mesh_stiffness
from twin.synthesis import SynthesisSpec, SyntheticRecord, synthesize

PRESET = "paper-gb2-stage1"
#: The benchmark machine's gears: ISO 1328 grade 5-6 for module 2 (single pitch 3-5 um is the
#: tolerance, the RMS of a good gear well under it), run-out 5 um, 5 % wear scatter.
MACHINE = GearImperfections(wear_scatter_pct=5.0, pitch_error_um=1.0, runout_um=5.0, seed=7)


def context(torque_factor: float = 1.0) -> TwinContext:
    ctx = resolve(PRESET)
    return replace(ctx, op=replace(ctx.op, torque_nm=ctx.op.torque_nm * torque_factor))


@lru_cache(maxsize=64)
def period_signal(depth_um: float, damage: tuple[tuple[str, int, float], ...] = (), torque_factor: float = 1.0,
                  ideal: bool = False) -> tuple[np.ndarray, int]:
    ctx = context(torque_factor)
    settings = CurveSettings(harmonics=1)
    state = curve_states(ctx, None, [depth_um])[0]
    spec = dynamics_spec(ctx)
    stiff = mesh_stiffness(ctx.geometry, ctx.pair, ctx.reference_op, settings.stiffness_settings(), wear=state.wear)
    exc = MeshExcitation.from_stiffness(stiff, ctx.geometry, settings.wear_coupling)
    resp = steady_response(exc, spec, ctx.geometry, ctx.pair, ctx.op)
    imp = GearImperfections() if ideal else MACHINE
    imp = replace(imp, damage=tuple(ToothDamage(m, t, p) for m, t, p in damage))
    if imp.ideal:
        return resp.sensor_m_s2, 1
    return imperfect_signal(ctx, state, stiff, exc, spec, resp.sensor_m_s2, imp, settings, None)


def record(signal: tuple[np.ndarray, int], *, seed: int, snr_db: float = 20.0, duration_s: float = 20.0,
           fs_hz: float = 25600.0, path_seed: int = 3) -> SyntheticRecord:
    ctx = context()
    shaft_hz = ctx.op.speed_rad_s / (2 * math.pi)
    spec = SynthesisSpec(duration_s=duration_s, fs_hz=fs_hz, snr_db=snr_db, path_seed=path_seed, seed=seed,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(ctx.stage_index))
    sig, periods = signal
    return synthesize(sig, shaft_hz, ctx.pair.driver.teeth, spec, periods=periods)


def averages(rec: SyntheticRecord) -> list[ShaftAverage]:
    ctx = context()
    speed = speed_from_pulses(pulse_times(rec.tacho, rec.fs_hz))
    x = rec.vibration.astype(float)
    z1, z2 = ctx.pair.driver.teeth, ctx.pair.driven.teeth
    return [shaft_average(x, rec.fs_hz, speed, name="driver", order=1.0, teeth=z1),
            shaft_average(x, rec.fs_hz, speed, name="driven", order=z1 / z2, teeth=z2)]
