"""``gearwatch twin ...``: the digital twin alone (geometry, lubrication, wear, mesh stiffness, the
dynamic model's parameters and the twin curves), on a preset or a gear file."""

from __future__ import annotations

import enum
from typing import Annotated, Any

import typer
from rich.table import Table

from twin.curves import CurveSettings
from twin.lubrication import lubrication_along_path
from twin.stiffness import DEFAULT_DAMPING_RATIO, StiffnessSettings
from twin.wear import WearSettings, simulate_wear

from service.errors import ServiceError
from service.units import micro
from service.analysis.twin_views import (
    PAPER_FIG14,
    TwinContext,
    build_curve,
    curve_states,
    curves_payload,
    geometry_payload,
    lubrication_payload,
    params_payload,
    resolve,
    stiffness_payload,
    stiffness_states,
    wear_payload,
)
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

twin_app = typer.Typer(help="The digital twin: geometry, lubrication, wear.", no_args_is_help=True)


class FilmFormulaChoice(str, enum.Enum):
    dh1966 = "dh1966"
    dh1977 = "dh1977"


class AsperityChoice(str, enum.Enum):
    C = "C"
    A = "A"
    B = "B"


def _parse_hours(text: str) -> list[float]:
    return parse_numbers("--hours", text, strict=False)


def _warn(ctx: TwinContext) -> None:
    for w in ctx.geometry.warnings:
        err.print(f"warning: {w}", markup=False, highlight=False)


@twin_app.command("geometry")
@cli_errors
def twin_geometry(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                  convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                  torque_nm: TorqueOpt = None, as_json: JsonOpt = False) -> None:
    """Gear-pair geometry: pressure angles, contact ratios, path of contact, mesh frequency."""
    ctx = twin_context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    payload = geometry_payload(ctx)
    if as_json:
        emit_json(payload)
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
@cli_errors
def twin_lubrication(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                     convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                     torque_nm: TorqueOpt = None,
                     film_formula: Annotated[FilmFormulaChoice, typer.Option("--film-formula", help="Dowson-Higginson 1966 (paper Eq. 3) or 1977.")] = FilmFormulaChoice.dh1966,
                     points: Annotated[int, typer.Option("--points", help="Points along the path of contact.")] = 101,
                     as_json: JsonOpt = False) -> None:
    """Film-thickness ratio lambda along the line of action and the lubrication regime."""
    ctx = twin_context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    result = lubrication_along_path(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant,
                                    points=points, formula=film_formula.value)
    payload = lubrication_payload(ctx, result)
    if as_json:
        emit_json(payload)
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


@twin_app.command("wear")
@cli_errors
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
    ctx = twin_context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    settings = WearSettings(profile_cells=profile_cells, width_cells=width_cells, asperity_variant=asperity_variant.value,
                            wear_coefficient_m2_n=WearSettings().wear_coefficient_m2_n * checked_scale(wear_rate_scale))
    with progress_bar("wear") as report:
        result = simulate_wear(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, _parse_hours(hours), settings,
                               progress=report)
    payload = {**wear_payload(ctx, result), "wear_rate_scale": wear_rate_scale}
    if as_json:
        emit_json(payload)
        return
    _warn(ctx)
    out.print(wear_table(ctx, payload))


@twin_app.command("stiffness")
@cli_errors
def twin_stiffness(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                   convention: ConventionOpt = ConventionChoice.iso, speed_rpm: SpeedOpt = None,
                   torque_nm: TorqueOpt = None,
                   hours: Annotated[str, typer.Option("--hours", help="Wear states in operating hours (0 = healthy).")] = "0",
                   points_per_mesh: Annotated[int, typer.Option("--points-per-mesh", help="Samples per mesh period.")] = StiffnessSettings().points_per_mesh,
                   slices: Annotated[int, typer.Option("--slices", help="Slices across the face width.")] = StiffnessSettings().slices,
                   damping_ratio: Annotated[float, typer.Option("--damping-ratio", help="Mesh damping ratio xi (Eq. 27).")] = DEFAULT_DAMPING_RATIO,
                   as_json: JsonOpt = False) -> None:
    """Time-varying mesh stiffness (potential energy method) of healthy and worn flanks."""
    ctx = twin_context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    settings = StiffnessSettings(slices=slices, points_per_mesh=points_per_mesh)
    with progress_bar("wear") as report:
        states = stiffness_states(ctx, _parse_hours(hours), settings, progress=report)
    payload = stiffness_payload(ctx, states, damping_ratio)
    if as_json:
        emit_json(payload)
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


@twin_app.command("params")
@cli_errors
def twin_params(preset: PresetOpt = None, gear_file: GearFileOpt = None, stage: StageOpt = None,
                convention: ConventionOpt = ConventionChoice.iso, as_json: JsonOpt = False) -> None:
    """Every parameter of the dynamic model with its value and unit (names for `simulate --set`)."""
    ctx = twin_context(preset, gear_file, stage, convention, None, None)
    payload = params_payload(ctx)
    if as_json:
        emit_json(payload)
        return
    table = Table(title=f"{ctx.label}: dynamic model parameters")
    for col in ("name", "value", "unit"):
        table.add_column(col)
    for name, item in payload.items():
        table.add_row(name, f"{item['value']:.6g}", str(item["unit"]))
    out.print(table)


@twin_app.command("curves")
@cli_errors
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
    ctx = twin_context(preset, gear_file, stage, convention, speed_rpm, torque_nm)
    settings = CurveSettings(harmonics=harmonics, wear_coupling=wear_coupling.value)
    with progress_bar("wear") as report:
        states = curve_states(ctx, None if depths_um is not None else parse_numbers("--hours", hours or "0,180,360,540,720"),
                              None if depths_um is None else parse_numbers("--depths-um", depths_um), progress=report)
    curve = build_curve(ctx, states, settings)
    payload = curves_payload(ctx, curve)
    if as_json:
        emit_json(payload)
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
