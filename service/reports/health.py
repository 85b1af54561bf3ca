"""Health reports per asset or for the fleet over a period: a JSON summary, an HTML page (Jinja2,
figures inline as SVG) and a PDF (a summary page and the figure pages), stored with the report row.
Built by the API on demand and by the scheduler on time.

An asset report holds: the asset and its gearbox; the current state and wear depth with its
interval; the wear trend over the period with the interval band, the state thresholds and the
projection to the wear limit; the latest record's TSA order spectrum with the mesh harmonics and the
twin's expectation beside them; its TSA waveform; the indicators with their change against the
calibration baselines; the vibration level and its ISO 20816 zone; data-quality warnings; and the
provenance (code version, twin-curve hashes, the records used).
"""

from __future__ import annotations

import functools
import math
from datetime import datetime, timedelta, timezone
from typing import Any

import numpy as np
from jinja2 import Environment, PackageLoader, select_autoescape
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from db.models import Analysis, Asset, Baseline, Record, Report

from service.reports import figures
from service.reports import gaps
from service.fleet import inspections
from service.analysis import findings, iso20816
from service.analysis import views
from service.fleet.trends import (estimate_of, fleet_health, informative_estimates, known_metrics, state_of, trend,
                                  wear_rate)
from service.analysis.multi_sensor import sensor_lines
from service.units import METRIC_UNITS, SENSOR_UNITS, indicator_label, page_text, sensor_unit, unit_label, value_text
from service.storage import get_or_404
from service.errors import ServiceError
from service.analysis.gearbox_description import no_twin_reason
from service.curves.keys import asset_context
from service.fleet.assets import asset_machine, asset_stage_index, nominal_operating_point
from service.records.rows import CODE_VERSION

#: Up to this many records in the period, the wear trend shows every record; beyond, daily buckets.
RAW_TREND_MAX = 2000


@functools.cache
def environment() -> Environment:
    """The templates' environment, made once: it keeps the compiled templates (compiling the asset
    page's takes longer than rendering it)."""
    env = Environment(loader=PackageLoader("service", "templates"), autoescape=select_autoescape(["html", "j2"]))
    env.globals.update(indicator_label=indicator_label, unit_label=unit_label, sensor_units=SENSOR_UNITS,
                       value_text=value_text, metric_units=METRIC_UNITS, page_text=page_text,
                       percent=findings.percent, band_text=findings.band_text, over_limit_text=findings.over_limit_text)
    return env


def gearbox_summary(asset: Asset) -> dict[str, Any]:
    """The asset's gearbox for its page and its report: the monitored pair and its operating point,
    each also as one line of text (``text``, ``operating_text``); ``no_twin`` says why there is no
    twin curve for a description of the kinematics alone (None: there is one)."""
    machine = asset_machine(asset)
    index = asset_stage_index(asset, machine)
    speed, torque = nominal_operating_point(asset)
    no_twin = no_twin_reason(machine)
    source = asset.preset or "gear file"
    if no_twin is None:
        ctx = asset_context(asset)
        p = ctx.pair
        out = {"source": source, "stage": index + 1, "stages": len(ctx.gearbox.stages),
               "teeth": [p.driver.teeth, p.driven.teeth], "normal_module_mm": p.normal_module_m * 1e3,
               "helix_angle_deg": math.degrees(p.helix_angle_rad), "face_width_mm": p.face_width_m * 1e3}
        text = (f"{source}, stage {index + 1} of {out['stages']}: {p.driver.teeth}/{p.driven.teeth} teeth, normal module "
                f"{out['normal_module_mm']:.2f} mm, helix {out['helix_angle_deg']:.1f}°, face width "
                f"{out['face_width_mm']:.0f} mm")
    else:
        pair = machine.stage(index) if machine.stages else None
        teeth = None if pair is None else [pair.driver.teeth, None if pair.driven is None else pair.driven.teeth]
        out = {"source": source, "stage": None if pair is None else index + 1, "stages": len(machine.stages),
               "teeth": teeth, "normal_module_mm": None, "helix_angle_deg": None, "face_width_mm": None}
        if pair is None:
            names = ", ".join(b.bearing.name or f"{b.bearing.balls} balls" for b in machine.bearings)
            text = f"{source}: no gears, bearings {names}"
        else:
            driven = "?" if teeth[1] is None else teeth[1]
            text = f"{source}, stage {index + 1} of {len(machine.stages)}: {teeth[0]}/{driven} teeth (tooth counts only)"
    mesh = None if out["teeth"] is None else out["teeth"][0] * speed / 60
    out |= {"speed_rpm": speed, "torque_nm": torque, "mesh_frequency_hz": mesh, "text": text, "no_twin": no_twin,
            "operating_text": f"{speed:.1f} rpm, " + ("torque not given" if torque is None else f"{torque:.1f} N m")
            + ("" if mesh is None else f"; mesh {mesh:.1f} Hz")}
    return out


def _baseline_indicators(s: Session, asset_id: int) -> dict[str, float]:
    rows = s.scalars(select(Analysis).join(Baseline, Baseline.record_id == Analysis.record_id)
                     .where(Baseline.asset_id == asset_id)).all()
    values: dict[str, list[float]] = {}
    for row in rows:
        for k, v in (row.payload.get("indicators") or {}).items():
            if v is not None and math.isfinite(v):
                values.setdefault(k, []).append(v)
    return {k: float(np.mean(v)) for k, v in values.items()}


def expected_at_sensor(latest: Analysis) -> list[float] | None:
    """The twin's expected mesh-harmonic amplitudes in the sensor's units: the fit's expected
    values times the per-harmonic gain the fit used (raw measured / calibrated measured)."""
    wear = latest.payload.get("wear")
    raw = (latest.measured or {}).get("amplitude")
    if not wear or not raw or "expected" not in wear:  # no fit (no curve at the record's operating point)
        return None
    exp, cal = wear["expected"], wear["measured"]
    return [e * r / c for e, r, c in zip(exp, raw, cal) if c > 0]


def asset_summary(s: Session, asset: Asset, start: datetime, end: datetime) -> tuple[dict[str, Any], Analysis | None]:
    in_period = s.execute(select(func.count(Analysis.id), func.min(Analysis.recorded_at), func.max(Analysis.recorded_at))
                          .where(Analysis.asset_id == asset.id, Analysis.recorded_at >= start,
                                 Analysis.recorded_at < end)).one()
    latest = s.scalar(select(Analysis).where(Analysis.asset_id == asset.id, Analysis.recorded_at < end)
                      .order_by(Analysis.recorded_at.desc(), Analysis.id.desc()).limit(1))
    curves = sorted(set(s.scalars(select(Analysis.curve_hash).where(
        Analysis.asset_id == asset.id, Analysis.recorded_at >= start, Analysis.recorded_at < end).distinct())) - {None})
    baselines = s.scalar(select(func.count(Baseline.id)).where(Baseline.asset_id == asset.id)) or 0
    bucket = None if in_period[0] <= RAW_TREND_MAX else "day"
    has_wear = "wear_depth_um" in known_metrics(s, asset.id)  # none of its records has an estimate: gaps says why
    points = trend(s, asset.id, "wear_depth_um", start, end - timedelta(microseconds=1), bucket=bucket)["points"] \
        if in_period[0] and has_wear else []
    base_ind = _baseline_indicators(s, asset.id)
    indicators = []
    for k, v in ((latest.payload.get("indicators") or {}) if latest else {}).items():
        b = base_ind.get(k)
        change = None if v is None or b is None or b == 0 else 100.0 * (v - b) / abs(b)
        indicators.append({"name": k, "value": v, "baseline": b, "change_pct": change})
    rate = wear_rate(s, asset.id)
    estimate = current_estimate(s, latest)
    flag = None if latest is None or latest.wear_depth_um is not None else state_of(latest)
    summary = {
        "asset": {"id": asset.id, "name": asset.name, "preset": asset.preset, "stage": asset.stage,
                  "tags": asset.tags or [], "thresholds_um": asset.thresholds_um, "wear_limit_um": asset.wear_limit_um,
                  "sensor_unit": sensor_unit(asset)},
        "gearbox": gearbox_summary(asset),
        # the latest informative estimate: a latest record without a depth is named beside it
        "state": state_of(latest) if estimate is None else estimate["state"],
        "state_text": state_text(flag, estimate, state_of(latest)),
        "latest_state": state_of(latest),
        "latest_flag": flag,
        "wear": None if estimate is None else {
            "depth_um": estimate["depth_um"], "ci95_um": estimate["ci95_um"],
            "calibrated": estimate.get("calibrated", True), "recorded_at": estimate["recorded_at"],
            "record_id": estimate["record_id"], "p_over_limit": estimate["p_over_limit"]},
        "findings": [{"kind": f.kind, "found": f.found, "text": f.text}
                     for f in findings.findings(None if latest is None else latest.payload)],
        "indicators": indicators,
        "harmonics": [] if latest is None else latest.payload.get("harmonics", []),
        "sensors": [] if latest is None else sensor_lines((latest.payload or {}).get("wear")),
        "vibration_level": None if latest is None else iso20816.level(latest.payload, asset.sensor),
        "warnings": [] if latest is None else latest.payload.get("quality", {}).get("warnings", []),
        "wear_rate": rate,
        "missing": gaps.missing(latest, rate, spectrum=latest is None or latest.views is not None),
        "wear_trend": points,
        "wear_trend_bucket": bucket,
        "inspections": inspections.trend_points(s, asset.id),
        "records_in_period": int(in_period[0]),
        "first_record_at": None if in_period[1] is None else in_period[1].isoformat(),
        "last_record_at": None if in_period[2] is None else in_period[2].isoformat(),
        "baselines": int(baselines),
        "provenance": {"code_version": CODE_VERSION, "curve_hashes": curves, "records_used": int(in_period[0]),
                       "latest_record_id": None if latest is None else latest.record_id},
    }
    return summary, latest


def current_estimate(s: Session, latest: Analysis | None) -> dict[str, Any] | None:
    """The asset's latest informative estimate: its latest analysis when that has a depth, else the
    newest one before it that has (a record without a depth says nothing of the wear)."""
    if latest is None:
        return None
    if latest.wear_depth_um is None:
        return informative_estimates(s, [latest.asset_id]).get(latest.asset_id)
    return estimate_of(latest.id, latest.record_id, latest.state, latest.wear_depth_um, latest.wear_lo_um,
                       latest.wear_hi_um, latest.recorded_at, latest.state_probability, latest.p_over_limit) | {
        "calibrated": latest.calibrated}


def state_text(latest_flag: str | None, estimate: dict[str, Any] | None, latest_state: str) -> str:
    """The state line: the estimate's band with its probability ("moderate, 78 %"), and the latest
    record's own state (``latest_flag``) when that record has no depth."""
    if estimate is None:
        return latest_state
    p = estimate.get("state_probability")
    text = estimate["state"] + ("" if p is None else f", {findings.percent(p)}")
    if latest_flag is not None:
        text += f" (record {estimate['record_id']}; the latest record: {latest_flag}, no wear depth)"
    return text


def _asset_figures(s: Session, asset: Asset, summary: dict[str, Any], latest: Analysis | None) -> list[tuple[str, Any]]:
    """(caption, draw) per figure: ``draw(parent)`` draws it into a figure or an A4 page's sub-figure."""
    why = gaps.wear_missing(latest)
    figs = [("Wear trend", functools.partial(
        figures.wear_trend, summary["wear_trend"], asset.thresholds_um, asset.wear_limit_um, summary["wear_rate"],
        f"{asset.name}: wear depth over the period",
        empty="no wear estimates in the period" if why is None else "no wear estimates: " + why.split(": ", 1)[-1][:80],
        inspections=summary["inspections"], p_over_limit=(summary["wear"] or {}).get("p_over_limit")))]
    if latest is not None:
        record = s.get(Record, latest.record_id)
        try:
            plot = views.plot_of(s, record)
        except ServiceError as exc:  # a record without stored plot data must not cost the whole report
            summary["warnings"] = list(summary["warnings"]) + [f"latest record's spectrum unavailable: {exc}"]
        else:
            figs.append(("TSA order spectrum", functools.partial(
                figures.order_spectrum, plot, expected_at_sensor(latest), f"TSA order spectrum of record {record.id} "
                f"({record.recorded_at:%Y-%m-%d %H:%M} UTC)")))
            figs.append(("TSA waveform", functools.partial(
                figures.tsa_waveform, plot, f"TSA waveform, {plot['tsa']['revolutions']} revolutions")))
    return figs


def projection_text(rate: dict[str, Any], unit: str = "µm") -> str:
    """The projection to the wear limit in words: hours and date, each with its 95 % interval."""
    if rate.get("hours_to_limit") is None:
        return rate.get("note") or "not available"
    ci = rate.get("hours_to_limit_ci95") or [None, None]
    hours = f"{rate['hours_to_limit']:.0f} h"
    if ci[0] is not None:
        hours += f" (95 % {ci[0]:.0f}-{'open' if ci[1] is None else f'{ci[1]:.0f}'} h)"
    text = f"{hours} at {rate['rate_um_per_hour'] * 1000:.2f} nm/h ({(rate.get('basis') or '').replace('_', ' ')})"
    if rate.get("date_to_limit"):
        dci = rate.get("date_to_limit_ci95") or [None, None]
        text += f"; {'overdue since' if rate.get('overdue') else 'reached about'} {rate['date_to_limit'][:10]}"
        text += f" (95 % {'open' if dci[0] is None else dci[0][:10]} to {'open' if dci[1] is None else dci[1][:10]})"
    if rate.get("operating_hours_consistent") is False:
        text += f"; {rate['note']}"
    elif rate.get("date_to_limit_reason"):
        text += f"; the date {rate['date_to_limit_reason']}"
    return text


def _summary_lines(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """The PDF's text: every section of the HTML report, in its order (a row with an empty value is
    a section heading)."""
    a, g, w = summary["asset"], summary["gearbox"], summary["wear"]
    unit = unit_label(a.get("sensor_unit") or "m/s^2")
    lines = [("Summary", ""), ("Asset", a["name"] + (f" ({', '.join(a['tags'])})" if a["tags"] else "")),
             ("Gearbox", g["text"]),
             ("Operating point", g["operating_text"]),
             ("Period", f"{summary['period']['from'][:16]} to {summary['period']['to'][:16]} UTC"),
             ("State", summary["state_text"])]
    lines.append(("Wear depth", f"{w['depth_um']:.2f} µm (95 % interval {w['ci95_um'][0]:.2f}-{w['ci95_um'][1]:.2f} µm)"
                                f"{'' if w['calibrated'] else ', not calibrated'}" if w else "no estimate"))
    if w and w.get("p_over_limit") is not None:
        lines.append(("P(over limit)", findings.percent(w["p_over_limit"])))
    lines.append(("Limits", f"thresholds {', '.join(f'{x:g}' for x in a['thresholds_um'])} µm (mild, moderate, severe); "
                            f"wear limit {a['wear_limit_um']:g} µm"))
    lines.append(("Projection", projection_text(summary["wear_rate"])))
    lvl = summary["vibration_level"]
    lines.append(("Vibration level", f"{lvl['velocity_rms_mm_s']:.2f} mm/s r.m.s. ({lvl['band_hz'][0]:g}-"
                                     f"{lvl['band_hz'][1]:g} Hz), ISO 20816 zone {lvl['zone']}" if lvl else "not available"))
    lines.append(("Sensor unit", f"{a.get('sensor_unit') or 'm/s^2'} (amplitudes below in {unit})"))
    if summary.get("sensors"):
        lines.append(("Sensors", "; ".join(summary["sensors"])))
    lines.append(("Records", f"{summary['records_in_period']} in the period; {summary['baselines']} calibration baseline(s)"))
    if summary.get("missing"):
        lines += [("", ""), ("What is missing", "")] + [("  missing", x) for x in summary["missing"]]
    lines += [("", ""), ("Findings of the latest record", "")]
    lines += [("  " + ("FOUND" if f["found"] else "-"), f["text"]) for f in summary["findings"]] or [
        ("  -", "no change or local-fault test (no baseline)")]
    lines += [("", ""), ("Indicators of the latest record", "")]
    for ind in summary["indicators"]:
        change = "" if ind["change_pct"] is None else f"  ({ind['change_pct']:+.1f} % vs baseline)"
        lines.append((f"  {indicator_label(ind['name'], unit)}", ("-" if ind["value"] is None else f"{ind['value']:.4g}") + change))
    lines += [("", ""), ("Mesh harmonics of the latest record", "")]
    for hm in summary["harmonics"]:
        lines.append((f"  {hm['k']}×", f"{hm['frequency_hz']:.1f} Hz, {hm['amplitude']:.4g} {unit}"))
    if not summary["harmonics"]:
        lines.append(("  -", "none computed"))
    lines += [("", ""), ("Data quality", "")]
    lines += [("  warning", page_text(x)) for x in summary["warnings"]] or [("  -", "No warnings.")]
    p = summary["provenance"]
    lines += [("", ""), ("gearwatch", p["code_version"]), ("Twin curve", ", ".join(h[:16] for h in p["curve_hashes"]) or "-")]
    return lines


def build_report(s: Session, asset_id: int | None, start: datetime, end: datetime,
                 schedule_id: int | None = None) -> Report:
    """Build and add (not commit) the report of an asset, or of the fleet with ``asset_id`` None.
    The spectrum and TSA figures come from the latest record's stored view data (no raw file)."""
    if start >= end:
        raise ServiceError(f"from={start.isoformat()} must be before to={end.isoformat()}")
    now = datetime.now(timezone.utc)
    summary: dict[str, Any] = {"kind": "asset" if asset_id is not None else "fleet", "period": {
        "from": start.isoformat(), "to": end.isoformat()}, "generated_at": now.isoformat()}
    if asset_id is not None:
        asset = get_or_404(s, Asset, asset_id)
        body, latest = asset_summary(s, asset, start, end)
        summary |= body
        title = f"Health report: {asset.name}"
        figs = _asset_figures(s, asset, summary, latest)
        pages = figures.report_pages(_summary_lines(summary), title, figs)
    else:
        summary["fleet"] = fleet_health(s)
        summary["provenance"] = {"code_version": CODE_VERSION}
        title = "Fleet health report"
        figs = []
        lines = [(a["name"], findings.band_text(a) + ("" if a["wear_depth_um"] is None else f", {a['wear_depth_um']:.2f} µm")
                  + (f" (latest record: {a['latest_flag']})" if a["latest_flag"] else ""))
                 for a in summary["fleet"]["assets"]]
        pages = figures.summary_pages([("Period", f"{start:%Y-%m-%d %H:%M} to {end:%Y-%m-%d %H:%M} UTC"), ("", ""),
                                       ("Fleet", "")] + lines, title)
    svgs = [(name, figures.svg(draw(None), name)) for name, draw in figs]
    summary["figures"] = [name for name, _ in svgs]
    html = environment().get_template("report.html.j2").render(title=title, r=summary, figures=svgs,
                                                               projection=projection_text(summary.get("wear_rate") or {}))
    report = Report(schedule_id=schedule_id, asset_id=asset_id, period_start=start, period_end=end,
                    summary=summary, html=html, pdf=figures.pdf(pages, title))
    s.add(report)
    return report


def default_period(s: Session, asset_id: int) -> tuple[datetime, datetime]:
    """From the asset's first record (or its creation) to now."""
    asset = get_or_404(s, Asset, asset_id)
    first = s.scalar(select(func.min(Record.recorded_at)).where(Record.asset_id == asset_id))
    now = datetime.now(timezone.utc)
    start = first or asset.created_at
    return start, now if now > start else start + timedelta(seconds=1)
