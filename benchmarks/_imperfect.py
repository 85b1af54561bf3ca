"""Synthetic records of one machine with imperfect gears, for the change and local-fault benchmark:
the healthy response and the one-engagement kernels (twin/imperfections.py) are solved once per
torque and stiffness loss, then placed for any damaged tooth and synthesised for many seeds (the
noise and the speed wander are the only per-record draws)."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np

from dsp.recording import Channel, Recording, build_recording
from service.analysis.twin_views import TwinContext, curve_states, dynamics_spec, resolve
from twin.curves import CurveSettings
from twin.dynamics import MeshExcitation
from twin.imperfections import (UNIT_GAP_M, WEAR_STEP, GearImperfections, place_cycles, cycle_sequences, one_cycle_response,
                                pair_share, response_periods)
from twin.shooting import steady_response
from twin.stiffness import FlankWear, mesh_stiffness
from twin.synthesis import SynthesisSpec, synthesize

PRESET = "paper-gb2-stage1"
#: The benchmark machine's gears: 5 % wear scatter, 1 um RMS tooth position error (a good gear of
#: ISO 1328 grade 5-6 at module 2, whose single-pitch tolerance is 4-6 um), 5 um run-out.
MACHINE = GearImperfections(wear_scatter_pct=5.0, pitch_error_um=1.0, runout_um=5.0, seed=7)
PATH_SEED = 3


def context(torque_factor: float = 1.0) -> TwinContext:
    ctx = resolve(PRESET)
    return replace(ctx, op=replace(ctx.op, torque_nm=ctx.op.torque_nm * torque_factor))


@lru_cache(maxsize=16)
def _parts(depth_um: float, torque_factor: float):
    ctx = context(torque_factor)
    settings = CurveSettings(harmonics=1)
    state = curve_states(ctx, None, [depth_um])[0]
    spec = dynamics_spec(ctx)
    stiff = mesh_stiffness(ctx.geometry, ctx.pair, ctx.reference_op, settings.stiffness_settings(), wear=state.wear)
    exc = MeshExcitation.from_stiffness(stiff, ctx.geometry, settings.wear_coupling)
    healthy = steady_response(exc, spec, ctx.geometry, ctx.pair, ctx.op).sensor_m_s2
    share = pair_share(stiff, exc.phase.size)
    unit = one_cycle_response(exc, share, spec, ctx.geometry, ctx.pair, ctx.op, None, healthy, gap_n_m=UNIT_GAP_M)
    slope = None
    if depth_um > 0:
        w = state.wear
        worn = FlankWear(w.profile_s_m, w.width_z_m, w.depth_m * (1 + WEAR_STEP))
        s2 = mesh_stiffness(ctx.geometry, ctx.pair, ctx.reference_op, settings.stiffness_settings(), wear=worn)
        more = steady_response(MeshExcitation.from_stiffness(s2, ctx.geometry, settings.wear_coupling), spec,
                               ctx.geometry, ctx.pair, ctx.op).sensor_m_s2
        slope = (more - healthy) / WEAR_STEP
    return ctx, exc, spec, healthy, share, unit, slope


@lru_cache(maxsize=16)
def _damage_kernel(depth_um: float, torque_factor: float, loss_pct: float) -> np.ndarray:
    ctx, exc, spec, healthy, share, _, _ = _parts(depth_um, torque_factor)
    return one_cycle_response(exc, share, spec, ctx.geometry, ctx.pair, ctx.op, None, healthy,
                              stiffness_loss=loss_pct / 100)


def period_signal(depth_um: float = 0.0, torque_factor: float = 1.0, damage: tuple[str, int, float] | None = None,
                  ideal: bool = False) -> tuple[np.ndarray, int]:
    """The repeat-span sensor signal of the benchmark machine (``damage``: member, tooth, loss %),
    assembled as twin.imperfections.imperfect_period does."""
    ctx, exc, spec, healthy, share, unit, slope = _parts(depth_um, torque_factor)
    if ideal:
        return healthy, 1
    z1, z2 = ctx.pair.driver.teeth, ctx.pair.driven.teeth
    periods = response_periods(MACHINE, z1, z2)
    steps = healthy.size
    seq = cycle_sequences(MACHINE, z1, z2, ctx.geometry)
    out = np.tile(healthy, periods) + place_cycles(unit, seq.te_n_m / UNIT_GAP_M, steps)
    if slope is not None:
        out += place_cycles(share[:: exc.phase.size // steps], seq.wear_eps, steps) * np.tile(slope, periods)
    if damage is not None:
        member, tooth, loss = damage
        engaged = (seq.driver_tooth if member == "driver" else seq.driven_tooth) == tooth
        out += place_cycles(_damage_kernel(depth_um, torque_factor, loss), engaged.astype(float), steps)
    return out, periods


def recording(signal: tuple[np.ndarray, int], *, seed: int, snr_db: float = 20.0, duration_s: float = 12.0,
              fs_hz: float = 25600.0) -> Recording:
    ctx = context()
    shaft_hz = ctx.op.speed_rad_s / (2 * math.pi)
    spec = SynthesisSpec(duration_s=duration_s, fs_hz=fs_hz, snr_db=snr_db, path_seed=PATH_SEED, seed=seed,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(ctx.stage_index))
    sig, periods = signal
    r = synthesize(sig, shaft_hz, ctx.pair.driver.teeth, spec, periods=periods)
    return build_recording(r.fs_hz, [Channel("vibration", r.vibration.astype(float)),
                                     Channel("tacho", r.tacho.astype(float))])
