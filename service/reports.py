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
from functools import lru_cache
from typing import Any

import numpy as np
from jinja2 import Environment, PackageLoader, select_autoescape
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from db.models import Analysis, Asset, Baseline, Record, Report

from service import figures, inspections, iso20816, views
from service.dashboard import fleet_health, state_of, trend, wear_rate
from service.storage import get_or_404
from service.errors import ServiceError
from service.monitor import CODE_VERSION, asset_context

#: Up to this many records in the period, the wear trend shows every record; beyond, daily buckets.
RAW_TREND_MAX = 2000


@functools.cache
def environment() -> Environment:
    """The templates' environment, made once: it keeps the compiled templates (compiling the asset
    page's takes longer than rendering it)."""
    return Environment(loader=PackageLoader("service", "templates"), autoescape=select_autoescape(["html", "j2"]))


def gearbox_summary(asset: Asset) -> dict[str, Any]:
    ctx = asset_context(asset)
    p = ctx.pair
    return {"source": asset.preset or "gear file", "stage": ctx.stage_index + 1, "stages": len(ctx.gearbox.stages),
            "teeth": [p.driver.teeth, p.driven.teeth], "normal_module_mm": p.normal_module_m * 1e3,
            "helix_angle_deg": math.degrees(p.helix_angle_rad), "face_width_mm": p.face_width_m * 1e3,
            "speed_rpm": ctx.op.speed_rpm, "torque_nm": ctx.op.torque_nm,
            "mesh_frequency_hz": p.driver.teeth * ctx.op.speed_rad_s / (2 * math.pi)}


def _baseline_indicators(s: Session, asset_id: int) -> dict[str, float]:
    rows = s.scalars(select(Analysis.payload).join(Baseline, Baseline.record_id == Analysis.record_id)
                     .where(Baseline.asset_id == asset_id)).all()
    values: dict[str, list[float]] = {}
    for payload in rows:
        for k, v in (payload.get("indicators") or {}).items():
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
    points = trend(s, asset.id, "wear_depth_um", start, end - timedelta(microseconds=1), bucket=bucket)["points"] \
        if in_period[0] else []
    base_ind = _baseline_indicators(s, asset.id)
    indicators = []
    for k, v in ((latest.payload.get("indicators") or {}) if latest else {}).items():
        b = base_ind.get(k)
        change = None if v is None or b is None or b == 0 else 100.0 * (v - b) / abs(b)
        indicators.append({"name": k, "value": v, "baseline": b, "change_pct": change})
    summary = {
        "asset": {"id": asset.id, "name": asset.name, "preset": asset.preset, "stage": asset.stage,
                  "tags": asset.tags or [], "thresholds_um": asset.thresholds_um, "wear_limit_um": asset.wear_limit_um},
        "gearbox": gearbox_summary(asset),
        "state": state_of(latest),
        "wear": None if latest is None or latest.wear_depth_um is None else {
            "depth_um": latest.wear_depth_um, "ci95_um": [latest.wear_lo_um, latest.wear_hi_um],
            "calibrated": latest.calibrated, "recorded_at": latest.recorded_at.isoformat(),
            "record_id": latest.record_id},
        "indicators": indicators,
        "harmonics": [] if latest is None else latest.payload.get("harmonics", []),
        "vibration_level": None if latest is None else iso20816.level(latest.payload, asset.sensor),
        "warnings": [] if latest is None else latest.payload.get("quality", {}).get("warnings", []),
        "wear_rate": wear_rate(s, asset.id),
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


def _asset_figures(s: Session, asset: Asset, summary: dict[str, Any], latest: Analysis | None) -> list[tuple[str, Any]]:
    figs = [("Wear trend", figures.wear_trend(summary["wear_trend"], asset.thresholds_um, asset.wear_limit_um,
                                              summary["wear_rate"], f"{asset.name}: wear depth over the period",
                                              summary["inspections"]))]
    if latest is not None:
        record = s.get(Record, latest.record_id)
        try:
            plot = views.plot_of(s, record)
        except ServiceError as exc:  # a record without stored plot data must not cost the whole report
            summary["warnings"] = list(summary["warnings"]) + [f"latest record's spectrum unavailable: {exc}"]
        else:
            figs.append(("TSA order spectrum", figures.order_spectrum(
                plot, expected_at_sensor(latest), f"TSA order spectrum of record {record.id} "
                f"({record.recorded_at:%Y-%m-%d %H:%M} UTC)")))
            figs.append(("TSA waveform", figures.tsa_waveform(plot, f"TSA waveform, {plot['tsa']['revolutions']} revolutions")))
    return figs


def _summary_lines(summary: dict[str, Any]) -> list[tuple[str, str]]:
    a, g, w = summary["asset"], summary["gearbox"], summary["wear"]
    lines = [("Asset", a["name"]), ("Gearbox", f"{g['source']}, stage {g['stage']}: {g['teeth'][0]}/{g['teeth'][1]} teeth, "
                                                f"mn {g['normal_module_mm']:.2f} mm, helix {g['helix_angle_deg']:.1f}°"),
             ("Operating point", f"{g['speed_rpm']:.1f} rpm, {g['torque_nm']:.1f} N m; mesh {g['mesh_frequency_hz']:.1f} Hz"),
             ("Period", f"{summary['period']['from'][:16]} to {summary['period']['to'][:16]} UTC"),
             ("", ""), ("State", summary["state"])]
    if w:
        lines.append(("Wear depth", f"{w['depth_um']:.2f} µm (95 % {w['ci95_um'][0]:.2f}-{w['ci95_um'][1]:.2f} µm)"
                                    f"{'' if w['calibrated'] else ', not calibrated'}"))
    rate = summary["wear_rate"]
    if rate.get("hours_to_limit") is not None:
        lines.append(("To the wear limit", f"about {rate['hours_to_limit']:.0f} h at {rate['rate_um_per_hour'] * 1000:.1f} nm/h"))
    lvl = summary["vibration_level"]
    if lvl:
        lines.append(("Vibration level", f"{lvl['velocity_rms_mm_s']:.2f} mm/s r.m.s. ({lvl['band_hz'][0]:g}-"
                                         f"{lvl['band_hz'][1]:g} Hz), ISO 20816 zone {lvl['zone']}"))
    lines += [("Records in period", str(summary["records_in_period"])), ("", ""), ("Indicators", "")]
    for ind in summary["indicators"]:
        change = "" if ind["change_pct"] is None else f"  ({ind['change_pct']:+.1f} % vs baseline)"
        lines.append((f"  {ind['name']}", ("-" if ind["value"] is None else f"{ind['value']:.4g}") + change))
    if summary["warnings"]:
        lines += [("", ""), ("Data quality", "")] + [("  warning", x[:90]) for x in summary["warnings"]]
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
        pages = [figures.summary_page(_summary_lines(summary), title)] + [f for _, f in figs]
    else:
        summary["fleet"] = fleet_health(s)
        summary["provenance"] = {"code_version": CODE_VERSION}
        title = "Fleet health report"
        figs = []
        lines = [(a["name"], f"{a['state']}" + ("" if a["wear_depth_um"] is None else f", {a['wear_depth_um']:.2f} µm"))
                 for a in summary["fleet"]["assets"]]
        pages = [figures.summary_page([("Period", f"{start:%Y-%m-%d %H:%M} to {end:%Y-%m-%d %H:%M} UTC"), ("", "")] + lines,
                                      title)]
    svgs = [(name, figures.svg(fig, name)) for name, fig in figs]
    summary["figures"] = [name for name, _ in svgs]
    html = environment().get_template("report.html.j2").render(title=title, r=summary, figures=svgs)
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
