"""The web dashboard, server-rendered (Jinja2; the pages carry their data and charts as inline SVG,
no JavaScript needed): the fleet page at ``/``, an asset page with its charts, records, upload form
and reports, the report pages, and a sign-in form.

Sign-in: the form takes an API key and keeps it in an HttpOnly, SameSite=Strict session cookie (no
expiry: it ends with the browser session); an ``X-API-Key`` header works as well, for scripts. The
key is checked on every request like the API's, so revoking it signs the browser out.
"""

from __future__ import annotations

import math
from typing import Annotated, Any
from urllib.parse import quote

import numpy as np
from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import func, select
from starlette.concurrency import run_in_threadpool

from db.models import Analysis, Asset, AssetLatest, Baseline, DailyRollup, Record, Report
from dsp.errors import DSPError
from twin.errors import TwinError

from service import figures, iso20816
from service.dashboard import STATE_ORDER, fleet_health, latest_analyses, state_of, trend, wear_rate
from service.storage import get_or_404
from service.errors import Forbidden, NotFound, ServiceError, Unauthorized
from service.keys import authorize
from service.reports import build_report, default_period, environment, expected_at_sensor, gearbox_summary
from service.uploads import receive_upload, store_upload

router = APIRouter(include_in_schema=False)
COOKIE = "gearwatch_key"
SPARK_DAYS = 30
#: Days per sparkline point (15 points for the 30 days: enough for a trend at 120 px).
SPARK_STEP_DAYS = 2
RECORDS_PER_PAGE = 25
INDICATOR_TRENDS = ("rms", "kurtosis", "fm0", "fm4", "na4", "h1", "h2", "velocity_rms_mm_s")


class SignInRequired(Exception):
    """Raised by a page without a valid key: answered by a redirect to the sign-in form."""

    def __init__(self, next_url: str, message: str = "") -> None:
        self.next_url = next_url
        self.message = message


def _key(request: Request) -> str | None:
    return request.headers.get("x-api-key") or request.cookies.get(COOKIE)


def user(request: Request, needed: str = "read") -> str:
    with request.app.state.sessions() as s:
        try:
            return authorize(s, _key(request), needed)
        except Unauthorized as exc:
            raise SignInRequired(str(request.url.path), str(exc) if _key(request) else "") from None


def render(request: Request, template: str, status: int = 200, **context: Any) -> HTMLResponse:
    html = environment().get_template(template).render(request=request, **context)
    return HTMLResponse(html, status_code=status)


def sparkline(values: list[float], width: int = 120, height: int = 28, zero_based: bool = True) -> str:
    """A small inline SVG polyline (hand-made: matplotlib costs ~50 ms a figure, and the fleet page
    draws one per asset)."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if len(vals) < 2:
        return ""
    lo = min(0.0, min(vals)) if zero_based else min(vals)
    hi = max(vals)
    if hi <= lo:
        hi = lo + (abs(lo) or 1.0)
    xs = 2 + np.arange(len(vals)) * ((width - 4) / (len(vals) - 1))
    ys = height - 2 - (np.asarray(vals) - lo) / (hi - lo) * (height - 4)
    pts = " ".join(map("{:.1f},{:.1f}".format, xs.tolist(), ys.tolist()))
    return (f'<svg class="spark" viewBox="0 0 {width} {height}" width="{width}" height="{height}" aria-hidden="true" '
            f'focusable="false"><polyline fill="none" stroke="#08306b" stroke-width="1.5" points="{pts}"/></svg>')


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, next: str = "/", message: str = "") -> HTMLResponse:
    return render(request, "login.html.j2", next=next if next.startswith("/") else "/", message=message)


@router.post("/login")
def login(request: Request, key: Annotated[str, Form()], next: Annotated[str, Form()] = "/") -> Response:
    with request.app.state.sessions() as s:
        try:
            authorize(s, key.strip(), "read")
        except Unauthorized as exc:
            return render(request, "login.html.j2", status=401, next=next, message=str(exc))
    target = next if next.startswith("/") and not next.startswith("//") else "/"
    response = RedirectResponse(target, status_code=303)
    response.set_cookie(COOKIE, key.strip(), httponly=True, samesite="strict", secure=request.url.scheme == "https")
    return response


@router.post("/logout")
def logout() -> Response:
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(COOKIE)
    return response


def fleet_rows(s: Any) -> dict[str, Any]:
    """Every asset with its latest state, wear and interval, last record and a sparkline of its daily
    mean wear, in steps of ``SPARK_STEP_DAYS``, over the ``SPARK_DAYS`` days up to its latest record
    (the daily rollups joined to the latest-analysis pointers); worst first."""
    fleet = fleet_health(s)
    r, latest = DailyRollup, AssetLatest
    step = (r.day // SPARK_STEP_DAYS).label("step")
    rows = s.execute(select(r.asset_id, step, func.sum(r.total) / func.sum(r.n))
                     .join(latest, latest.asset_id == r.asset_id)
                     .where(r.metric == "wear_depth_um", r.day > latest.hour // 24 - SPARK_DAYS)
                     .group_by(r.asset_id, step).order_by(r.asset_id, step))
    series: dict[int, list[float]] = {}
    for asset_id, _, mean in rows:
        series.setdefault(asset_id, []).append(mean)
    for a in fleet["assets"]:
        a["spark"] = sparkline(series.get(a["id"], []))
        a["severity"] = STATE_ORDER.get(a["state"], 0)
    return fleet


@router.get("/", response_class=HTMLResponse)
def fleet_page(request: Request) -> HTMLResponse:
    name = user(request)
    with request.app.state.sessions() as s:
        fleet = fleet_rows(s)
    counts = sorted(((state, n) for state, n in fleet["counts"].items() if n), key=lambda kv: -STATE_ORDER.get(kv[0], 0))
    return render(request, "fleet.html.j2", user=name, assets=fleet["assets"], counts=counts)


@router.get("/assets/{asset_id}", response_class=HTMLResponse)
def asset_page(request: Request, asset_id: int, page: int = 1, message: str = "", error: str = "") -> HTMLResponse:
    name = user(request)
    monitor = request.app.state.monitor
    with request.app.state.sessions() as s:
        asset = get_or_404(s, Asset, asset_id)
        latest = latest_analyses(s, [asset_id]).get(asset_id)
        total = s.scalar(select(func.count(Record.id)).where(Record.asset_id == asset_id)) or 0
        page = max(1, min(page, max(1, math.ceil(total / RECORDS_PER_PAGE))))
        records = s.execute(select(Record, Analysis, Baseline.depth_um)
                            .outerjoin(Analysis, Analysis.record_id == Record.id)
                            .outerjoin(Baseline, Baseline.record_id == Record.id)
                            .where(Record.asset_id == asset_id)
                            .order_by(Record.recorded_at.desc(), Record.id.desc())
                            .limit(RECORDS_PER_PAGE).offset((page - 1) * RECORDS_PER_PAGE)).all()
        wear_points = trend(s, asset_id, "wear_depth_um", bucket=None if total <= 2000 else "day")["points"] if total else []
        rate = wear_rate(s, asset_id)
        indicator_trends = []
        for metric in INDICATOR_TRENDS:
            try:
                pts = trend(s, asset_id, metric, bucket=None if total <= 500 else "day")["points"] if total else []
            except ServiceError:
                continue
            if pts:
                indicator_trends.append((metric, pts[-1]["value"], sparkline([p["value"] for p in pts], 160, 32, zero_based=False)))
        reports = s.scalars(select(Report).where(Report.asset_id == asset_id).order_by(Report.id.desc()).limit(10)).all()
        wear_svg = figures.svg(figures.wear_trend(wear_points, asset.thresholds_um, asset.wear_limit_um, rate,
                                                  f"{asset.name}: wear depth"), "Wear depth trend with its 95 % interval")
        spectrum_svg = None
        if latest is not None:
            try:
                plot = monitor.plot(s.get(Record, latest.record_id), asset)
                spectrum_svg = figures.svg(figures.order_spectrum(plot, expected_at_sensor(latest),
                                                                  "latest record: TSA order spectrum"),
                                           "Order spectrum of the latest record with the mesh harmonics marked")
            except ServiceError:
                spectrum_svg = None
        level = None if latest is None else iso20816.level(latest.payload, asset.sensor)
        return render(request, "asset.html.j2", user=name, asset=asset, gearbox=gearbox_summary(asset),
                      state=state_of(latest), latest=latest, records=records, total=total, page=page,
                      pages=max(1, math.ceil(total / RECORDS_PER_PAGE)), rate=rate, wear_svg=wear_svg,
                      spectrum_svg=spectrum_svg, indicator_trends=indicator_trends, reports=reports, level=level,
                      message=message, error=error)


@router.post("/assets/{asset_id}/upload")
async def upload_form(request: Request, asset_id: int) -> Response:
    monitor = request.app.state.monitor
    base = f"/assets/{asset_id}"
    try:
        await run_in_threadpool(user, request, "write")  # before the body is read
        form = await receive_upload(request, monitor.blobs, monitor.settings.max_upload_bytes)
        stored = await run_in_threadpool(store_upload, monitor, asset_id, form)
    except (ServiceError, DSPError, TwinError) as exc:  # back to the form, said plainly; nothing stored
        # (a key without write scope lands here too: Forbidden is a ServiceError)
        return RedirectResponse(f"{base}?error={quote('Upload rejected: ' + str(exc))}#upload", status_code=303)
    wear = (stored.analysis.payload or {}).get("wear")
    what = "already stored" if stored.duplicate else "stored"
    msg = f"record {stored.record.id} {what}" + (
        "" if not wear else f": wear {wear['depth_um']:.2f} µm, {wear['state']}" if wear["depth_um"] is not None
        else f": {wear['state']} ({wear['reason_code']})")
    return RedirectResponse(f"{base}?message={quote(msg)}#records", status_code=303)


@router.get("/reports/{report_id}", response_class=HTMLResponse)
def report_page(request: Request, report_id: int) -> Response:
    user(request)
    with request.app.state.sessions() as s:
        report = get_or_404(s, Report, report_id)
        return HTMLResponse(report.html)


@router.get("/reports/{report_id}/pdf")
def report_pdf(request: Request, report_id: int) -> Response:
    user(request)
    with request.app.state.sessions() as s:
        report = s.get(Report, report_id)
        if report is None or report.pdf is None:
            raise NotFound(f"no PDF for report {report_id}")
        return Response(report.pdf, media_type="application/pdf",
                        headers={"Content-Disposition": f'inline; filename="report-{report_id}.pdf"'})


@router.post("/assets/{asset_id}/reports")
def report_now(request: Request, asset_id: int) -> Response:
    try:
        user(request, "write")
    except Forbidden as exc:
        return RedirectResponse(f"/assets/{asset_id}?error={quote('Report not built: ' + str(exc))}#reports",
                                status_code=303)
    with request.app.state.sessions() as s:
        start, end = default_period(s, asset_id)
        report = build_report(s, asset_id, start, end, monitor=request.app.state.monitor)
        s.commit()
        rid = report.id
    return RedirectResponse(f"/reports/{rid}", status_code=303)
