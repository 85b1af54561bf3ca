"""``gearwatch simulate`` and ``gearwatch analyze``: a synthetic record from the twin, and the
analysis of a record file (speed, TSA, mesh harmonics, indicators, wear) without the service."""

from __future__ import annotations

import contextlib
import math
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from dsp.analysis import NO_GEAR_MODEL, SPEED_TOLERANCE_PCT
from twin.curves import CurveSettings
from twin.dynamics import TRANSLATIONS
from twin.presets import PRESET_NAMES
from twin.synthesis import SynthesisSpec

from service.errors import ServiceError
from service.analysis.findings import band_text, findings, over_limit_text
from service.analysis.synthetic_files import write_record
from service.units import indicator_label, micro, record_unit
from service.analysis.twin_views import DEFAULT_WEAR_LIMIT_UM, simulate_record
from service.cli.common import (
    ConventionChoice,
    ConventionOpt,
    CouplingChoice,
    GearFileOpt,
    JsonOpt,
    PresetOpt,
    SpeedOpt,
    StageOpt,
    TorqueOpt,
    WearRateScaleOpt,
    checked_scale,
    cli_errors,
    emit_json,
    err,
    out,
    parse_numbers,
    progress_bar,
    twin_context,
)

#: The commands of this module sit at the top of ``gearwatch`` (``add_typer`` without a name).
analysis_app = typer.Typer()

#: simulate's defaults: 10 s at 25.6 kHz, a common data collector's setting; 10 s hold 34 revolutions
#: of the default gearbox's reference shaft (3.4 Hz) for the time-synchronous average.
SIMULATE_DURATION_S = 10.0
SIMULATE_FS_HZ = 25600.0


def _parse_sets(items: list[str]) -> dict[str, float]:
    changes: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ServiceError(f"--set {item!r}: write NAME=VALUE (names as `gearwatch twin params` lists them)")
        try:
            changes[name.strip()] = float(value)
        except ValueError:
            raise ServiceError(f"--set {item!r}: VALUE must be a number") from None
    return changes


@analysis_app.command("simulate")
@cli_errors
def simulate(out_path: Annotated[Path, typer.Option("--out", help="Output file: .wav, .npz or .csv.")],
             duration: Annotated[float, typer.Option("--duration", help="Record length, s.")] = SIMULATE_DURATION_S,
             fs: Annotated[float, typer.Option("--fs", help="Sampling rate, Hz.")] = SIMULATE_FS_HZ,
             preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
             convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
             torque_nm: TorqueOpt = None,
             hours: Annotated[float | None, typer.Option("--hours", help="Wear state: operating hours at the reference condition.")] = None,
             depth_um: Annotated[float | None, typer.Option("--depth-um", help=f"Wear state: maximum wear depth, {micro()}.")] = None,
             snr_db: Annotated[float, typer.Option("--snr-db", help="Signal-to-noise ratio, dB.")] = 20.0,
             gain: Annotated[float, typer.Option("--gain", help="Overall gain of the transfer path.")] = 1.0,
             path_seed: Annotated[int, typer.Option("--path-seed", help="Seed of the transfer path (shared by records of one machine).")] = 0,
             seed: Annotated[int, typer.Option("--seed", help="Seed of the noise and the speed fluctuation.")] = 0,
             speed_drift_pct: Annotated[float, typer.Option("--speed-drift-pct", help="Linear speed change over the record, %.")] = 0.0,
             speed_fluctuation_pct: Annotated[float, typer.Option("--speed-fluctuation-pct", help="RMS of the slow speed wander, %.")] = 0.2,
             other_mesh_hz: Annotated[list[float] | None, typer.Option("--other-mesh-hz", help="Other meshes in Hz (default: the gearbox's other stages).")] = None,
             set_: Annotated[list[str] | None, typer.Option("--set", help="NAME=VALUE: change a dynamic parameter for this record only.")] = None,
             wear_coupling: Annotated[CouplingChoice, typer.Option("--wear-coupling", help="How wear enters the dynamics.")] = CouplingChoice.full,
             wear_rate_scale: WearRateScaleOpt = 1.0,
             wear_scatter_pct: Annotated[float, typer.Option("--wear-scatter-pct", help="RMS of each tooth's wear depth about the mean, %.")] = 0.0,
             pitch_error_um: Annotated[float, typer.Option("--pitch-error-um", help="RMS tooth position error of each gear, um.")] = 0.0,
             runout_um: Annotated[float, typer.Option("--runout-um", help="Run-out (eccentricity) of each gear, um.")] = 0.0,
             tooth_damage: Annotated[list[str] | None, typer.Option("--tooth-damage", help="TOOTH:PCT: the tooth (from 0) loses PCT % of its mesh stiffness over its whole mesh cycle.")] = None,
             tooth_damage_member: Annotated[str, typer.Option("--tooth-damage-member", help="driver|driven: the gear of --tooth-damage (default the driven member, the paper's pinion).")] = "driven",
             sensor: Annotated[list[str] | None, typer.Option("--sensor", help="POSITION: a sensor at a twin coordinate (driven_y, driver_z, ...) or a weighted sum ('0.98*driven_y + 0.17*driven_z'); repeat for one channel per position (default driven_y).")] = None,
             as_json: JsonOpt = False) -> None:
    """Synthesise a vibration record (vibration + tacho) for a wear state, with its ground truth."""
    for name, value in (("--hours", hours), ("--depth-um", depth_um), ("--duration", duration), ("--fs", fs)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ServiceError(f"{name} {value:g}: must be a finite number >= 0")
    from service.analysis.imperfections_cli import imperfections_of, imperfections_truth

    imperfections = imperfections_of(wear_scatter_pct, pitch_error_um, runout_um, tooth_damage or [],
                                     tooth_damage_member, path_seed)
    from twin.sensors import position_label, sensor_of

    sensors = [sensor_of(p) for p in sensor or []]
    if len({s.weights for s in sensors}) != len(sensors):
        raise ServiceError(f"--sensor {sensor}: each position once")
    labels = [position_label(s) for s in sensors]
    names = [label if label in TRANSLATIONS else f"vibration_{i + 1}" for i, label in enumerate(labels)]
    ctx = twin_context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    checked_scale(wear_rate_scale)
    if depth_um is not None and wear_rate_scale != 1.0:
        raise ServiceError("--wear-rate-scale applies to --hours (the depth after those hours); --depth-um gives the depth itself")
    for d in imperfections.damage:
        z = ctx.pair.driver.teeth if d.member == "driver" else ctx.pair.driven.teeth
        if d.tooth >= z:
            raise ServiceError(f"--tooth-damage {d.tooth}:{d.stiffness_loss_pct:g}: the {d.member} has {z} teeth "
                               f"(0 to {z - 1})")
    shaft_hz = ctx.op.speed_rad_s / (2 * math.pi)
    if other_mesh_hz:
        if any(not (math.isfinite(f) and f > 0) for f in other_mesh_hz):
            raise ServiceError(f"--other-mesh-hz {other_mesh_hz}: give frequencies > 0")
        orders = tuple(f / shaft_hz for f in other_mesh_hz)
    else:
        orders = ctx.gearbox.other_mesh_orders(ctx.stage_index)
    synthesis = SynthesisSpec(duration_s=duration, fs_hz=fs, snr_db=snr_db, gain=gain, path_seed=path_seed, seed=seed,
                              speed_fluctuation_pct=speed_fluctuation_pct, speed_drift_pct=speed_drift_pct,
                              other_mesh_orders=orders)
    # the wear coefficient times s is the twin's wear after s times the hours (dh/dt is proportional to it)
    with progress_bar("wear simulation") as bar:
        sim = simulate_record(ctx, hours=None if hours is None else hours * wear_rate_scale, depth_um=depth_um,
                              synthesis=synthesis, changes=_parse_sets(set_ or []),
                              settings=CurveSettings(harmonics=1, wear_coupling=wear_coupling.value), progress=bar,
                              imperfections=imperfections, sensors=sensors)
    written = write_record(sim.record, out_path, names)
    rec = sim.record
    truth = {
        "wear_depth_um": rec.wear_depth_um,
        "hours": rec.hours if hours is None else hours,
        "wear_rate_scale": wear_rate_scale,
        "mesh_frequency_hz": rec.mesh_frequency_hz,
        "shaft_hz": rec.shaft_hz,
        "mesh_order": rec.mesh_order,
        "fs": rec.fs_hz,
        "seed": rec.seed,
        "path_seed": rec.path_seed,
        "gain": gain,
        "snr_db": snr_db,
        "duration_s": rec.duration_s,
        "samples": int(rec.vibration.size),
        "out": str(written),
        "other_mesh_orders": list(orders),
        "solver": sim.solver,
        "periodic": sim.periodic,
        "wear_coupling": wear_coupling.value,
        "parameters": {k: v["value"] for k, v in sim.spec.parameters().items()},
        "imperfections": imperfections_truth(imperfections, ctx.pair.driver.teeth, ctx.pair.driven.teeth),
        "sensors": [{"channel": n, "position": p} for n, p in zip(names, labels)] if sensors else
                   [{"channel": "vibration", "position": "driven_y"}],
    }
    if as_json:
        emit_json(truth)
        return
    out.print(f"wrote {written}: {rec.duration_s:g} s at {rec.fs_hz:g} Hz, wear {rec.wear_depth_um:.2f} {micro()} "
              f"({truth['hours']:.0f} h), mesh {rec.mesh_frequency_hz:.2f} Hz = order {rec.mesh_order} of {rec.shaft_hz:.4f} Hz")


AnalyzePresetOpt = Annotated[str | None, typer.Option("--preset", help=f"Gearbox preset ({', '.join(PRESET_NAMES)}): the twin for a wear estimate. Without --preset, --gear-file or --teeth no mesh or wear is computed.")]


def _torque_range(text: str | None) -> tuple[float, float] | None:
    """``--torque-range-nm LO,HI`` as numbers, 0 < LO < HI."""
    if text is None:
        return None
    values = parse_numbers("--torque-range-nm", text)
    if len(values) != 2 or values[0] <= 0:
        raise ServiceError(f"--torque-range-nm={text!r}: give LO,HI in N m with 0 < LO < HI, e.g. 250,750")
    return values[0], values[1]


@analysis_app.command("analyze")
@cli_errors
def analyze_cmd(file: Annotated[Path, typer.Argument(help="The vibration record (WAV, CSV, NPY/NPZ, MAT, TDMS, UFF, HDF5; may be gzipped).")],
                preset: AnalyzePresetOpt = None, gear_file: GearFileOpt = None,
                teeth: Annotated[int | None, typer.Option("--teeth", help="Tooth count of the gear on the reference shaft (no twin curve).")] = None,
                stage: StageOpt = None,
                shaft_rpm: Annotated[float | None, typer.Option("--shaft-rpm", help="Nominal speed of the reference shaft, rpm (a prior: the measured speed must lie within the tolerance).")] = None,
                shaft_hz: Annotated[float | None, typer.Option("--shaft-hz", help="Nominal speed of the reference shaft, Hz.")] = None,
                speed_tolerance_pct: Annotated[float, typer.Option("--speed-tolerance-pct", help="Tolerance of the nominal speed, %.")] = SPEED_TOLERANCE_PCT,
                speed_rpm: SpeedOpt = None, torque_nm: TorqueOpt = None,
                fs: Annotated[float | None, typer.Option("--fs", help="Sampling rate, Hz (where the file lacks it; one the file contradicts is an error unless --force-fs).")] = None,
                force_fs: Annotated[bool, typer.Option("--force-fs", help="Use --fs even where the file carries another rate.")] = False,
                channel: Annotated[str | None, typer.Option("--channel", help="Vibration channel: index or name.")] = None,
                tacho_channel: Annotated[str | None, typer.Option("--tacho-channel", help="Tacho channel: index or name.")] = None,
                pulses_per_rev: Annotated[int, typer.Option("--pulses-per-rev", help="Tacho pulses per revolution.")] = 1,
                baseline: Annotated[list[Path] | None, typer.Option("--baseline", help="Baseline record(s) at a known wear state.")] = None,
                baseline_depth_um: Annotated[float, typer.Option("--baseline-depth-um", help=f"Wear depth of the baselines, {micro()}.")] = 0.0,
                unit: Annotated[str | None, typer.Option("--unit", help="Unit of the vibration channel: m/s^2, g, mm/s^2, V.")] = None,
                sensitivity: Annotated[float | None, typer.Option("--sensitivity", help="Sensor sensitivity for volts, V per (m/s^2).")] = None,
                torque_range_nm: Annotated[str | None, typer.Option("--torque-range-nm", help="LO,HI: the torques the record may run at, N m (the fit's range for an unknown torque; default the gearbox's nominal x [0.5, 1.5]).")] = None,
                torque_uncertainty_pct: Annotated[float, typer.Option("--torque-uncertainty-pct", help="Uncertainty of --torque-nm, %.")] = 5.0,
                baseline_torque_nm: Annotated[float | None, typer.Option("--baseline-torque-nm", help="Torque of the --baseline records, N m (default: unknown, the nominal +- 10 %).")] = None,
                wear_limit_um: Annotated[float, typer.Option("--wear-limit-um", help=f"Wear limit of the flank, {micro()}: the twin curve reaches 1.5 x past it, and the estimate gives the probability of exceeding it.")] = DEFAULT_WEAR_LIMIT_UM,
                sensor: Annotated[list[str] | None, typer.Option("--sensor", help="CHANNEL=POSITION: a sensor on the file's channel (name or index) at a twin position (driven_y, driver_z, or '0.98*driven_y + 0.17*driven_z'); repeat for one wear estimate from all of them (--channel then picks one).")] = None,
                as_json: JsonOpt = False) -> None:
    """Analyse a record: speed, TSA, mesh harmonics, indicators, and the wear estimate (with
    --torque-nm a prior on the record's load, else the load is fitted over --torque-range-nm)."""
    from dsp.analysis import AnalysisOptions

    from twin.gear_file import description_from_dict
    from twin.spec import GearTrain

    from service.analysis.gearbox_description import no_curve_wear, no_twin_reason, teeth_description, train_options
    from service.analysis.gearfile import load_description
    from service.ingest.readers import READING_KEYS, ReadOptions, read_record, reading_of
    from service.analysis.pipeline import analysis_curve, analysis_options, analysis_payload, baselines_of, calibration_from
    from service.analysis.multi_sensor import (channel_calibrations, channel_read_options, chosen_channels, joint_wear,
                                               read_channels, sensors_measured)
    from service.sensors import positions_of
    from service.settings import Settings

    if shaft_rpm is not None and shaft_hz is not None:
        raise ServiceError("--shaft-rpm and --shaft-hz: give one of them")
    if sum(x is not None for x in (preset, gear_file, teeth)) > 1:
        raise ServiceError("--preset, --gear-file and --teeth: give one of them")
    if pulses_per_rev < 1:
        raise ServiceError(f"--pulses-per-rev {pulses_per_rev}: must be >= 1")
    if not (math.isfinite(wear_limit_um) and 0 < wear_limit_um <= 1000):
        raise ServiceError(f"--wear-limit-um {wear_limit_um}: give a depth over 0 to 1000 {micro()}")
    if not (math.isfinite(speed_tolerance_pct) and 0 < speed_tolerance_pct < 100):
        raise ServiceError(f"--speed-tolerance-pct {speed_tolerance_pct}: give a number between 0 and 100")
    nominal = shaft_hz if shaft_hz is not None else (shaft_rpm / 60 if shaft_rpm is not None else None)
    if nominal is not None and not (math.isfinite(nominal) and nominal > 0):
        raise ServiceError("the shaft speed must be > 0")
    if nominal is None and speed_rpm is not None:
        nominal = speed_rpm / 60
    if unit is not None:
        record_unit(unit)
    read = ReadOptions(fs_hz=fs, vibration=channel, tacho=tacho_channel, unit=unit, sensitivity_v_per_m_s2=sensitivity,
                       force_fs=force_fs)
    sensors = chosen_channels(sensor or [], channel)
    if sensors:
        read = channel_read_options(read, sensors[0])
    rec = read_record(file, read)
    curve = key = calibration = curve_shaft = no_twin = None
    # --teeth and a gear file of the kinematics alone are one kind of description: the train's orders, no twin
    machine = description_from_dict(teeth_description(teeth), speed_required=False) if teeth is not None else \
        load_description(gear_file) if gear_file is not None else None
    if isinstance(machine, GearTrain):
        no_twin = no_twin_reason(machine)
        index = machine.monitored_stage if stage is None else stage - 1
        options = train_options(machine, index, nominal_hz=nominal, tolerance_pct=speed_tolerance_pct,
                                pulses_per_rev=pulses_per_rev)
        base_recs = [read_record(b, read) for b in baseline or []]
    elif preset is not None or gear_file is not None:
        # the curve at the gearbox's own torque over the torque range; --torque-nm is a prior of the fit
        ctx = replace(twin_context(preset, gear_file, stage, ConventionChoice.iso, speed_rpm, None),
                      torque_range_nm=_torque_range(torque_range_nm), wear_limit_um=wear_limit_um,
                      positions=positions_of(sensors))
        curve_shaft = ctx.op.speed_rad_s / (2 * math.pi)
        options = replace(analysis_options(ctx, nominal_hz=nominal, tolerance_pct=speed_tolerance_pct,
                                           pulses_per_rev=pulses_per_rev),
                          torque_nm=torque_nm, torque_uncertainty_pct=torque_uncertainty_pct)
        with err.status("twin curve ...") if err.is_terminal else contextlib.nullcontext():
            curve, key, _ = analysis_curve(ctx, Settings().cache_dir)
        base_recs = [read_record(b, read) for b in baseline or []]
        if base_recs:
            calibration = calibration_from(base_recs, options, curve, baseline_depth_um, baseline_torque_nm)
    elif baseline:
        raise ServiceError("--baseline needs a gear model (--preset, --gear-file or --teeth) to compare against")
    else:
        options = AnalysisOptions(shaft_hz=nominal, speed_tolerance_pct=speed_tolerance_pct,
                                  pulses_per_rev=pulses_per_rev)
        base_recs = []
    payload, _, _ = analysis_payload(rec, options, curve=curve, curve_key=key, calibration=calibration,
                                     curve_shaft_hz=curve_shaft, baselines=baselines_of(base_recs, options))
    if no_twin is not None:
        payload["wear"] = no_curve_wear(no_twin)
    if len(sensors) > 1:
        readings = read_channels(file, read, sensors, options)
        payload["sensors"] = sensors_measured(readings)
        if curve is not None:
            cals = channel_calibrations([(baseline_depth_um, read_channels(b, read, sensors, options), baseline_torque_nm)
                                         for b in baseline or []], curve, options.teeth)
            payload["wear"], left = joint_wear(payload["wear"], readings, curve, cals, options)
            payload["quality"]["warnings"] += left
    payload["record"] = {"file": str(file), "fs": rec.fs_hz, "samples": rec.samples, **reading_of(rec),
                         "channels": [c.name for c in rec.channels],
                         "vibration_channel": rec.channels[rec.vibration].name,
                         "tacho_channel": None if rec.tacho is None else rec.channels[rec.tacho].name,
                         "candidates": [rec.channels[i].name for i in rec.candidates], "metadata": {
                             k: v for k, v in rec.metadata.items() if isinstance(v, (int, float, str)) and k not in READING_KEYS}}
    if as_json:
        emit_json(payload)
        return
    _print_analysis(payload)


def _print_analysis(p: dict[str, Any]) -> None:
    """The analysis as text: amplitudes in m/s^2 (the record's own unit stated), TSA indicators
    apart from the raw signal's, the envelope's strongest peak in orders and Hz."""
    sp, mesh, um = p["speed"], p["mesh"], micro()
    rec = p.get("record") or {}
    out.print(f"speed {sp['shaft_rpm']:.2f} rpm ({sp['source']}, confidence {sp['confidence']:.2f}, variation "
              f"{sp['variation_pct']:.2f} %), TSA over {p['tsa']['revolutions']} revolutions of channel {p['channel']}",
              markup=False, highlight=False)
    if rec.get("unit"):
        source = {"file": f" (the file's {rec.get('unit_field')})", "given": " (--unit)"}.get(rec.get("unit_source"), "")
        out.print(f"vibration unit {rec['unit']}{source}" + ("" if rec["unit"] == "m/s^2" else ", converted: amplitudes in m/s^2"),
                  markup=False, highlight=False)
    if rec.get("fs_source") == "file" and rec.get("fs_field"):
        out.print(f"sampling rate {rec['fs']:g} Hz from the file's {rec['fs_field']}", markup=False, highlight=False)
    if mesh["teeth"]:
        out.print(f"mesh at order {mesh['order']} ({mesh['frequency_hz']:.2f} Hz): "
                  f"{'found' if mesh['found'] else 'NOT found'}, {mesh['snr_db']:.1f} dB over the local floor"
                  + ("" if mesh["found"] or not mesh.get("reason") else f": {mesh['reason']}"), markup=False, highlight=False)
        table = Table(title="mesh harmonics")
        for col in ("k", "order", "Hz", "amplitude, m/s^2"):
            table.add_column(col, justify="right")
        for h in p["harmonics"]:
            table.add_row(str(h["k"]), str(h["order"]), f"{h['frequency_hz']:.2f}", f"{h['amplitude']:.5g}")
        out.print(table)
    else:
        out.print("no gear model given: the mesh harmonics, the tooth indicators (fm0, fm4, na4, ...) and the wear "
                  "depth were not computed; give --preset (or --gear-file, or --teeth for the harmonics alone) for them",
                  markup=False, highlight=False)
    ind = Table(title="indicators (rms, peak, kurtosis: of the TSA, for trends; raw_*: of the raw signal)")
    ind.add_column("name")
    ind.add_column("value", justify="right")
    for k, v in p["indicators"].items():
        if v is not None:
            ind.add_row(indicator_label(k, "m/s^2"), f"{v:.4g}")
    out.print(ind)
    env = p.get("envelope") or {}
    if env.get("peak_order") is not None:
        out.print(f"envelope spectrum ({env['band_hz'][0]:.0f}-{env['band_hz'][1]:.0f} Hz band): strongest peak at order "
                  f"{env['peak_order']:.3f} = {env['peak_order'] * sp['shaft_hz']:.2f} Hz", markup=False, highlight=False)
    w = p["wear"]
    if w and w["depth_um"] is not None:
        limit = over_limit_text(w)
        out.print(f"wear {w['depth_um']:.2f} {um} (95 % {w['ci95_um'][0]:.2f}-{w['ci95_um'][1]:.2f} {um}), state {band_text(w)}, "
                  + (f"{limit}, " if limit else "")
                  + f"{'calibrated' if w['calibrated'] else 'NOT calibrated'}, ~{w['hours_equivalent']:.0f} h at the reference condition",
                  markup=False, highlight=False)
        op, gof = w.get("operating_point") or {}, w.get("gof") or {}
        if op.get("torque_nm") is not None:
            lo, hi = op["torque_ci95_nm"]
            out.print(f"load {op['torque_nm']:.4g} N m ({op['source']}; 95 % {lo:.4g}-{hi:.4g} N m), goodness of fit "
                      f"p = {gof.get('p_value', float('nan')):.2g}", markup=False, highlight=False)
    elif w:
        out.print(f"no wear depth: state {w['state']} ({w['reason_code']}): {w['reason']}", markup=False, highlight=False)
    for f in findings(p):
        out.print(("FOUND: " if f.found else "") + f.text, markup=False, highlight=False)
    for e in p["quality"]["errors"]:
        err.print(f"error ({e['code']}): {e['message']}", markup=False, highlight=False)
    for warning in p["quality"]["warnings"]:
        if mesh["teeth"] or warning != NO_GEAR_MODEL:  # said above, in its place
            err.print(f"warning: {warning}", markup=False, highlight=False)
