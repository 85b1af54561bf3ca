"""What the twin commands show: resolve the user's choice of gearbox, stage and operating point,
and turn twin results into the JSON payloads of the CLI contract (units converted here, at the edge).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from collections.abc import Sequence
from typing import Any

import numpy as np

from twin.contact import mesh_frequency_hz
from twin.errors import SpecError
from twin.geometry import MeshGeometry, mesh_geometry, total_contact_line_length
from twin.lubrication import PAPER_LAMBDA, LubricationResult
from twin.presets import preset
from twin.spec import Convention, Gearbox, GearPair, GearTrain, OperatingPoint
from twin.synthesis import SynthesisSpec, SyntheticRecord, synthesize
from twin.curves import CurveSettings, TwinCurve, WearState, twin_curve, wear_states
from twin.dynamics import DynamicsSpec, MeshExcitation, Sensor, default_dynamics_spec
from twin.kinematics import train_markers
from twin.sensors import signal_at
from twin.shooting import steady_response
from twin.imperfections import WEAR_STEP, GearImperfections, imperfect_period
from twin.stiffness import FlankWear, MeshStiffness, StiffnessSettings, equivalent_mass, gear_body, mesh_damping, mesh_stiffness
from twin.wear import WearResult, WearSettings, simulate_wear

from service.analysis.gearfile import load_gearbox

DEFAULT_PRESET = "paper-gb2-stage1"
#: The wear limit an analysis assumes unless told (the default severe threshold), um.
DEFAULT_WEAR_LIMIT_UM = 20.0


@dataclass(frozen=True, slots=True)
class TwinContext:
    """One monitored pair at one operating point, as the user chose it."""

    source: str
    gearbox: Gearbox
    stage_index: int
    pair: GearPair
    op: OperatingPoint
    geometry: MeshGeometry
    reference_op: OperatingPoint
    #: the torques the analysis may meet (its curve's torque axis); None: the reference x [0.5, 1.5]
    torque_range_nm: tuple[float, float] | None = None
    #: the wear limit of the monitored flank, um: the analysis curve reaches past it
    wear_limit_um: float = DEFAULT_WEAR_LIMIT_UM
    #: the sensors' positions, the curve's first; empty: the one sensor at driven_y
    positions: tuple[Sensor, ...] = ()

    @property
    def label(self) -> str:
        return f"{self.source} stage {self.stage_index + 1}: {self.pair.driver.teeth}/{self.pair.driven.teeth}"


def resolve(
    preset_name: str | None = None,
    gear_file: str | Path | None = None,
    stage: int | None = None,
    convention: Convention | None = None,
    speed_rpm: float | None = None,
    torque_nm: float | None = None,
) -> TwinContext:
    """The pair and operating point for the CLI options (``stage`` 1-based; defaults from the gearbox)."""
    if preset_name is not None and gear_file is not None:
        raise SpecError("--preset/--gear-file", f"{preset_name} / {gear_file}", "give one of them, not both")
    if gear_file is not None:
        box, source = load_gearbox(gear_file), str(gear_file)
    else:
        box, source = preset(preset_name or DEFAULT_PRESET), preset_name or DEFAULT_PRESET
    return context_for(box, source, stage, convention, speed_rpm, torque_nm)


def context_for(box: Gearbox, source: str, stage: int | None = None, convention: Convention | None = None,
                speed_rpm: float | None = None, torque_nm: float | None = None) -> TwinContext:
    """The context of a gearbox already in hand (``stage`` 1-based)."""
    index = box.monitored_stage if stage is None else stage - 1
    pair = box.stage(index)
    if convention is not None:
        pair = pair.with_convention(convention)
    op = reference = box.stage_operating_point(index)
    if speed_rpm is not None:
        if not (math.isfinite(speed_rpm) and speed_rpm > 0):
            raise SpecError("--speed-rpm", speed_rpm, "must be a number > 0")
        op = replace(op, speed_rpm=speed_rpm)
    if torque_nm is not None:
        if not (math.isfinite(torque_nm) and torque_nm >= 0):
            raise SpecError("--torque-nm", torque_nm, "must be a number >= 0")
        op = replace(op, torque_nm=torque_nm)
    return TwinContext(source, box, index, pair, op, mesh_geometry(pair), reference)


def _mm(x: float) -> float:
    return float(x) * 1e3


def _pair_mm(values: tuple[float, float]) -> dict[str, float]:
    return {"driver": _mm(values[0]), "driven": _mm(values[1])}


def geometry_payload(ctx: TwinContext) -> dict[str, Any]:
    g, pair, op = ctx.geometry, ctx.pair, ctx.op
    phase = np.linspace(0.0, 1.0, 2048, endpoint=False)
    length = total_contact_line_length(g, phase)
    return {
        "source": ctx.source,
        "stage": ctx.stage_index + 1,
        "name": pair.name,
        "teeth": {"driver": g.teeth[0], "driven": g.teeth[1]},
        "convention": g.convention,
        "normal_module_mm": _mm(g.normal_module_m),
        "transverse_module_mm": _mm(g.transverse_module_m),
        "helix_angle_deg": math.degrees(g.helix_angle_rad),
        "base_helix_angle_deg": math.degrees(g.base_helix_angle_rad),
        "normal_pressure_angle_deg": math.degrees(g.normal_pressure_angle_rad),
        "transverse_pressure_angle_deg": math.degrees(g.transverse_pressure_angle_rad),
        "operating_pressure_angle_deg": math.degrees(g.operating_pressure_angle_rad),
        "face_width_mm": _mm(g.face_width_m),
        "centre_distance_mm": _mm(g.centre_distance_m),
        "standard_centre_distance_mm": _mm(g.standard_centre_distance_m),
        "profile_shift": {"driver": g.profile_shift[0], "driven": g.profile_shift[1]},
        "reference_radius_mm": _pair_mm(g.reference_radius_m),
        "base_radius_mm": _pair_mm(g.base_radius_m),
        "tip_radius_mm": _pair_mm(g.tip_radius_m),
        "root_radius_mm": _pair_mm(g.root_radius_m),
        "base_pitch_transverse_mm": _mm(g.base_pitch_transverse_m),
        "base_pitch_normal_mm": _mm(g.base_pitch_normal_m),
        "line_of_action_mm": _mm(g.line_of_action_m),
        "path_of_contact_mm": {
            "start": _mm(g.start_of_contact_m),
            "end": _mm(g.end_of_contact_m),
            "start_feasible": _mm(g.path_start_m),
            "end_feasible": _mm(g.path_end_m),
            "pitch_point": _mm(g.pitch_point_m),
        },
        "transverse_contact_ratio": g.transverse_contact_ratio,
        "transverse_contact_ratio_feasible": g.transverse_contact_ratio_feasible,
        "overlap_ratio": g.overlap_ratio,
        "total_contact_ratio": g.total_contact_ratio,
        "interference": g.interference,
        "contact_line_length_mm": {
            "mean": _mm(length.mean()),
            "max": _mm(length.max()),
            "min": _mm(length.min()),
        },
        "mesh_frequency_hz": mesh_frequency_hz(pair, op),
        "mesh_period_ms": 1e3 / mesh_frequency_hz(pair, op) if op.speed_rad_s > 0 else None,
        "shaft_speeds_rpm": {"driver": op.speed_rpm, "driven": op.speed_rpm / pair.gear_ratio},
        "torque_nm": {"driver": op.torque_nm, "driven": op.torque_nm * pair.gear_ratio},
        "warnings": list(g.warnings),
    }


def lubrication_payload(ctx: TwinContext, result: LubricationResult) -> dict[str, Any]:
    return {
        "source": ctx.source,
        "stage": ctx.stage_index + 1,
        "convention": ctx.geometry.convention,
        "formula": result.formula,
        "lambda_pitch": result.lambda_pitch,
        "lambda_min": result.lambda_min,
        "lambda_max": result.lambda_max,
        "regime": result.regime,
        "film_thickness_pitch_um": result.film_thickness_pitch_m * 1e6,
        "composite_roughness_um": result.composite_roughness_m * 1e6,
        "load_per_length_n_per_mm": result.load_per_length_n_m * 1e-3,
        "loa_position_mm": (result.s_m * 1e3).tolist(),
        "lambda": result.lambda_.tolist(),
        "known_discrepancy": {
            "paper_lambda": PAPER_LAMBDA,
            "note": "The paper's Fig. 4 values are not reproducible from its stated inputs under any "
            "convention checked (docs/model.md section 3, Lubrication: known discrepancy); gearwatch evaluates Eq. 3 as printed.",
        },
    }


def wear_payload(ctx: TwinContext, result: WearResult) -> dict[str, Any]:
    profile_mm = (result.profile_s_m * 1e3).tolist()
    width_mm = (result.width_z_m * 1e3).tolist()
    last = result.depth_m[-1] * 1e6
    members = {
        name: {
            "teeth": ctx.geometry.teeth[i],
            "max_depth_um": float(last[i].max()),
            "depth_um": last[i].tolist(),
            "profile_mm": profile_mm,
            "width_mm": width_mm,
        }
        for i, name in enumerate(("driver", "driven"))
    }
    s = result.settings
    return {
        "source": ctx.source,
        "stage": ctx.stage_index + 1,
        "convention": ctx.geometry.convention,
        "hours": result.hours.tolist(),
        "max_depth_um": (result.max_depth_m * 1e6).tolist(),
        "max_depth_member": result.max_depth_member,
        "max_depth_region": result.max_depth_region,
        "max_depth_position_mm": result.max_depth_position_m * 1e3,
        "dry_archard_max_depth_um": (result.dry_archard_max_depth_m * 1e6).tolist(),
        "pitch_point_mm": result.pitch_point_m * 1e3,
        "profile_mm": profile_mm,
        "width_mm": width_mm,
        "members": members,
        "grid": {"profile": s.profile_cells, "width": s.width_cells},
        "asperity_variant": s.asperity_variant,
        "updates": result.updates,
        "mean_update_interval_mesh_cycles": result.mean_update_cycles,
        "operating_point": {"speed_rpm": ctx.op.speed_rpm, "torque_nm": ctx.op.torque_nm,
                            "bulk_temperature_c": ctx.op.bulk_temperature_k - 273.15},
    }


@dataclass(frozen=True, slots=True)
class StiffnessStates:
    """Mesh stiffness of one pair at a series of wear states (operating hours at ``ctx.op``)."""

    hours: list[float]
    wear_max_depth_m: list[float]
    results: list[MeshStiffness]
    healthy: MeshStiffness


def stiffness_states(ctx: TwinContext, hours: list[float], settings: StiffnessSettings,
                     wear_settings: WearSettings | None = None, progress=None) -> StiffnessStates:
    """Healthy stiffness, and that of the wear model's flanks at every requested hour (0 h: healthy)."""
    healthy = mesh_stiffness(ctx.geometry, ctx.pair, ctx.op, settings)
    worn_hours = [h for h in hours if h > 0]
    wear = (simulate_wear(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, worn_hours, wear_settings,
                          progress=progress) if worn_hours else None)
    results, depths = [], []
    for h in hours:
        if h > 0 and wear is not None:
            i = worn_hours.index(h)
            flank = FlankWear(wear.profile_s_m, wear.width_z_m, wear.depth_m[i])
            results.append(mesh_stiffness(ctx.geometry, ctx.pair, ctx.op, settings, wear=flank))
            depths.append(flank.max_depth_m)
        else:
            results.append(healthy)
            depths.append(0.0)
    return StiffnessStates(hours, depths, results, healthy)


def stiffness_payload(ctx: TwinContext, states: StiffnessStates, damping_ratio: float) -> dict[str, Any]:
    res, healthy = states.results, states.healthy
    bodies = [gear_body(ctx.geometry, ctx.pair, m) for m in (0, 1)]
    m_e = equivalent_mass(bodies[0].inertia_kg_m2, bodies[1].inertia_kg_m2, *ctx.geometry.base_radius_m)
    cos2 = math.cos(ctx.geometry.base_helix_angle_rad) ** 2
    loaded = healthy.single_pair_n_per_m[healthy.single_pair_n_per_m > 0]
    return {
        "source": ctx.source,
        "stage": ctx.stage_index + 1,
        "convention": ctx.geometry.convention,
        "direction": healthy.direction,
        "normal_to_transverse_factor": 1 / cos2,
        "hours": states.hours,
        "wear_max_depth_um": [d * 1e6 for d in states.wear_max_depth_m],
        "mean_n_per_m": [r.mean_n_per_m for r in res],
        "max_n_per_m": [r.max_n_per_m for r in res],
        "min_n_per_m": [r.min_n_per_m for r in res],
        "peak_to_peak_ratio": [r.peak_to_peak_ratio for r in res],
        "geometric_mean_n_per_m": [float(r.geometric_n_per_m.mean()) for r in res],
        "static_te_mean_um": [float(r.static_te_m.mean()) * 1e6 for r in res],
        "static_te_peak_to_peak_um": [float(np.ptp(r.static_te_m)) * 1e6 for r in res],
        "harmonics_n_per_m": [r.harmonics().tolist() for r in res],
        "mesh_phase": healthy.mesh_phase.tolist(),
        "total_n_per_m": healthy.total_n_per_m.tolist(),
        "single_pair_max_n_per_m": float(loaded.max()),
        "single_pair_mean_n_per_m": float(loaded.mean()),
        "compliance_mean_m2_per_n": healthy.compliance_mean,
        "transmitted_force_n": healthy.transmitted_force_n,
        "mesh_damping": {
            "damping_ratio": damping_ratio,
            "equivalent_mass_kg": m_e,
            "mean_n_s_per_m": float(mesh_damping(healthy.total_n_per_m, m_e, damping_ratio).mean()),
        },
        "gear_bodies": {name: {"mass_kg": b.mass_kg, "inertia_kg_m2": b.inertia_kg_m2}
                        for name, b in zip(("driver", "driven"), bodies)},
    }


def dynamics_spec(ctx: TwinContext, changes: dict[str, float] | None = None) -> DynamicsSpec:
    spec = default_dynamics_spec(ctx.geometry, ctx.pair)
    return spec.with_values(changes) if changes else spec


def params_payload(ctx: TwinContext) -> dict[str, Any]:
    return dynamics_spec(ctx).parameters()


def curve_states(ctx: TwinContext, hours: list[float] | None, depths_um: list[float] | None,
                 progress=None) -> list[WearState]:
    """Wear states at the reference operating point of the stage (the preset's or the file's)."""
    return wear_states(ctx.geometry, ctx.pair, ctx.reference_op, ctx.gearbox.lubricant, hours=hours,
                       depths_m=None if depths_um is None else [d * 1e-6 for d in depths_um], progress=progress)


def build_curve(ctx: TwinContext, states: list[WearState], settings: CurveSettings,
                spec: DynamicsSpec | None = None, sensor: Sensor | None = None) -> TwinCurve:
    return twin_curve(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, states, spec or dynamics_spec(ctx),
                      sensor, settings, reference_op=ctx.reference_op)


PAPER_FIG14 = "the paper's Fig. 14 (simulated) and Fig. 18 (measured) show all four harmonics rising with wear"


def curves_payload(ctx: TwinContext, curve: TwinCurve) -> dict[str, Any]:
    solvers = sorted(set(curve.solvers))
    return {
        "source": ctx.source,
        "stage": ctx.stage_index + 1,
        "convention": ctx.geometry.convention,
        "hours": curve.hours.tolist(),
        "wear_depth_um": curve.wear_depth_um.tolist(),
        "mesh_frequency_hz": curve.mesh_frequency_hz,
        "amplitudes": curve.amplitudes_m_s2.tolist(),
        "integral_vibration": curve.integral_vibration_m_s2.tolist(),
        "units": "m/s^2",
        "sensor": {"label": curve.sensor.label, "weights": dict(curve.sensor.weights)},
        "solver": solvers[0] if len(solvers) == 1 else "; ".join(solvers),
        "solvers": list(curve.solvers),
        "periodic": all(curve.periodic),
        "periodic_states": list(curve.periodic),
        "wear_coupling": curve.wear_coupling,
        "trends": curve.trends(),
        "paper": PAPER_FIG14,
        "speed_rpm": curve.speed_rpm,
        "torque_nm": curve.torque_nm,
        "reference_operating_point": {"speed_rpm": ctx.reference_op.speed_rpm, "torque_nm": ctx.reference_op.torque_nm},
        "input_hash": curve.input_hash,
    }


@dataclass(frozen=True, slots=True)
class Simulation:
    record: SyntheticRecord
    state: WearState
    solver: str
    spec: DynamicsSpec
    #: the response is a stable period-1 orbit (False: the synchronous average of a settled one)
    periodic: bool = True


def simulate_record(ctx: TwinContext, *, hours: float | None, depth_um: float | None, synthesis: SynthesisSpec,
                    changes: dict[str, float] | None = None, sensors: Sequence[Sensor] = (),
                    settings: CurveSettings | None = None, progress=None,
                    imperfections: GearImperfections | None = None, state: WearState | None = None) -> Simulation:
    """One synthetic record for a wear state; ``changes`` alter the dynamics for this record only
    (deliberate model mismatch against the twin); ``progress``: called with the fraction of the wear
    simulation done. ``state``: the wear state itself, made beforehand (then ``hours`` and
    ``depth_um`` are None): many records of one machine share one wear simulation. ``sensors``:
    the positions to record (default the one at ``driven_y``), one channel each from one solve."""
    settings = settings or CurveSettings(harmonics=1)
    if state is None:
        if (hours is None) == (depth_um is None):
            raise SpecError("--hours/--depth-um", (hours, depth_um), "give exactly one of them")
        state = curve_states(ctx, None if hours is None else [hours], None if depth_um is None else [depth_um],
                             progress=progress)[0]
    spec = dynamics_spec(ctx, changes)
    stiff = mesh_stiffness(ctx.geometry, ctx.pair, ctx.reference_op, settings.stiffness_settings(), wear=state.wear)
    exc = MeshExcitation.from_stiffness(stiff, ctx.geometry, settings.wear_coupling)
    positions = list(sensors) or [Sensor()]
    resp = steady_response(exc, spec, ctx.geometry, ctx.pair, ctx.op, positions[0])
    shaft_hz = ctx.op.speed_rad_s / (2 * math.pi)
    signal, periods = np.stack([resp.sensor_m_s2, *[signal_at(resp, s) for s in positions[1:]]]), 1
    if imperfections is not None and not imperfections.ideal:
        # the imperfect teeth's repeat span is a solve of its own per position
        spans = [imperfect_signal(ctx, state, stiff, exc, spec, row, imperfections, settings, s)
                 for row, s in zip(signal, positions)]
        signal, periods = np.stack([x for x, _ in spans]), spans[0][1]
    record = synthesize(signal if len(positions) > 1 else signal[0], shaft_hz, ctx.pair.driver.teeth, synthesis,
                        wear_depth_um=state.max_depth_m * 1e6, hours=state.hours, periods=periods)
    return Simulation(record, state, resp.solver, spec, resp.periodic)


def imperfect_signal(ctx: TwinContext, state: WearState, stiff: MeshStiffness, exc: MeshExcitation, spec: DynamicsSpec,
                     healthy: np.ndarray, imperfections: GearImperfections, settings: CurveSettings,
                     sensor: Sensor | None) -> tuple[np.ndarray, int]:
    """The sensor signal of imperfect gears over their repeat span (:mod:`twin.imperfections`); the
    wear scatter's slope from the same state with every depth times (1 + WEAR_STEP)."""
    more_worn = None
    if imperfections.wear_scatter_pct and state.wear is not None and state.max_depth_m > 0:
        worn = FlankWear(state.wear.profile_s_m, state.wear.width_z_m, state.wear.depth_m * (1 + WEAR_STEP))
        stiff2 = mesh_stiffness(ctx.geometry, ctx.pair, ctx.reference_op, settings.stiffness_settings(), wear=worn)
        exc2 = MeshExcitation.from_stiffness(stiff2, ctx.geometry, settings.wear_coupling)
        more_worn = steady_response(exc2, spec, ctx.geometry, ctx.pair, ctx.op, sensor).sensor_m_s2
    return imperfect_period(healthy, exc, stiff, spec, ctx.geometry, ctx.pair, ctx.op, imperfections, sensor,
                            more_worn=more_worn)


def spectrum_markers(machine: Gearbox | GearTrain, stage_index: int, max_order: float) -> list[dict[str, Any]]:
    """The train's kinematic lines up to ``max_order`` (:func:`twin.kinematics.train_markers`:
    every shaft, every mesh with its shaft sidebands, the gear file's bearings' defect orders) in
    orders of stage ``stage_index``'s driver shaft (a gearless machine: its one shaft), the axis of
    the order and envelope spectra (times ``shaft_hz`` for the Hz spectrum): ``order``, ``kind``, ``label``."""
    return [{"order": m.order, "kind": m.kind, "label": m.label}
            for m in train_markers(machine, stage_index, max_order)]

