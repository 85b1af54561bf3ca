"""The analysis pipeline that wires the twin and the DSP together: twin curves for a gear pair at
an operating point (cached on disk by their input hash), baselines into a calibration, a record
into an analysis."""

from __future__ import annotations

import io
import math
import os
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dsp.analysis import SPEED_TOLERANCE_PCT, Analysis, AnalysisOptions, BaselineData, Measurement, analyze, measure
from dsp.recording import Recording
from dsp.wear import DEFAULT_THRESHOLDS_UM, STATE_MIN_PROBABILITY
from dsp.wear import BaselineHarmonics, Calibration, CurveArrays, calibrate
from twin.curves import CurveSettings, excitations_while_carrying, fingerprint, twin_curves, wear_states
from twin.dynamics import Sensor
from twin.feasibility import BuildEstimate, estimate_build
from twin.sensors import DEFAULT_POSITION, position_label

from service.errors import ServiceError
from service.analysis.gearbox_description import train_options
from service.analysis.twin_views import TwinContext, dynamics_spec

#: Wear states of the analysis curve (maximum depth, um): dense where wear starts; past the last,
#: steps of EXTENSION_STEP_UM doubling every doubling of depth, up to the first at or past
#: CURVE_REACH x the wear limit (a longer limit only changes the curve when it needs more states).
ANALYSIS_DEPTHS_UM = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)
EXTENSION_STEP_UM = 5.0
CURVE_REACH = 1.5
#: What ends a curve that reaches CURVE_REACH x the limit (else twin.curves says why the flank stops
#: carrying, or the wear model's reach).
REACH_REASON = f"{CURVE_REACH:g} x wear limit"
MODEL_REACH_REASON = "the wear model's reach"
#: Harmonics the analysis curve holds; a record uses those below 45 % of its fs.
ANALYSIS_HARMONICS = 64
SPEED_MISMATCH_WARN = 0.02
#: The analysis curve's torque axis: this many points, uniform in log torque over the torque range
#: (default the reference torque x these factors, the default operating range), so the fit can
#: profile out the load. A worn mesh responds non-linearly at low load (the wear gap against a
#: smaller static deflection): with 5 linear nodes the interpolated log amplitude at 0.625 x the
#: nominal torque and 10 um was off by up to 0.44 (rms 0.07) over harmonics 1-57; see docs/model.md.
TORQUE_NODES = 9
DEFAULT_TORQUE_FACTORS = (0.5, 1.5)
#: The twin's uncertain dynamic parameters and the ends of their plausible ranges, as factors on the
#: defaults: friction and mesh damping within a factor 2 (published 0.03-0.08 and 0.03-0.1 around
#: 0.05 and 0.07), bearing stiffness +-30 %. The wear interval includes every alternative's estimate.
PARAMETER_ALTERNATIVES: tuple[dict[str, float], ...] = (
    {"friction_coefficient": 0.5},
    {"friction_coefficient": 2.0},
    {"mesh_damping_ratio": 0.5},
    {"mesh_damping_ratio": 2.0},
    {"driver_bearing_radial_n_per_m": 0.7, "driver_bearing_axial_n_per_m": 0.7,
     "driven_bearing_radial_n_per_m": 0.7, "driven_bearing_axial_n_per_m": 0.7},
    {"driver_bearing_radial_n_per_m": 1.3, "driver_bearing_axial_n_per_m": 1.3,
     "driven_bearing_radial_n_per_m": 1.3, "driven_bearing_axial_n_per_m": 1.3},
)


def alternative_labels() -> tuple[str, ...]:
    """Names of the alternative twins, e.g. 'friction_coefficient x2'."""
    def name(alt: dict[str, float]) -> str:
        keys = sorted(alt)
        what = "bearings" if all("bearing" in k for k in keys) else ", ".join(k.replace("_coefficient", "").replace("_ratio", "") for k in keys)
        return f"{what} x{next(iter(alt.values())):g}"
    return tuple(name(a) for a in PARAMETER_ALTERNATIVES)


#: What a curve holds per sensor position (the further positions' under a prefix ``p<i>_``).
POSITION_ARRAYS = ("amplitudes", "alternatives", "torque_amplitudes")


def curve_to_bytes(curve: CurveArrays, key: str) -> bytes:
    """The curve as NPZ bytes (for the disk cache and the database), with its further positions."""
    buf = io.BytesIO()
    more = {f"p{i}_{name}": getattr(c, name) for i, c in enumerate(curve.more, 1) for name in POSITION_ARRAYS}
    positions = {"positions": np.array(curve.positions)} if curve.more or curve.position != DEFAULT_POSITION else {}
    np.savez(buf, key=np.str_(key), depth_um=curve.depth_um, hours=curve.hours, amplitudes=curve.amplitudes,
             alternatives=curve.alternatives, torque_nm=curve.torque_nm, torque_amplitudes=curve.torque_amplitudes,
             nominal_torque_nm=curve.nominal_torque_nm, mesh_hz=curve.mesh_hz, end_reason=np.str_(curve.end_reason),
             **positions, **more)
    return buf.getvalue()


def curve_from_bytes(data: bytes, key: str) -> CurveArrays:
    """Inverse of :func:`curve_to_bytes`; ValueError when the bytes are not the curve of ``key``."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if str(z["key"]) != key:
            raise ValueError("the stored curve belongs to other inputs")
        positions = [str(p) for p in z["positions"]] if "positions" in z.files else [DEFAULT_POSITION]
        first = CurveArrays(z["depth_um"], z["hours"], z["amplitudes"], z["alternatives"], alternative_labels(),
                            z["torque_nm"], z["torque_amplitudes"], float(z["nominal_torque_nm"]), float(z["mesh_hz"]),
                            str(z["end_reason"]), positions[0])
        more = tuple(replace(first, position=p, more=(), **{name: z[f"p{i}_{name}"] for name in POSITION_ARRAYS})
                     for i, p in enumerate(positions[1:], 1))
        return replace(first, more=more)


def curve_torques_nm(ctx: TwinContext) -> tuple[float, ...]:
    """The torque axis of the analysis curve: ``TORQUE_NODES`` points over the context's torque
    range (default its reference torque x ``DEFAULT_TORQUE_FACTORS``), and the context's own torque."""
    ref = ctx.reference_op.torque_nm
    lo, hi = ctx.torque_range_nm or (ref * DEFAULT_TORQUE_FACTORS[0], ref * DEFAULT_TORQUE_FACTORS[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ServiceError(f"torque range {(lo, hi)!r} N m must be 0 < lo < hi")
    nodes = set(np.geomspace(lo, hi, TORQUE_NODES).tolist())
    if lo < ctx.op.torque_nm < hi:  # the nominal as a node, in place of an inner node close to it
        nodes = {t for t in nodes if t in (lo, hi) or abs(math.log(t / ctx.op.torque_nm)) > 0.05} | {ctx.op.torque_nm}
    return tuple(sorted(nodes))


def nominal_curve_torque(ctx: TwinContext) -> float:
    """The torque of the curve's nominal slice (its views, its alternatives): the context's, within the axis."""
    nodes = curve_torques_nm(ctx)
    return float(min(max(ctx.op.torque_nm, nodes[0]), nodes[-1]))


def analysis_depths_um(wear_limit_um: float) -> tuple[float, ...]:
    """The analysis curve's wear states for a wear limit (:data:`ANALYSIS_DEPTHS_UM` and its extension)."""
    if not (math.isfinite(wear_limit_um) and wear_limit_um > 0):
        raise ServiceError(f"wear_limit_um={wear_limit_um!r} must be a positive number")
    depths = list(ANALYSIS_DEPTHS_UM)
    target = CURVE_REACH * wear_limit_um
    while depths[-1] < target - 1e-9:
        step = EXTENSION_STEP_UM * 2 ** max(0, math.floor(math.log2(depths[-1] / ANALYSIS_DEPTHS_UM[-1] + 1e-12)))
        depths.append(depths[-1] + step)
    return tuple(depths)


def curve_key(ctx: TwinContext, settings: CurveSettings) -> str:
    """The cache key: a hash of every input of the curve (its wear states follow the context's wear
    limit), computed without computing the curve."""
    positions = [position_label(p) for p in ctx.positions]
    # the one default sensor keeps the key curves had before sensors had positions
    where = [] if positions in ([], [DEFAULT_POSITION]) else [positions]
    return fingerprint(ctx.pair, ctx.gearbox.lubricant, ctx.reference_op, ctx.op, dynamics_spec(ctx), settings,
                       list(analysis_depths_um(ctx.wear_limit_um)), list(PARAMETER_ALTERNATIVES),
                       list(curve_torques_nm(ctx)), "analysis-curve-3", *where)


def cached_curve(key: str, cache_dir: Path) -> CurveArrays | None:
    """The curve of ``key`` from the disk cache, None when it is not there (a damaged entry is
    recomputed and replaced by :func:`analysis_curve`)."""
    path = Path(cache_dir) / f"curve-{key[:32]}.npz"
    try:
        return curve_from_bytes(path.read_bytes(), key)
    except (OSError, ValueError, KeyError):
        return None


def analysis_curve(ctx: TwinContext, cache_dir: Path | None, *,
                   settings: CurveSettings | None = None) -> tuple[CurveArrays, str, bool]:
    """The twin curve for analysing records of this pair at ``ctx.op``: (curve, key, from_cache).
    Its states run to :data:`CURVE_REACH` x the context's wear limit, or to the last whose worn
    flanks still carry, or to what the wear model reaches; ``end_reason`` says which."""
    settings = settings or CurveSettings(harmonics=ANALYSIS_HARMONICS)
    key = curve_key(ctx, settings)
    depths_um = analysis_depths_um(ctx.wear_limit_um)
    path = None if cache_dir is None else Path(cache_dir) / f"curve-{key[:32]}.npz"
    cached = None if cache_dir is None else cached_curve(key, cache_dir)
    if cached is not None:
        return cached, key, True
    states = wear_states(ctx.geometry, ctx.pair, ctx.reference_op, ctx.gearbox.lubricant,
                         depths_m=[d * 1e-6 for d in depths_um], within_reach=True)
    reason = REACH_REASON if len(states) == len(depths_um) else MODEL_REACH_REASON
    excs, worn_out = excitations_while_carrying(ctx.geometry, ctx.pair, ctx.reference_op, states, settings)
    if len(excs) < 2:
        raise ServiceError(f"the twin's worn flanks stop carrying by {depths_um[1]:g} um ({worn_out or MODEL_REACH_REASON}): no analysis curve")
    states = states[:len(excs)]
    reason = worn_out or reason
    spec = dynamics_spec(ctx)

    torques = curve_torques_nm(ctx)
    nominal_torque = nominal_curve_torque(ctx)

    sensors = ctx.positions or (Sensor(),)
    params = spec.parameters()
    alt_specs = [spec.with_values({k: params[k]["value"] * f for k, f in alt.items()}) for alt in PARAMETER_ALTERNATIVES]
    nominal_op = replace(ctx.op, torque_nm=nominal_torque)
    # one solve per wear state for every torque and alternative: they share the linear periodic
    # solution where only the load differs, and march together where contact is lost; every
    # position from the same solves (the further ones read off the response's coordinates)
    curves = twin_curves(ctx.geometry, ctx.pair, [(spec, replace(ctx.op, torque_nm=t)) for t in torques]
                         + [(s, nominal_op) for s in alt_specs], ctx.gearbox.lubricant, states, sensors[0],
                         settings=settings, reference_op=ctx.reference_op, excitation=excs, more_sensors=sensors[1:])
    by_torque = dict(zip(torques, curves))
    nominal = by_torque[nominal_torque]  # a node: the context's torque, or an end of the axis
    alternative_curves = curves[len(torques):]

    def at_position(c, i: int) -> np.ndarray:
        return c.amplitudes_m_s2 if i == 0 else c.more_amplitudes_m_s2[i - 1]

    # the states' depths are the asked ones up to the wear map's scaling round-off
    per_position = [CurveArrays(np.round(nominal.wear_depth_um, 9), nominal.hours, at_position(nominal, i),
                                np.stack([at_position(a, i) for a in alternative_curves]), alternative_labels(),
                                np.array(torques), np.stack([at_position(by_torque[t], i) for t in torques]),
                                nominal_torque, nominal.mesh_frequency_hz, reason, position_label(s))
                    for i, s in enumerate(sensors)]
    arrays = replace(per_position[0], more=tuple(per_position[1:]))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(curve_to_bytes(arrays, key))
            os.replace(tmp, path)
        except OSError:
            Path(tmp).unlink(missing_ok=True)
    return arrays, key, False


def build_estimate(ctx: TwinContext) -> BuildEstimate:
    """The predicted CPU cost of :func:`analysis_curve` for ``ctx`` (its depths, torque axis and
    parameter alternatives; :func:`twin.feasibility.estimate_build`), without building it."""
    return estimate_build(ctx.geometry, ctx.pair, ctx.gearbox.lubricant, ctx.reference_op, curve_torques_nm(ctx),
                          nominal_curve_torque(ctx), analysis_depths_um(ctx.wear_limit_um), len(PARAMETER_ALTERNATIVES))


def baselines_of(baselines: list[Recording], options: AnalysisOptions) -> list[BaselineData]:
    """The change and local-fault data of baseline records (the CLI's ``--baseline`` files)."""
    return [BaselineData.of(measure(rec, options)) for rec in baselines]


def calibration_from(baselines: list[Recording], options: AnalysisOptions, curve: CurveArrays,
                     baseline_depth_um: float, torque_nm: float | None = None) -> Calibration:
    """The calibration of the CLI's ``--baseline`` records (at ``torque_nm`` when known)."""
    measured = []
    for rec in baselines:
        m = measure(rec, options)
        if m.harmonics is None or not m.mesh_found:
            raise ServiceError("a baseline record shows no gear mesh: it cannot calibrate the asset")
        measured.append(BaselineHarmonics(m.harmonics.amplitude, m.harmonics.stderr, torque_nm,
                                          m.speed.shaft_hz * options.teeth if options.teeth else None))
    return calibrate(measured, curve, baseline_depth_um)


def analysis_options(ctx: TwinContext, *, nominal_hz: float | None = None,
                     range_hz: tuple[float, float] | None = None,
                     tolerance_pct: float = SPEED_TOLERANCE_PCT, pulses_per_rev: int = 1, harmonics: int = 4,
                     thresholds_um: tuple[float, float, float] = DEFAULT_THRESHOLDS_UM,
                     state_min_probability: float = STATE_MIN_PROBABILITY) -> AnalysisOptions:
    """The options of a record of the pair ``ctx`` (:func:`train_options` of its gearbox's train,
    the speed prior's default the context's operating point, the contact ratio from its geometry,
    the context's wear limit and the state cut-off ``state_min_probability``)."""
    nominal = nominal_hz if nominal_hz is not None else ctx.op.speed_rad_s / (2 * math.pi)
    return train_options(ctx.gearbox.train, ctx.stage_index, nominal_hz=nominal, range_hz=range_hz,
                         tolerance_pct=tolerance_pct, pulses_per_rev=pulses_per_rev, harmonics=harmonics,
                         thresholds_um=thresholds_um, engagement_teeth=ctx.geometry.total_contact_ratio,
                         wear_limit_um=ctx.wear_limit_um, state_min_probability=state_min_probability)


def measured_of(m: Measurement, curve_shaft_hz: float | None) -> dict[str, Any]:
    """What a re-estimate needs of a measurement, as JSON (``curve_shaft_hz``: the shaft speed of
    the twin curve, Hz; None without a curve)."""
    warnings = list(m.warnings)
    mismatch = None if curve_shaft_hz is None else speed_mismatch(m.speed.shaft_hz, curve_shaft_hz)
    if mismatch:
        warnings.append(mismatch)
    h = m.harmonics
    return {
        "amplitude": None if h is None else [float(v) for v in h.amplitude],
        "stderr": None if h is None else [float(v) for v in h.stderr],
        "mesh_found": bool(m.mesh_found),
        "fm4": float(m.indicators.get("fm4", float("nan"))) if m.teeth is not None else None,
        "shaft_hz": float(m.speed.shaft_hz),
        "speed_error": m.speed_error,
        "warnings": warnings,
        "change_features": None if m.features is None else m.features.to_dict(),
    }


def analysis_payload(rec: Recording, options: AnalysisOptions, *, curve: CurveArrays | None = None,
                     curve_key: str | None = None, calibration: Calibration | None = None,
                     curve_shaft_hz: float | None = None, measurement: Measurement | None = None,
                     baselines: Sequence[BaselineData] = (),
                     ) -> tuple[dict[str, Any], dict[str, Any], Analysis]:
    """One record through the analysis, the one code path of ``gearwatch analyze`` and of an
    upload: (the analysis JSON, the measurement a re-estimate needs, the analysis). ``baselines``:
    the asset's baseline records for the change and local-fault tests (service/analysis/baseline_data.py)."""
    m = measurement or measure(rec, options)
    measured = measured_of(m, curve_shaft_hz)
    result = analyze(rec, options, curve, calibration, measurement=m, baselines=baselines)
    measured["local_fault_found"] = bool(result.local_fault is not None and result.local_fault.found)
    payload = result.to_dict()
    payload["curve"] = None if curve_key is None else {"input_hash": curve_key}
    # the measurement's warnings (with the speed check against the curve) first, as a re-estimate has them
    later = [w for w in payload["quality"]["warnings"] if w not in measured["warnings"]]
    payload["quality"]["warnings"] = measured["warnings"] + later
    if calibration is not None:
        payload["calibration"] = {"baselines": calibration.baselines,
                                  "baseline_depth_um": calibration.baseline_depth_um}
    return payload, measured, result


def speed_mismatch(measured_hz: float, curve_hz: float) -> str | None:
    """The warning when a record runs off the twin curve's speed by more than ``SPEED_MISMATCH_WARN``."""
    if abs(measured_hz / curve_hz - 1) <= SPEED_MISMATCH_WARN:
        return None
    return (f"the record runs at {measured_hz * 60:.1f} rpm but the twin curve is for {curve_hz * 60:.1f} rpm: "
            "give the record's speed (--speed-rpm, or speed_rpm with the upload) for the curve")
