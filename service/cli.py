"""The ``gearwatch`` command line (typer + rich).

Machine-readable output (``--json``) goes to stdout and nothing else does; tables, progress bars
and errors go to stderr or the terminal. Every user error exits with code 2 and one line on stderr.
"""

from __future__ import annotations

import contextlib
from dataclasses import replace
import enum
import functools
import json
import math
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dsp.errors import DSPError
from twin.errors import TwinError
from twin.lubrication import lubrication_along_path
from twin.presets import PRESET_NAMES
from dsp.analysis import NO_GEAR_MODEL, SPEED_TOLERANCE_PCT
from twin.curves import CurveSettings
from twin.stiffness import DEFAULT_DAMPING_RATIO, StiffnessSettings
from twin.synthesis import SynthesisSpec
from twin.wear import WearSettings, simulate_wear

from service.errors import ServiceError
from service.analysis.synthetic_files import write_record
from service.units import indicator_label, micro, record_unit
from service.analysis.twin_views import (
    DEFAULT_PRESET,
    TwinContext,
    geometry_payload,
    PAPER_FIG14,
    build_curve,
    curve_states,
    curves_payload,
    lubrication_payload,
    params_payload,
    resolve,
    simulate_record,
    stiffness_payload,
    stiffness_states,
    wear_payload,
)

app = typer.Typer(help="gearwatch: gearbox condition monitoring with a physics digital twin.",
                  no_args_is_help=True, pretty_exceptions_enable=False, add_completion=False)
twin_app = typer.Typer(help="The digital twin: geometry, lubrication, wear.", no_args_is_help=True)
app.add_typer(twin_app, name="twin")

out = Console(soft_wrap=True)
err = Console(stderr=True, soft_wrap=True)

F = TypeVar("F", bound=Callable[..., Any])


class ConventionChoice(str, enum.Enum):
    iso = "iso"
    paper = "paper"


class FilmFormulaChoice(str, enum.Enum):
    dh1966 = "dh1966"
    dh1977 = "dh1977"


class AsperityChoice(str, enum.Enum):
    C = "C"
    A = "A"
    B = "B"


def _cli_errors(fn: F) -> F:
    """Turn the twin's and the service's errors into one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (TwinError, ServiceError, DSPError) as exc:
            err.print(f"error: {exc}", markup=False, highlight=False)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


#: simulate's defaults: 10 s at 25.6 kHz (a common data collector's setting; issue 20, item 8).
SIMULATE_DURATION_S = 10.0
SIMULATE_FS_HZ = 25600.0

PresetOpt = Annotated[str | None, typer.Option("--preset", help=f"Gearbox preset ({', '.join(PRESET_NAMES)}); default {DEFAULT_PRESET}.")]
GearFileOpt = Annotated[Path | None, typer.Option("--gear-file", help="Gearbox specification, JSON or TOML.")]
StageOpt = Annotated[int | None, typer.Option("--stage", help="Stage number (1-based); default: the monitored stage.")]
ConventionOpt = Annotated[ConventionChoice, typer.Option("--convention", help="Geometry convention.")]
SpeedOpt = Annotated[float | None, typer.Option("--speed-rpm", help="Speed of the pair's driving member, rpm.")]
TorqueOpt = Annotated[float | None, typer.Option("--torque-nm", help="Torque on the pair's driving member, N m.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable JSON on stdout.")]


def _context(preset: str | None, gear_file: Path | None, stage: int | None, convention: ConventionChoice,
             speed_rpm: float | None, torque_nm: float | None) -> TwinContext:
    return resolve(preset, gear_file, stage, convention.value, speed_rpm, torque_nm)


def _emit_json(payload: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(payload, allow_nan=False) + "\n")


def _parse_numbers(option: str, text: str, *, strict: bool = True) -> list[float]:
    """Comma-separated numbers >= 0 in increasing order (``strict``: no repeats)."""
    try:
        values = [float(h) for h in text.split(",") if h.strip()]
    except ValueError:
        raise ServiceError(f"{option}={text!r}: give comma-separated numbers, e.g. 180,360,540,720") from None
    if not values or any(not math.isfinite(v) or v < 0 for v in values):
        raise ServiceError(f"{option}={text!r}: give one or more finite numbers >= 0")
    if any(b <= a if strict else b < a for a, b in zip(values, values[1:])):
        raise ServiceError(f"{option}={text!r}: give the values in increasing order")
    return values


def _parse_hours(text: str) -> list[float]:
    return _parse_numbers("--hours", text, strict=False)


@contextlib.contextmanager
def _progress(label: str) -> Iterator[Callable[[float], None]]:
    """A progress bar on stderr (only on a terminal); yields the callback taking the fraction done."""
    with Progress(TextColumn(label), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                  console=err, transient=True, disable=not err.is_terminal) as bar:
        task = bar.add_task(label, total=1.0)
        yield lambda fraction: bar.update(task, completed=fraction)


def _warn(ctx: TwinContext) -> None:
    for w in ctx.geometry.warnings:
        err.print(f"warning: {w}", markup=False, highlight=False)


@twin_app.command("geometry")
@_cli_errors
def twin_geometry(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                  convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                  torque_nm: TorqueOpt = None, as_json: JsonOpt = False) -> None:
    """Gear-pair geometry: pressure angles, contact ratios, path of contact, mesh frequency."""
    ctx = _context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    payload = geometry_payload(ctx)
    if as_json:
        _emit_json(payload)
        return
    _warn(ctx)
    table = Table(title=f"{ctx.label} ({payload['convention']} convention)")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("transverse pressure angle", f"{payload['transverse_pressure_angle_deg']:.4f} deg"),
        ("operating pressure angle", f"{payload['operating_pressure_angle_deg']:.4f} deg"),
        ("base helix angle", f"{payload['base_helix_angle_deg']:.4f} deg"),
        ("profile shift driver / driven", f"{payload['profile_shift']['driver']:+.4f} / {payload['profile_shift']['driven']:+.4f}"),
        ("centre distance (standard)", f"{payload['centre_distance_mm']:.4f} ({payload['standard_centre_distance_mm']:.4f}) mm"),
        ("transverse base pitch", f"{payload['base_pitch_transverse_mm']:.4f} mm"),
        ("transverse contact ratio (formula)", f"{payload['transverse_contact_ratio']:.4f}"),
        ("transverse contact ratio (feasible)", f"{payload['transverse_contact_ratio_feasible']:.4f}"),
        ("overlap ratio", f"{payload['overlap_ratio']:.4f}"),
        ("interference", "yes" if payload["interference"] else "no"),
        ("contact line mean / max / min", "{mean:.2f} / {max:.2f} / {min:.2f} mm".format(**payload["contact_line_length_mm"])),
        ("mesh frequency", f"{payload['mesh_frequency_hz']:.3f} Hz"),
        ("shaft speeds driver / driven", f"{payload['shaft_speeds_rpm']['driver']:.3f} / {payload['shaft_speeds_rpm']['driven']:.3f} rpm"),
    ]
    for name, value in rows:
        table.add_row(name, value)
    out.print(table)


@twin_app.command("lubrication")
@_cli_errors
def twin_lubrication(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                     convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                     torque_nm: TorqueOpt = None,
                     film_formula: Annotated[FilmFormulaChoice, typer.Option("--film-formula", help="Dowson-Higginson 1966 (paper Eq. 3) or 1977.")] = FilmFormulaChoice.dh1966,
                     points: Annotated[int, typer.Option("--points", help="Points along the path of contact.")] = 101,
                     as_json: JsonOpt = False) -> None:
    """Film-thickness ratio lambda along the line of action and the lubrication regime."""
    ctx = _context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    result = lubrication_along_path(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant,
                                    points=points, formula=film_formula.value)
    payload = lubrication_payload(ctx, result)
    if as_json:
        _emit_json(payload)
        return
    _warn(ctx)
    table = Table(title=f"{ctx.label}: lubrication ({film_formula.value})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("lambda at the pitch point", f"{result.lambda_pitch:.3f}")
    table.add_row("lambda min / max on the path", f"{result.lambda_min:.3f} / {result.lambda_max:.3f}")
    table.add_row("regime", result.regime)
    table.add_row("h_min at the pitch point", f"{result.film_thickness_pitch_m * 1e6:.3f} {micro()}")
    table.add_row("paper (Fig. 4, known discrepancy)", "1.48 low-speed / 5 high-speed")
    out.print(table)


WearRateScaleOpt = Annotated[float, typer.Option("--wear-rate-scale", help="The machine's wear rate over the twin's (multiplies the wear coefficient; 1.0: the twin as calibrated).")]


def _checked_scale(scale: float) -> float:
    if not (math.isfinite(scale) and scale > 0):
        raise ServiceError(f"--wear-rate-scale {scale!r}: give a number > 0")
    return scale


@twin_app.command("wear")
@_cli_errors
def twin_wear(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
              convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
              torque_nm: TorqueOpt = None,
              hours: Annotated[str, typer.Option("--hours", help="Operating hours, comma-separated.")] = "180,360,540,720",
              profile_cells: Annotated[int, typer.Option("--profile-cells", help="Grid nodes along the profile.")] = WearSettings().profile_cells,
              width_cells: Annotated[int, typer.Option("--width-cells", help="Grid nodes across the face width.")] = WearSettings().width_cells,
              asperity_variant: Annotated[AsperityChoice, typer.Option("--asperity-variant", help="Sign variant of paper Eq. 8's exponents.")] = AsperityChoice.C,
              wear_rate_scale: WearRateScaleOpt = 1.0,
              as_json: JsonOpt = False) -> None:
    """Mixed-EHL Archard wear of both flanks over operating hours."""
    ctx = _context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    settings = WearSettings(profile_cells=profile_cells, width_cells=width_cells, asperity_variant=asperity_variant.value,
                            wear_coefficient_m2_n=WearSettings().wear_coefficient_m2_n * _checked_scale(wear_rate_scale))
    with _progress("wear") as report:
        result = simulate_wear(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, _parse_hours(hours), settings,
                               progress=report)
    payload = {**wear_payload(ctx, result), "wear_rate_scale": wear_rate_scale}
    if as_json:
        _emit_json(payload)
        return
    _warn(ctx)
    out.print(wear_table(ctx, payload))


@twin_app.command("stiffness")
@_cli_errors
def twin_stiffness(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                   convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                   torque_nm: TorqueOpt = None,
                   hours: Annotated[str, typer.Option("--hours", help="Wear states in operating hours (0 = healthy).")] = "0",
                   points_per_mesh: Annotated[int, typer.Option("--points-per-mesh", help="Samples per mesh period.")] = StiffnessSettings().points_per_mesh,
                   slices: Annotated[int, typer.Option("--slices", help="Slices across the face width.")] = StiffnessSettings().slices,
                   damping_ratio: Annotated[float, typer.Option("--damping-ratio", help="Mesh damping ratio xi (Eq. 27).")] = DEFAULT_DAMPING_RATIO,
                   as_json: JsonOpt = False) -> None:
    """Time-varying mesh stiffness (potential energy method) of healthy and worn flanks."""
    ctx = _context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    settings = StiffnessSettings(slices=slices, points_per_mesh=points_per_mesh)
    with _progress("wear") as report:
        states = stiffness_states(ctx, _parse_hours(hours), settings, progress=report)
    payload = stiffness_payload(ctx, states, damping_ratio)
    if as_json:
        _emit_json(payload)
        return
    _warn(ctx)
    table = Table(title=f"{ctx.label}: mesh stiffness along the transverse line of action")
    for col in ("hours", f"wear {micro()}", "mean 1e8 N/m", "max", "min", "p-p/mean", f"STE {micro()}"):
        table.add_column(col, justify="right")
    for i, h in enumerate(payload["hours"]):
        table.add_row(f"{h:g}", f"{payload['wear_max_depth_um'][i]:.2f}", f"{payload['mean_n_per_m'][i] / 1e8:.5f}",
                      f"{payload['max_n_per_m'][i] / 1e8:.4f}", f"{payload['min_n_per_m'][i] / 1e8:.4f}",
                      f"{payload['peak_to_peak_ratio'][i]:.4f}", f"{payload['static_te_mean_um'][i]:.3f}")
    table.caption = (f"normal of the plane of action: x {payload['normal_to_transverse_factor']:.4f}; "
                     f"mesh damping (xi {damping_ratio:g}) {payload['mesh_damping']['mean_n_s_per_m']:.0f} N s/m")
    out.print(table)


class CouplingChoice(str, enum.Enum):
    full = "full"
    paper = "paper"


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


@twin_app.command("params")
@_cli_errors
def twin_params(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                convention: ConventionOpt = ConventionChoice.iso, as_json: JsonOpt = False) -> None:
    """Every parameter of the dynamic model with its value and unit (names for `simulate --set`)."""
    ctx = _context(preset, gear_file, stage, convention, None, None)
    payload = params_payload(ctx)
    if as_json:
        _emit_json(payload)
        return
    table = Table(title=f"{ctx.label}: dynamic model parameters")
    for col in ("name", "value", "unit"):
        table.add_column(col)
    for name, item in payload.items():
        table.add_row(name, f"{item['value']:.6g}", str(item["unit"]))
    out.print(table)


@twin_app.command("curves")
@_cli_errors
def twin_curves(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                torque_nm: TorqueOpt = None,
                hours: Annotated[str | None, typer.Option("--hours", help="Wear states in operating hours at the reference condition.")] = None,
                depths_um: Annotated[str | None, typer.Option("--depths-um", help=f"Wear states as maximum depths, {micro()} (instead of --hours).")] = None,
                harmonics: Annotated[int, typer.Option("--harmonics", help="Mesh harmonics to report.")] = 4,
                wear_coupling: Annotated[CouplingChoice, typer.Option("--wear-coupling", help="How wear enters the dynamics.")] = CouplingChoice.full,
                as_json: JsonOpt = False) -> None:
    """Twin curves: expected sensor amplitudes of mesh harmonics 1..N versus wear depth."""
    if hours is not None and depths_um is not None:
        raise ServiceError("--hours and --depths-um: give one of them, not both")
    ctx = _context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    settings = CurveSettings(harmonics=harmonics, wear_coupling=wear_coupling.value)
    with _progress("wear") as report:
        states = curve_states(ctx, None if depths_um is not None else _parse_numbers("--hours", hours or "0,180,360,540,720"),
                              None if depths_um is None else _parse_numbers("--depths-um", depths_um), progress=report)
    curve = build_curve(ctx, states, settings)
    payload = curves_payload(ctx, curve)
    if as_json:
        _emit_json(payload)
        return
    _warn(ctx)
    table = Table(title=f"{ctx.label}: twin curve at {curve.speed_rpm:.2f} rpm, {curve.torque_nm:.1f} N m "
                        f"({curve.wear_coupling} coupling)")
    table.add_column("hours", justify="right")
    table.add_column(f"wear {micro()}", justify="right")
    for k in range(curve.harmonics):
        table.add_column(f"h{k + 1} m/s^2", justify="right")
    for i in range(curve.wear_depth_um.size):
        table.add_row(f"{curve.hours[i]:.0f}", f"{curve.wear_depth_um[i]:.2f}",
                      *[f"{curve.amplitudes_m_s2[k, i]:.4f}" for k in range(curve.harmonics)])
    table.caption = (f"mesh {curve.mesh_frequency_hz:.2f} Hz; sensor {curve.sensor.label}; trends "
                     f"{', '.join(curve.trends())}; {PAPER_FIG14}")
    out.print(table)


@app.command("simulate")
@_cli_errors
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
             as_json: JsonOpt = False) -> None:
    """Synthesise a vibration record (vibration + tacho) for a wear state, with its ground truth."""
    for name, value in (("--hours", hours), ("--depth-um", depth_um), ("--duration", duration), ("--fs", fs)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ServiceError(f"{name} {value:g}: must be a finite number >= 0")
    from service.analysis.imperfections_cli import imperfections_of, imperfections_truth

    imperfections = imperfections_of(wear_scatter_pct, pitch_error_um, runout_um, tooth_damage or [],
                                     tooth_damage_member, path_seed)
    ctx = _context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    _checked_scale(wear_rate_scale)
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
    with _progress("wear simulation") as bar:
        sim = simulate_record(ctx, hours=None if hours is None else hours * wear_rate_scale, depth_um=depth_um,
                              synthesis=synthesis, changes=_parse_sets(set_ or []),
                              settings=CurveSettings(harmonics=1, wear_coupling=wear_coupling.value), progress=bar,
                              imperfections=imperfections)
    written = write_record(sim.record, out_path)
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
        "wear_coupling": wear_coupling.value,
        "parameters": {k: v["value"] for k, v in sim.spec.parameters().items()},
        "imperfections": imperfections_truth(imperfections, ctx.pair.driver.teeth, ctx.pair.driven.teeth),
    }
    if as_json:
        _emit_json(truth)
        return
    out.print(f"wrote {written}: {rec.duration_s:g} s at {rec.fs_hz:g} Hz, wear {rec.wear_depth_um:.2f} {micro()} "
              f"({truth['hours']:.0f} h), mesh {rec.mesh_frequency_hz:.2f} Hz = order {rec.mesh_order} of {rec.shaft_hz:.4f} Hz")


AnalyzePresetOpt = Annotated[str | None, typer.Option("--preset", help=f"Gearbox preset ({', '.join(PRESET_NAMES)}): the twin for a wear estimate. Without --preset, --gear-file or --teeth no mesh or wear is computed.")]


def _torque_range(text: str | None) -> tuple[float, float] | None:
    """``--torque-range-nm LO,HI`` as numbers, 0 < LO < HI."""
    if text is None:
        return None
    values = _parse_numbers("--torque-range-nm", text)
    if len(values) != 2 or values[0] <= 0:
        raise ServiceError(f"--torque-range-nm={text!r}: give LO,HI in N m with 0 < LO < HI, e.g. 250,750")
    return values[0], values[1]


@app.command("analyze")
@_cli_errors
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
                as_json: JsonOpt = False) -> None:
    """Analyse a record: speed, TSA, mesh harmonics, indicators, and the wear estimate (with
    --torque-nm a prior on the record's load, else the load is fitted over --torque-range-nm)."""
    from dsp.analysis import AnalysisOptions

    from service.ingest.readers import ReadOptions, read_record
    from service.analysis.pipeline import analysis_curve, analysis_options, analysis_payload, baselines_of, calibration_from
    from service.settings import Settings

    if shaft_rpm is not None and shaft_hz is not None:
        raise ServiceError("--shaft-rpm and --shaft-hz: give one of them")
    if sum(x is not None for x in (preset, gear_file, teeth)) > 1:
        raise ServiceError("--preset, --gear-file and --teeth: give one of them")
    if pulses_per_rev < 1:
        raise ServiceError(f"--pulses-per-rev {pulses_per_rev}: must be >= 1")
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
    rec = read_record(file, read)
    curve = key = calibration = curve_shaft = None
    if preset is not None or gear_file is not None:
        # the curve at the gearbox's own torque over the torque range; --torque-nm is a prior of the fit
        ctx = replace(_context(preset, gear_file, stage, ConventionChoice.iso, speed_rpm, None),
                      torque_range_nm=_torque_range(torque_range_nm))
        curve_shaft = ctx.op.speed_rad_s / (2 * math.pi)
        options = replace(analysis_options(ctx, nominal_hz=nominal, tolerance_pct=speed_tolerance_pct,
                                           pulses_per_rev=pulses_per_rev),
                          torque_nm=torque_nm, torque_uncertainty_pct=torque_uncertainty_pct)
        with err.status("twin curve ...") if err.is_terminal else contextlib.nullcontext():
            curve, key, _ = analysis_curve(ctx, Settings().cache_dir)
        base_recs = [read_record(b, read) for b in baseline or []]
        if base_recs:
            calibration = calibration_from(base_recs, options, curve, baseline_depth_um, baseline_torque_nm)
    elif baseline and teeth is None:
        raise ServiceError("--baseline needs a gear model (--preset, --gear-file or --teeth) to compare against")
    else:
        options = AnalysisOptions(teeth=teeth, shaft_hz=nominal, speed_tolerance_pct=speed_tolerance_pct,
                                  pulses_per_rev=pulses_per_rev)
        base_recs = [read_record(b, read) for b in baseline or []]
    payload, _, _ = analysis_payload(rec, options, curve=curve, curve_key=key, calibration=calibration,
                                     curve_shaft_hz=curve_shaft, baselines=baselines_of(base_recs, options))
    payload["record"] = {"file": str(file), "fs": rec.fs_hz, "samples": rec.samples, "unit": unit or "m/s^2",
                         "channels": [c.name for c in rec.channels],
                         "vibration_channel": rec.channels[rec.vibration].name,
                         "tacho_channel": None if rec.tacho is None else rec.channels[rec.tacho].name,
                         "candidates": [rec.channels[i].name for i in rec.candidates], "metadata": {
                             k: v for k, v in rec.metadata.items() if isinstance(v, (int, float, str))}}
    if as_json:
        _emit_json(payload)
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
        out.print(f"vibration unit {rec['unit']}" + ("" if rec["unit"] == "m/s^2" else ", converted: amplitudes in m/s^2"),
                  markup=False, highlight=False)
    if mesh["teeth"]:
        out.print(f"mesh at order {mesh['order']} ({mesh['frequency_hz']:.2f} Hz): "
                  f"{'found' if mesh['found'] else 'NOT found'}, {mesh['snr_db']:.1f} dB over the local floor")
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
        out.print(f"wear {w['depth_um']:.2f} {um} (95 % {w['ci95_um'][0]:.2f}-{w['ci95_um'][1]:.2f} {um}), state {w['state']}, "
                  f"{'calibrated' if w['calibrated'] else 'NOT calibrated'}, ~{w['hours_equivalent']:.0f} h at the reference condition",
                  markup=False, highlight=False)
        op, gof = w.get("operating_point") or {}, w.get("gof") or {}
        if op.get("torque_nm") is not None:
            lo, hi = op["torque_ci95_nm"]
            out.print(f"load {op['torque_nm']:.4g} N m ({op['source']}; 95 % {lo:.4g}-{hi:.4g} N m), goodness of fit "
                      f"p = {gof.get('p_value', float('nan')):.2g}", markup=False, highlight=False)
    elif w:
        out.print(f"no wear depth: state {w['state']} ({w['reason_code']}): {w['reason']}", markup=False, highlight=False)
    for e in p["quality"]["errors"]:
        err.print(f"error ({e['code']}): {e['message']}", markup=False, highlight=False)
    for warning in p["quality"]["warnings"]:
        if mesh["teeth"] or warning != NO_GEAR_MODEL:  # said above, in its place
            err.print(f"warning: {warning}", markup=False, highlight=False)


def wear_table(ctx: TwinContext, payload: dict[str, Any]) -> Table:
    table = Table(title=f"{ctx.label}: maximum wear depth ({payload['convention']} geometry)")
    table.add_column("hours", justify="right")
    table.add_column(f"mixed-EHL max depth, {micro()}", justify="right")
    table.add_column(f"dry Archard max depth, {micro()}", justify="right")
    for h, d, dry in zip(payload["hours"], payload["max_depth_um"], payload["dry_archard_max_depth_um"]):
        table.add_row(f"{h:g}", f"{d:.2f}", f"{dry:.0f}")
    table.caption = (f"deepest on the {payload['max_depth_member']} ({ctx.geometry.teeth[0 if payload['max_depth_member'] == 'driver' else 1]} teeth), "
                     f"{payload['max_depth_region']} region; paper Fig. 7: about 10 {micro()} at 720 h")
    return table


def twin_summary() -> None:
    """The twin summary of the paper's gearbox and its wear table."""
    summary = Table(title="gearwatch twin: paper GB2 (Sun et al. 2021), test condition 1039 rpm motor, full load")
    for col in ("stage", "teeth", "mesh Hz", "eps_a", "eps_b", "lambda", "regime", "paper"):
        summary.add_column(col, justify="right")
    paper_lambda = ("1.48", "5")
    for stage in (1, 2):
        ctx = resolve("paper-gb2", None, stage, "iso")
        g = geometry_payload(ctx)
        lub = lubrication_payload(ctx, lubrication_along_path(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant))
        summary.add_row(str(stage), f"{g['teeth']['driver']}/{g['teeth']['driven']}", f"{g['mesh_frequency_hz']:.2f}",
                        f"{g['transverse_contact_ratio_feasible']:.4f}", f"{g['overlap_ratio']:.4f}",
                        f"{lub['lambda_pitch']:.3f}", lub["regime"], paper_lambda[stage - 1])
    summary.caption = ("eps_a: feasible transverse contact ratio (ISO geometry at 74 mm); lambda at the pitch point, "
                       "paper Eq. 3; the paper's Fig. 4 values do not follow from its stated inputs (docs/model.md)")
    out.print(summary)
    ctx = resolve("paper-gb2", None, 1, "iso")
    result = simulate_wear(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, [180, 360, 540, 720])
    out.print(wear_table(ctx, wear_payload(ctx, result)))


@app.command("demo")
@_cli_errors
def demo(host: Annotated[str, typer.Option("--host", help="Interface to serve on.")] = "127.0.0.1",
         port: Annotated[int, typer.Option("--port", help="Port to serve on.")] = 8000,
         no_serve: Annotated[bool, typer.Option("--no-serve", help="Exit after the run instead of serving.")] = False) -> None:
    """The main job: start the service, create the paper's gearbox as an asset, upload a simulated
    0-720 h run (baseline at 0 h) and show true against estimated wear; then keep serving."""
    import httpx

    from service import demo as d
    from service.settings import Settings

    twin_summary()
    settings = Settings()
    key = d.demo_key(settings)
    server = d.start_server(settings, host, port)
    url = f"http://{host}:{port}"
    try:
        with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=600) as client:
            asset_id = d.ensure_asset(client)
            with err.status("building the twin curve (once per asset and operating point) and uploading the run ...") \
                    if err.is_terminal else contextlib.nullcontext():
                rows = d.upload_run(client, asset_id)
            rate = client.get(f"/api/v1/assets/{asset_id}/wear-rate").json()
            fleet = client.get("/api/v1/fleet/health").json()
            report = client.post(f"/api/v1/assets/{asset_id}/reports").json()
        table = Table(title=f"closed loop through the service: {len(rows)} synthetic records (20 s, 25.6 kHz, SNR 20 dB, "
                            "1 % speed drift) through an unknown transfer path; the 0 h record is the baseline")
        for col in ("hours", "record", f"true wear {micro()}", f"estimate {micro()}", f"95 % interval {micro()}", "state"):
            table.add_column(col, justify="right")
        for r in rows:
            table.add_row(f"{r.hours:g}", f"{r.record_id}{' (again)' if r.duplicate else ''}", f"{r.true_um:.2f}",
                          "-" if r.estimate_um is None else f"{r.estimate_um:.2f}",
                          "-" if r.ci95_um is None else f"{r.ci95_um[0]:.2f}-{r.ci95_um[1]:.2f}", r.state or "-")
        out.print(table)
        if rate.get("rate_um_per_hour") is not None:
            lo_hi = rate["hours_to_limit_ci95"] or [None, None]
            out.print(f"wear rate {rate['rate_um_per_hour'] * 1000:.2f} nm/h; {rate['wear_limit_um']:g} um limit in about "
                      f"{rate['hours_to_limit'] or 0:.0f} operating hours (95 % "
                      f"{'-' if lo_hi[0] is None else f'{lo_hi[0]:.0f}'}-{'open' if lo_hi[1] is None else f'{lo_hi[1]:.0f}'} h)")
        out.print(f"fleet: {', '.join(f'{k} {v}' for k, v in fleet['counts'].items() if v)}")
        out.print(f"service at {url}  (docs {url}/docs)  API key: {key}", markup=False, highlight=False)
        out.print(f"report: curl -H 'X-API-Key: {key}' -H 'Accept: text/html' {url}/api/v1/reports/{report['id']}",
                  markup=False, highlight=False)
        if no_serve:
            return
        out.print("serving; press Ctrl-C to stop")
        try:
            while server.thread.is_alive():
                server.thread.join(timeout=1.0)
        except KeyboardInterrupt:
            pass
    finally:
        server.stop()


keys_app = typer.Typer(help="API keys of the service.", no_args_is_help=True)
db_app = typer.Typer(help="The service's database.", no_args_is_help=True)
app.add_typer(keys_app, name="keys")
app.add_typer(db_app, name="db")


def _sessions():
    from db.migrate import upgrade
    from db.session import make_engine, session_factory

    from service.settings import Settings

    url = Settings().database
    upgrade(url)
    return session_factory(make_engine(url))


@keys_app.command("create")
@_cli_errors
def keys_create(name: Annotated[str, typer.Option("--name", help="A name for the key.")],
                scope: Annotated[str, typer.Option("--scope", help="read, write or admin.")],
                as_json: JsonOpt = False) -> None:
    """Create an API key; it is printed once and stored hashed."""
    from service.access.keys import create_key, get_key

    with _sessions()() as session:
        key = create_key(session, name, scope)
        key_id = get_key(session, name).id
    if as_json:
        _emit_json({"key": key, "id": key_id, "name": name, "scope": scope})
    else:
        out.print(key, markup=False, highlight=False)


@keys_app.command("list")
@_cli_errors
def keys_list(as_json: JsonOpt = False) -> None:
    """The API keys (names, scopes, dates; never the keys)."""
    from service.access.keys import list_keys

    with _sessions()() as session:
        keys = list_keys(session)
    rows = [{"id": k.id, "name": k.name, "scope": k.scope, "created_at": k.created_at.isoformat(),
             "revoked_at": k.revoked_at.isoformat() if k.revoked_at else None} for k in keys]
    if as_json:
        _emit_json({"data": rows, "count": len(rows)})
        return
    table = Table(title="API keys")
    for col in ("name", "scope", "created", "revoked"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["name"], r["scope"], r["created_at"], r["revoked_at"] or "-")
    out.print(table)


@keys_app.command("revoke")
@_cli_errors
def keys_revoke(name: Annotated[str, typer.Argument(help="Name of the key to revoke.")]) -> None:
    """Revoke an API key."""
    from service.access.keys import revoke_key

    with _sessions()() as session:
        revoke_key(session, name)
    out.print(f"revoked {name}")


@db_app.command("upgrade")
@_cli_errors
def db_upgrade() -> None:
    """Create the database or migrate it to the current schema."""
    from db.migrate import upgrade

    from service.settings import Settings

    url = Settings().database
    upgrade(url)
    out.print(f"database at {url} is up to date")


@app.command("serve")
@_cli_errors
def serve(host: Annotated[str, typer.Option("--host", help="Interface to listen on.")] = "127.0.0.1",
          port: Annotated[int, typer.Option("--port", help="Port.")] = 8000,
          with_scheduler: Annotated[bool, typer.Option("--with-scheduler", help="Run the report scheduler in this process.")] = False,
          workers: Annotated[int, typer.Option("--workers", min=1, max=64, help=(
              "uvicorn worker processes (their /metrics add up across them)."))] = 1) -> None:
    """Run the REST API (uvicorn); settings from GEARWATCH_DATABASE_URL and GEARWATCH_DATA_DIR."""
    import uvicorn

    from service.app import create_served_app
    from service.server import guarded_protocol
    from service.settings import Settings

    settings = Settings(bind_host=host)
    if workers == 1:
        uvicorn.run(create_served_app(settings, with_scheduler=with_scheduler), host=host, port=port,
                    http=guarded_protocol(settings))
        return
    from service.app import serve_workers

    serve_workers(settings, host, port, workers, with_scheduler)


@app.command("scheduler")
@_cli_errors
def scheduler_cmd(once: Annotated[bool, typer.Option(
        "--once", help="Build what is due now, step the asset alarm rules, deliver due notifications and exit.")] = False) -> None:
    """Run the scheduler as its own process (beside `gearwatch serve` without --with-scheduler): due
    reports, asset alarm rules, their webhooks (the outbox) and the blob store's housekeeping."""
    import signal
    import threading

    from service.jobs.scheduler import Scheduler
    from service.settings import Settings

    sessions = _sessions()
    settings = Settings()
    if once:
        from service.notify.outbox import Outbox
        from service.jobs.scheduler import ReportRunner

        from service.alarms.store import tick

        made = ReportRunner(sessions, settings.report_catchup_max).run_due()
        with sessions() as s:
            stepped = tick(s)
        drained = Outbox(sessions, settings.outbox_backoff_s).drain()
        out.print(f"{len(made)} report(s) built; asset alarm rules stepped on {stepped} asset(s); "
                  f"{drained.delivered} notification(s) delivered"
                  + (f", {drained.failed} to be retried" if drained.failed else ""))
        return
    from service.jobs.queue import Queue

    sched = Scheduler(sessions, settings, Queue.of(settings) if settings.queue_url else None)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sched.start()
    err.print("scheduler running; Ctrl-C to stop")
    try:
        while not stop.wait(1.0):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        sched.shutdown()


@app.command("worker")
@_cli_errors
def worker_cmd(processes: Annotated[int, typer.Option("--processes", min=1, max=64, help="Worker processes.")] = 1,
               threads: Annotated[int, typer.Option("--threads", min=1, max=64, help="Job threads per process.")] = 1) -> None:
    """Run queue workers (GEARWATCH_QUEUE_URL): analyses of queued uploads, re-analyses, twin-curve
    builds, reports and the outbox; their metrics on GEARWATCH_WORKER_METRICS_PORT."""
    from service.jobs.queue import exec_worker
    from service.settings import Settings

    settings = Settings()
    _sessions()  # the database migrated before any process takes a job
    exec_worker(settings, processes, threads)


@app.command("housekeeping")
@_cli_errors
def housekeeping_cmd(as_json: JsonOpt = False) -> None:
    """Expire the raw files of records past GEARWATCH_RAW_RETENTION_DAYS (or their asset's
    raw_retention_days), then remove staging files of unfinished uploads and blobs no unexpired
    record references, once older than GEARWATCH_HOUSEKEEPING_GRACE_S (safe while uploads run);
    expired upload claims too. Works on either blob store (GEARWATCH_BLOB_URL)."""
    from service.ingest.blobs import open_blob_store
    from service.jobs.housekeeping import housekeep
    from service.settings import Settings

    settings = Settings()
    done = housekeep(open_blob_store(settings), _sessions(), settings.housekeeping_grace_s,
                     retention_days=settings.raw_retention_days)
    if as_json:
        _emit_json(done.to_dict())
    else:
        out.print(f"{done.raw_expired} record(s) past their raw-file retention; removed {done.staging_removed} "
                  f"staging file(s) and {done.blobs_removed} unreferenced blob(s), {done.bytes_freed} bytes; "
                  f"{done.claims_removed} expired upload claim(s)")


@app.command("reanalyze")
@_cli_errors
def reanalyze(asset: Annotated[int | None, typer.Option("--asset", help="Only this asset id (default: every asset).")] = None,
              failed: Annotated[bool, typer.Option("--failed", help=(
                  "Queued mode: put the records whose analysis failed on the queue again."))] = False,
              as_json: JsonOpt = False) -> None:
    """Analyse stored records again from their raw files (after a code or twin-curve change), and
    store what pages plot of them (records stored before gearwatch kept it get it so); records whose
    raw file is gone keep their analysis."""
    from service.monitor import Monitor
    from service.settings import Settings

    if failed:
        from service.jobs.queued import requeue_failed
        from service.jobs.queue import Queue, QueueError

        settings = Settings()
        if settings.queue_url is None:
            raise QueueError("--failed needs GEARWATCH_QUEUE_URL: in embedded mode no analysis is left failed")
        queue = Queue.of(settings)
        try:
            n = requeue_failed(_sessions(), queue, asset)
        finally:
            queue.close()
        if as_json:
            _emit_json({"requeued": n})
        else:
            out.print(f"put {n} failed record(s) on the queue again")
        return

    monitor = Monitor(Settings(), _sessions())
    try:
        with _progress("re-analysing") as bar:
            done = monitor.reanalyze(asset, progress=lambda done, total: bar(done / max(total, 1)))
    finally:
        monitor.close()
    if as_json:
        _emit_json({"reanalyzed": done.reanalyzed, "raw_missing": done.raw_missing})
    else:
        out.print(f"re-analysed {done.reanalyzed} record(s)" +
                  (f"; {done.raw_missing} kept as they were (raw file gone)" if done.raw_missing else ""))


def _warning_line(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    """A library's warning (numpy's on a text file, say) as one line, without its source line."""
    err.print(f"warning: {message}", markup=False, highlight=False)


def main() -> None:
    """Console entry point. A usage error (a missing or malformed option) is one line on stderr and
    exit code 2, like every user error; an unexpected error is a bug: one line and exit 1, unless
    GEARWATCH_DEBUG=1."""
    import warnings

    try:  # typer >= 0.2x carries its own click
        from typer._click import exceptions as click_errors
    except ImportError:  # pragma: no cover - an older typer on click
        from click import exceptions as click_errors

    warnings.showwarning = _warning_line
    if len(sys.argv) <= 1:  # no arguments: the help, as typer shows it
        app()
    try:
        code = app(standalone_mode=False)
    except click_errors.UsageError as exc:
        path = exc.ctx.command_path if exc.ctx else ""
        hint = f" (see {path} --help)" if path else ""
        err.print(f"error: {exc.format_message()}{hint}", markup=False, highlight=False)
        sys.exit(2)
    except typer.Abort:
        err.print("error: aborted", markup=False, highlight=False)
        sys.exit(130)
    except click_errors.ClickException as exc:
        err.print(f"error: {exc.format_message()}", markup=False, highlight=False)
        sys.exit(exc.exit_code)
    except Exception as exc:  # the last resort; user errors were handled in the commands
        if os.environ.get("GEARWATCH_DEBUG") == "1":
            raise
        err.print(f"internal error ({type(exc).__name__}: {exc}); please report it, rerun with GEARWATCH_DEBUG=1 "
                  "for the traceback", markup=False, highlight=False)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
