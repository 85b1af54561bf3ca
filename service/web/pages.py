"""The web dashboard, server-rendered (Jinja2; the pages carry their data and charts as inline SVG,
no JavaScript needed): the fleet page at ``/``, an asset page with its charts, records, upload form
and reports, the report pages, and a sign-in form.

Sign-in: the form takes an API key and starts a server-side session (:mod:`service.web.sessions`);
the browser keeps only the session's signed id, in an HttpOnly, SameSite=Strict cookie that ends
with the session (``GEARWATCH_SESSION_TTL_S``). Revoking the key, or signing out, ends it. An
``X-API-Key`` header works for the pages as well, for scripts. Every form carries the page's CSRF
token (``csrf_token``, given to every template by :func:`render`); :mod:`service.web.guard`
checks it, and the Origin, on every state-changing request.
"""

from __future__ import annotations

import json
import math
import secrets
from typing import Annotated, Any, Literal
from urllib.parse import quote

from fastapi import APIRouter, Form, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import func, select
from sqlalchemy.orm import load_only
from starlette.concurrency import run_in_threadpool

from db.models import Analysis, Asset, Baseline, Record, Report
from dsp.errors import DSPError
from twin.errors import TwinError
from twin.presets import PRESET_NAMES

from service import asset_prognosis
from service.web import charts
from service.alarms import store as alarm_store
from service.fleet import export
from service.reports import gaps
from service.fleet import inspections
from service.analysis import findings, iso20816
from service.fleet import sparklines
from service.analysis import views
from service.web import alarms as web_alarms
from service.fleet.trends import STATE_ORDER, fleet_health, latest_analyses, raw_series, state_of, trend, wear_rate
from service.storage import get_or_404
from service.errors import Forbidden, InvalidInput, NotFound, ServiceError, Unauthorized, public_text
from service.reports.health import (build_report, current_estimate, default_period, environment, expected_at_sensor,
                                    gearbox_summary)
from service.uploads import receive_upload, store_upload
from service.units import sensor_unit
from service.reports.figures import order_axis_label, shaft_name
from service.analysis.twin_views import spectrum_markers
from service.fleet.assets import asset_machine, asset_stage_index
from service.records.reanalyse import check_raw
from service.ingest.downloads import raw_download
from service.jobs.queued import accept_upload
from service.params import DbInt
from service.web.guard import LOGIN_COOKIE, SESSION_COOKIE, stored_document
from service.web.signin import may, signed_in, user
from service.access.keys import authenticate

router = APIRouter(include_in_schema=False)
RECORDS_PER_PAGE = 25
#: The records the asset page's waterfall shows (its own page, ``/assets/{id}/waterfall``, up to
#: ``views.MAX_SPECTRA``): enough to see a line grow, few enough for the page's weight.
PAGE_WATERFALL_RECORDS = 40
#: The indicator charts' zoom (service.web.charts.TREND_SPANS), a query parameter of the asset page.
TrendSpan = Literal["all", "1y", "90d", "30d", "7d"]
INDICATOR_TRENDS = ("rms", "kurtosis", "raw_rms", "raw_kurtosis", "fm0", "fm4", "na4", "h1", "h2", "velocity_rms_mm_s")


def _cookie(response: Response, request: Request, name: str, value: str, max_age: int | None = None) -> None:
    response.set_cookie(name, value, max_age=max_age, httponly=True, samesite="strict",
                        secure=request.url.scheme == "https")


def render(request: Request, template: str, status: int = 200, **context: Any) -> HTMLResponse:
    """A page of ``template``. Every template gets ``csrf_token``, the token of the page's session
    (or, before sign-in, of a pre-session cookie set here): a form needs only
    ``<input type="hidden" name="csrf_token" value="{{ csrf_token }}">`` (first in a multipart form).
    ``may`` says which forms the signed-in key's scope may send (:func:`service.web.signin.may`): a
    page shows only those, and says what the others need."""
    sessions = request.app.state.web_sessions
    cookie = getattr(request.state, "session_cookie", None) or request.cookies.get(LOGIN_COOKIE)
    new_login = None
    if not cookie:
        cookie = new_login = secrets.token_urlsafe(32)
    html = environment().get_template(template).render(request=request, csrf_token=sessions.csrf_token(cookie),
                                                       may=may(request), **context)
    response = HTMLResponse(html, status_code=status)
    if new_login:
        _cookie(response, request, LOGIN_COOKIE, new_login)
    return response


@router.get("/login", response_class=HTMLResponse)
def login_form(request: Request, next: str = "/", message: str = "") -> HTMLResponse:
    return render(request, "login.html.j2", next=next if next.startswith("/") else "/", message=message,
                  oidc=getattr(request.app.state, "oidc", None) is not None)


@router.post("/login", name="signIn")
def login(request: Request, key: Annotated[str, Form()], next: Annotated[str, Form()] = "/") -> Response:
    """Start a session for the key (the form's CSRF token and Origin are checked before: a sign-in
    cannot be forged from another site). A session the browser had is ended."""
    sessions = request.app.state.web_sessions
    try:
        with request.app.state.sessions() as s:
            request.state.principal = authenticate(s, key.strip())  # who the audit trail names
        cookie = sessions.start(key.strip())
    except Unauthorized as exc:
        return render(request, "login.html.j2", status=401, next=next, message=str(exc))
    sessions.end(request.cookies.get(SESSION_COOKIE))
    target = next if next.startswith("/") and not next.startswith("//") else "/"
    response = RedirectResponse(target, status_code=303)
    _cookie(response, request, SESSION_COOKIE, cookie, max_age=int(sessions.ttl_s))
    response.delete_cookie(LOGIN_COOKIE, httponly=True, samesite="strict")
    return response


@router.post("/logout", name="signOut")
def logout(request: Request) -> Response:
    cookie = request.cookies.get(SESSION_COOKIE)
    who = request.app.state.web_sessions.resolve(cookie)
    if who is not None:  # who the audit trail names
        request.state.principal = who
    request.app.state.web_sessions.end(cookie)
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE, httponly=True, samesite="strict")
    return response


def fleet_rows(s: Any, path: str | None = None, within: Any = None) -> dict[str, Any]:
    """Every asset with its latest state, wear and interval, last record and a sparkline of its daily
    mean wear (:mod:`service.fleet.sparklines`: kept with the latest-analysis pointers); worst first;
    ``path``: one subtree; ``within``: the assets the caller sees."""
    fleet = fleet_health(s, path, within)
    series = sparklines.fleet_points(s)
    for a in fleet["assets"]:
        a["spark"] = sparklines.svg(series.get(a["id"]) or ())
        a["severity"] = STATE_ORDER.get(a["state"], 0)
    return fleet


@router.get("/", response_class=HTMLResponse)
def fleet_page(request: Request, path: str | None = None, message: str = "", error: str = "") -> HTMLResponse:
    name = user(request)
    within = signed_in(request).within(Asset.path)
    with request.app.state.sessions() as s:
        fleet = fleet_rows(s, path or None, within)
        alarms = web_alarms.fleet_view(s, fleet["assets"], path or None, within)
    counts = sorted(((state, n) for state, n in fleet["counts"].items() if n), key=lambda kv: -STATE_ORDER.get(kv[0], 0))
    return render(request, "fleet.html.j2", user=name, assets=fleet["assets"], counts=counts, message=message,
                  error=error, here=str(request.url.path) + (f"?path={quote(path)}" if path else ""),
                  csv_url="/fleet.csv" + (f"?path={quote(path)}" if path else ""), presets=PRESET_NAMES, **alarms)


@router.get("/assets/{asset_id}", response_class=HTMLResponse)
def asset_page(request: Request, asset_id: DbInt, page: DbInt = 1, message: str = "", error: str = "",
               span: TrendSpan = "all", prognosis: str = "") -> HTMLResponse:
    """The asset's page; ``prognosis=prepare`` starts the build of its prognosis's wear-rate table
    (as the first ``GET /api/v1/assets/{id}/prognosis`` does): the page alone never starts one,
    since a build takes seconds to minutes of a core."""
    name = user(request)
    with request.app.state.sessions() as s:
        asset = get_or_404(s, Asset, asset_id)
        latest = latest_analyses(s, [asset_id]).get(asset_id)
        total = s.scalar(select(func.count(Record.id)).where(Record.asset_id == asset_id)) or 0
        page = max(1, min(page, max(1, math.ceil(total / RECORDS_PER_PAGE))))
        # the columns the table shows: each analysis's JSON (payload, metrics) decoded for nothing
        # cost the page more than the rest of its queries
        records = s.execute(select(Record, Analysis, Baseline.depth_um)
                            .options(load_only(Record.id, Record.recorded_at, Record.operating_hours, Record.filename),
                                     load_only(Analysis.id, Analysis.state, Analysis.wear_depth_um))
                            .outerjoin(Analysis, Analysis.record_id == Record.id)
                            .outerjoin(Baseline, Baseline.record_id == Record.id)
                            .where(Record.asset_id == asset_id)
                            .order_by(Record.recorded_at.desc(), Record.id.desc())
                            .limit(RECORDS_PER_PAGE).offset((page - 1) * RECORDS_PER_PAGE)).all()
        # up to 500 records every trend shows every record, read in one pass; beyond, day buckets
        raw = raw_series(s, asset_id, ("wear_depth_um", *INDICATOR_TRENDS)) if total <= 500 else None
        try:
            wear_points = raw["wear_depth_um"] if raw is not None else \
                trend(s, asset_id, "wear_depth_um", bucket=None if total <= 2000 else "day")["points"]
        except ServiceError:  # no record of the asset has a wear estimate: the page says why (gaps)
            wear_points = []
        rate = wear_rate(s, asset_id)
        indicator_trends = []
        rules = alarm_store.rules_for(s, asset.path)
        for metric in INDICATOR_TRENDS:
            try:
                pts = raw[metric] if raw is not None else trend(s, asset_id, metric, bucket="day")["points"]
            except ServiceError:  # a metric this asset's analyses do not have
                continue
            if pts:
                indicator_trends.append(charts.indicator_view(metric, pts, span, rules, asset.thresholds_um))
        # not their HTML and PDF documents: ``pdf`` says whether there is one
        reports = s.execute(select(Report.id, Report.period_start, Report.period_end, Report.has_pdf.label("pdf"))
                            .where(Report.asset_id == asset_id).order_by(Report.id.desc()).limit(10)).all()
        estimate = current_estimate(s, latest)
        # hand-made SVG (service.web.charts): matplotlib's figures cost more than the page may take
        wear_svg = charts.wear_trend(wear_points, asset.thresholds_um, asset.wear_limit_um, rate,
                                     f"{asset.name}: wear depth", "Wear depth trend with its 95 % interval",
                                     inspections=inspections.trend_points(s, asset_id),
                                     p_over_limit=None if estimate is None else estimate["p_over_limit"])
        spectra = [] if latest is None else spectrum_figures(s, asset, latest, "latest record")
        waterfall_svg = waterfall_of(s, asset_id, PAGE_WATERFALL_RECORDS)
        level = None if latest is None else iso20816.level(latest.payload, asset.sensor)
        missing = gaps.missing(latest, rate, bool(spectra))
        alarms = web_alarms.asset_view(s, asset_id, asset.path, None if latest is None else latest.recorded_at)
        try:
            outlook = asset_prognosis.prognosis(s, asset_id, request.app.state.monitor,
                                                start_build=prognosis == "prepare")
            no_prognosis = None
        except (ServiceError, TwinError) as exc:  # a machine the twin does not describe: no wear law
            outlook, no_prognosis = None, public_text(str(exc))
        return render(request, "asset.html.j2", user=name, asset=asset, gearbox=gearbox_summary(asset),
                      inspections=inspections.listing(s, asset_id), prognosis=outlook,
                      preparing=outlook is None and no_prognosis is None and prognosis == "prepare",
                      no_prognosis=no_prognosis, methods=inspections.METHODS,
                      members=inspections.MEMBERS,
                      here=f"/assets/{asset_id}", **alarms,
                      state=state_of(latest), latest=latest, estimate=estimate,
                      findings=findings.findings(None if latest is None else latest.payload), records=records, total=total, page=page,
                      pages=max(1, math.ceil(total / RECORDS_PER_PAGE)), rate=rate, wear_svg=wear_svg,
                      spectra=spectra, waterfall_svg=waterfall_svg, waterfall_max=views.MAX_SPECTRA,
                      waterfall_records=PAGE_WATERFALL_RECORDS,
                      indicator_trends=indicator_trends, trend_span=span, trend_spans=list(charts.TREND_SPANS),
                      reports=reports, level=level,
                      iso_basis=iso20816.basis(asset.sensor), sensor=asset.sensor or {},
                      missing=missing, sensor_unit=sensor_unit(asset), message=message, error=error,
                      twin=request.app.state.monitor.builds.status(s, asset))


def viewer_data(x: list[float], amplitude: list[float], x_unit: str, x_label: str, shaft_hz: float,
                markers: list[dict[str, Any]], trend_url: str, **extra: Any) -> str:
    """A spectrum as the JSON data block of the page's spectrum viewer (static/spectrum.js), safe
    inside a ``<script type="application/json">`` (no ``<`` left to close it). The stored spectra's
    lines are evenly spaced, so ``x`` goes as its first value and step (``x0``, ``dx``): a list of
    the Hz spectrum's 4,096 was a fifth of the asset page. ``trend_url``: the line trend's SVG
    (``x=`` appended by the viewer); ``extra``: ``mesh`` and ``expected`` of the order spectrum
    (:func:`charts.mesh_marks`) as {``x``, ``amplitude``, ``label``}."""
    data = {"x0": x[0], "dx": x[1] - x[0], "amplitude": amplitude, "x_unit": x_unit, "x_label": x_label,
            "shaft_hz": shaft_hz, "unit": "m/s²", "markers": markers, "trend_url": trend_url, **extra}
    return json.dumps(data, ensure_ascii=False).replace("<", "\\u003c")


#: the spectra of a record the pages draw: kind, the figure's element id (the asset page's order
#: spectrum kept its first one, ``spectrum-chart``; its data block's is ``-data`` for ``-chart``),
#: its title, its caption
SPECTRUM_FIGURES = (
    ("order", "spectrum-chart", "TSA order spectrum",
     "TSA order spectrum, in orders of the monitored gear's shaft: mesh harmonics (dots), the twin's expectation "
     "(diamonds), the largest other line labelled with its order"),
    ("hz", "spectrum-hz-chart", "Hz spectrum",
     "Amplitude spectrum in Hz (peak-hold bins: each the largest line of its bin), the gear train's lines at "
     "their order times the shaft's speed"),
    ("envelope", "spectrum-envelope-chart", "envelope spectrum",
     "Envelope spectrum of the demodulated band, in shaft orders: where bearing defects and local faults show"),
)


def spectrum_figures(s: Any, asset: Asset, analysis: Analysis, what: str) -> list[dict[str, Any]]:
    """The three stored spectra of the analysis's record (:data:`SPECTRUM_FIGURES`), each a static
    SVG (the page without JavaScript) and the viewer's JSON data block, with the train's markers in
    the axis's unit and, on the order spectrum, the twin's expected mesh harmonics; ``what`` names
    the record in the titles. Empty when the record has no stored plot data or the gear train
    cannot be resolved (the page says what is missing)."""
    try:
        plot = views.plot_of(s, get_or_404(s, Record, analysis.record_id))
        machine = asset_machine(asset)
    except (ServiceError, TwinError):
        return []
    if min(len(plot["order_spectrum"]["order"]), len(plot["spectrum"]["amplitude"]), len(plot["envelope"]["order"])) < 2:
        return []  # nothing a viewer can draw (a record of under two lines of any spectrum)
    shaft_hz, expected_sensor = plot["shaft_hz"], expected_at_sensor(analysis)
    trend = f"/assets/{asset.id}/line.svg?kind="
    order = plot["order_spectrum"]
    marks, expected = charts.mesh_marks(plot, expected_sensor)
    axes = {"order": (order["order"], order["amplitude"], "order", order_axis_label(plot)),
            "hz": (plot["spectrum"]["frequency_hz"], plot["spectrum"]["amplitude"], "Hz", "frequency, Hz"),
            "envelope": (plot["envelope"]["order"], plot["envelope"]["amplitude"], "order",
                         f"envelope order of {shaft_name(plot['teeth'])} at {shaft_hz:.2f} Hz")}
    out = []
    for kind, element, name, caption in SPECTRUM_FIGURES:
        x, amp, unit, x_label = axes[kind]
        scale = shaft_hz if unit == "Hz" else 1.0
        markers = spectrum_markers(machine, asset_stage_index(asset, machine), x[-1] / scale)
        # the order spectrum's label as before the other two joined it ("Order spectrum of the ...")
        title = f"{what}: {name}"
        label = f"{name.removeprefix('TSA ').capitalize()} of the {what} with the gear train's lines marked"
        if kind == "order":
            svg = charts.order_spectrum(plot, expected_sensor, title, label, markers)
            extra = {"mesh": [{"x": o, "amplitude": a, "label": f"{k}×"} for k, o, a in marks],
                     "expected": [{"x": o, "amplitude": e, "label": "twin expectation"} for o, e in expected]}
            links = [(f"{k}× mesh", f"{trend}{kind}&x={o}") for k, o, _ in marks]  # the lines trended most
        else:
            svg = charts.line_spectrum(x, amp, x_label, title, label, markers, scale)
            extra, links = {}, []
        out.append({"kind": kind, "id": element, "data_id": element.replace("-chart", "-data"), "svg": svg, "links": links, "caption": caption, "unit": unit,
                    "trend_url": trend + kind, "data": viewer_data(x, amp, unit, x_label, shaft_hz, markers, trend + kind,
                                                                   **extra)})
    return out


def residual_figures(s: Any, record: Record, lf: dict[str, Any] | None) -> list[str]:
    """SVG charts of the record's TSA residual per shaft (the local fault's shaft alone, its tooth
    shaded, where the test found one); none without stored residuals."""
    try:
        traces = views.plot_of(s, record).get("residual") or []
    except ServiceError:  # no stored view data: the page says so with the spectra
        return []
    if lf and lf.get("found"):
        traces = [t for t in traces if t["shaft"] == lf.get("shaft")]
    tooth = lf.get("tooth") if lf and lf.get("found") else None
    return [charts.tsa_residual(t, tooth, f"TSA residual of the {t['shaft']} shaft ({t['teeth']} teeth), record {record.id}",
                                f"TSA residual of the {t['shaft']} shaft") for t in traces]


def waterfall_of(s: Any, asset_id: int, records: int) -> str | None:
    """The waterfall SVG of the asset's latest ``records`` order spectra, from the stored view data;
    None below two records with them."""
    spectra = views.spectra_of(s, asset_id, "order", records)
    if len(spectra) < 2:
        return None
    teeth = views.order_spectrum_of(s, spectra[-1]["record_id"])["teeth"]
    return charts.waterfall(spectra, teeth, f"order spectra of the latest {len(spectra)} records",
                            f"Waterfall of the order spectra of the latest {len(spectra)} records, newest in front")


@router.get("/assets/{asset_id}/waterfall")
def waterfall_page(request: Request, asset_id: DbInt, records: DbInt = 200) -> Response:
    """The waterfall alone, as an SVG document of up to ``views.MAX_SPECTRA`` records."""
    user(request)
    if not 2 <= records <= views.MAX_SPECTRA:
        raise InvalidInput(f"records={records} is not between 2 and {views.MAX_SPECTRA}")
    with request.app.state.sessions() as s:
        get_or_404(s, Asset, asset_id)
        svg = waterfall_of(s, asset_id, records)
    if svg is None:
        raise NotFound(f"asset {asset_id} has fewer than two records with stored spectra: no waterfall yet")
    return Response(svg, media_type="image/svg+xml")


def _line(request: Request, asset_id: int, kind: str, x: str, width: str | None) -> tuple[str, list[dict[str, Any]]]:
    """The line trend of the page's query (as ``GET /api/v1/assets/{id}/spectra/line``) and its
    name for titles and file names."""
    user(request)
    spectrum, at, half = views.line_query(kind, x, width)
    with request.app.state.sessions() as s:
        get_or_404(s, Asset, asset_id)
        points = views.line_trend(s, asset_id, spectrum, at, half)
    where = f"{at:g} Hz" if spectrum == "hz" else f"order {at:g}"
    return f"{spectrum} spectrum line at {where}", points


@router.get("/assets/{asset_id}/line.svg")
def line_trend_page(request: Request, asset_id: DbInt, x: str = "", kind: str = "order", width: str | None = None) -> Response:
    """A line of the stored spectra trended over the asset's records, as an SVG document: the
    viewer's "trend this line" shows it in the page, the static figure's form links to it."""
    name, points = _line(request, asset_id, kind, x, width)
    svg = charts.line_trend(points, f"{name}, over {len(points)} records",
                            f"Amplitude of the {name} over the asset's records")
    return Response(svg, media_type="image/svg+xml")


@router.get("/assets/{asset_id}/line.csv")
def line_trend_download(request: Request, asset_id: DbInt, x: str = "", kind: str = "order",
                        width: str | None = None) -> Response:
    """The line trend as CSV (as ``GET /api/v1/assets/{id}/spectra/line`` with ``Accept: text/csv``)."""
    name, points = _line(request, asset_id, kind, x, width)
    return export.csv_response(export.line_csv(points), f"asset-{asset_id}-{name}.csv")


def _record_of(s: Any, asset_id: int, record_id: int) -> Record:
    """The record, which must be the asset's (:class:`NotFound` otherwise: the URL names both)."""
    record = get_or_404(s, Record, record_id)
    if record.asset_id != asset_id:
        raise NotFound(f"asset {asset_id} has no record {record_id}")
    return record


#: how the analysis got the shaft speed (the ``speed.source`` of the analysis JSON)
SPEED_SOURCES = {"tacho": "measured by the tacho", "pulse-times": "from the pulse times given with the record",
                 "vibration": "measured from the vibration (no tacho)",
                 "nominal": "taken as given: nothing in the record confirms it"}
#: where the wear fit's torque came from (``wear.operating_point.source``)
TORQUE_SOURCES = {"fitted": "fitted from the vibration", "given": "given with the record, refined by the fit"}


def operating_of(record: Record, payload: dict[str, Any] | None) -> dict[str, Any]:
    """The record's speed and torque as the analysis found them, each with its source and interval:
    the speed from the analysis's ``speed`` block (its range over the record from the speed's
    variation, with the search's confidence when it came from the vibration), the torque from the
    wear fit's ``operating_point`` (95 % interval); the values given with the upload where the
    analysis has none."""
    payload = payload or {}
    sp = payload.get("speed") or {}
    op = (payload.get("wear") or {}).get("operating_point") or {}
    speed = None
    if sp.get("shaft_rpm") is not None:
        rpm, var = float(sp["shaft_rpm"]), float(sp.get("variation_pct") or 0.0)
        speed = {"rpm": rpm, "source": sp.get("source"), "how": SPEED_SOURCES.get(sp.get("source"), sp.get("source")),
                 "range_rpm": (rpm * (1 - var / 200), rpm * (1 + var / 200)), "variation_pct": var,
                 "confidence": sp.get("confidence"), "shaft": shaft_name((payload.get("mesh") or {}).get("teeth"))}
    torque = None
    if op.get("torque_nm") is not None:
        ci = op.get("torque_ci95_nm") or [None, None]
        torque = {"nm": op["torque_nm"], "source": op.get("source"),
                  "how": TORQUE_SOURCES.get(op.get("source"), op.get("source")),
                  "ci95_nm": ci if None not in ci else None}
    return {"speed": speed, "torque": torque, "given_rpm": record.speed_rpm, "given_nm": record.torque_nm}


@router.get("/assets/{asset_id}/records/{record_id}", response_class=HTMLResponse)
def record_page(request: Request, asset_id: DbInt, record_id: DbInt) -> HTMLResponse:
    """One record: its metadata, data quality, wear estimate and state, its three stored spectra
    (interactive with JavaScript), its raw file (or when the retention removed it)."""
    name = user(request)
    with request.app.state.sessions() as s:
        asset = get_or_404(s, Asset, asset_id)
        record = _record_of(s, asset_id, record_id)
        analysis = s.scalar(select(Analysis).where(Analysis.record_id == record_id))
        baseline = s.scalar(select(Baseline.depth_um).where(Baseline.record_id == record_id))
        spectra = [] if analysis is None else spectrum_figures(s, asset, analysis, f"record {record_id}")
        residuals = [] if analysis is None else residual_figures(s, record, analysis.payload.get("local_fault"))
        wear = ((analysis.payload or {}).get("wear") or {}) if analysis is not None else {}
        quality = ((analysis.payload or {}).get("quality") or {}) if analysis is not None else {}
        return render(request, "record.html.j2", user=name, asset=asset, record=record, analysis=analysis,
                      findings=findings.findings(None if analysis is None else analysis.payload), residuals=residuals,
                      baseline=baseline, spectra=spectra, wear=wear,
                      operating=operating_of(record, None if analysis is None else analysis.payload), warnings=quality.get("warnings") or [],
                      errors=quality.get("errors") or [], state=record.status if record.status != "analysed"
                      else state_of(analysis), here=f"/assets/{asset_id}/records/{record_id}")


@router.get("/assets/{asset_id}/records/{record_id}/spectrum.csv")
def record_spectrum_download(request: Request, asset_id: DbInt, record_id: DbInt, kind: str = "order") -> Response:
    """One stored spectrum of the record as CSV (``x,amplitude``, as the asset's ``spectra.csv``)."""
    user(request)
    spectrum = views.spectrum_kind(kind)
    with request.app.state.sessions() as s:
        data = views.record_spectrum(s, _record_of(s, asset_id, record_id), spectrum)
    return export.csv_response(export.spectra_csv([data]), f"record-{record_id}-{spectrum}-spectrum.csv")


@router.get("/assets/{asset_id}/records/{record_id}/raw")
def record_raw(request: Request, asset_id: DbInt, record_id: DbInt) -> Response:
    """The record's raw file (as ``GET /api/v1/records/{id}/raw``); 410 once the retention removed it."""
    user(request)
    with request.app.state.sessions() as s:
        record = _record_of(s, asset_id, record_id)
        check_raw(record)
        return raw_download(request.app.state.monitor.blobs, record)


@router.get("/assets/{asset_id}/trend.csv")
def trend_download(request: Request, asset_id: DbInt, metric: str = "wear_depth_um") -> Response:
    """The page's trends as CSV (as ``GET /api/v1/assets/{id}/trend`` with ``Accept: text/csv``)."""
    user(request)
    with request.app.state.sessions() as s:
        get_or_404(s, Asset, asset_id)
        return export.csv_response(export.trend_csv(trend(s, asset_id, metric)), f"asset-{asset_id}-{metric}.csv")


@router.get("/assets/{asset_id}/spectra.csv")
def spectra_download(request: Request, asset_id: DbInt, kind: views.SpectrumKind = "order", records: DbInt = 1) -> Response:
    """The latest ``records`` stored spectra as CSV (as ``GET /api/v1/assets/{id}/spectra``)."""
    user(request)
    if not 1 <= records <= views.MAX_SPECTRA:
        raise InvalidInput(f"records={records} is not between 1 and {views.MAX_SPECTRA}")
    with request.app.state.sessions() as s:
        get_or_404(s, Asset, asset_id)
        spectra = views.spectra_of(s, asset_id, kind, records)
    return export.csv_response(export.spectra_csv(spectra), f"asset-{asset_id}-{kind}-spectra.csv")


@router.get("/assets/{asset_id}/records.csv")
def records_download(request: Request, asset_id: DbInt) -> Response:
    """Every record of the asset as CSV, newest first."""
    user(request)
    with request.app.state.sessions() as s:
        get_or_404(s, Asset, asset_id)
        rows, _ = export.record_rows(s, [Record.asset_id == asset_id])
        return export.csv_response(export.records_csv(rows), f"asset-{asset_id}-records.csv")


@router.get("/fleet.csv")
def fleet_download(request: Request, path: str | None = None) -> Response:
    """The fleet's health as CSV (as ``GET /api/v1/fleet/health``)."""
    user(request)
    with request.app.state.sessions() as s:
        fleet = fleet_health(s, path or None, signed_in(request).within(Asset.path))
        alarm_store.annotate(s, fleet["assets"])
    return export.csv_response(export.fleet_csv(fleet["assets"]), "fleet-health.csv")


@router.post("/assets/{asset_id}/upload", name="uploadRecord")
async def upload_form(request: Request, asset_id: DbInt) -> Response:
    monitor = request.app.state.monitor
    base = f"/assets/{asset_id}"
    try:
        await run_in_threadpool(user, request, "write")  # before the body is read
        form = await receive_upload(request, monitor.blobs, monitor.settings.max_upload_bytes)
        queue = getattr(request.app.state, "queue", None)
        if queue is not None:  # queued mode: stored now, analysed by a worker
            accepted = await run_in_threadpool(accept_upload, monitor, queue, asset_id, form)
            what = "already stored" if accepted.duplicate else "stored; its analysis is queued"
            return RedirectResponse(f"{base}?message={quote(f'record {accepted.record.id} {what}')}#records",
                                    status_code=303)
        stored = await run_in_threadpool(store_upload, monitor, asset_id, form)
    except (ServiceError, DSPError, TwinError) as exc:  # back to the form, said plainly; nothing stored
        # (a key without write scope lands here too: Forbidden is a ServiceError)
        return RedirectResponse(f"{base}?error={quote('Upload rejected: ' + public_text(str(exc)))}#upload",
                                status_code=303)
    wear = (stored.analysis.payload or {}).get("wear")
    what = "already stored" if stored.duplicate else "stored"
    if not wear:
        said = ""
    elif wear.get("depth_um") is None:  # no depth can be stated: say why
        said = f": no wear depth ({wear.get('reason') or wear['state']})"
    else:
        said = f": wear {wear['depth_um']:.2f} µm, {wear['state']}"
    msg = f"record {stored.record.id} {what}{said}"
    return RedirectResponse(f"{base}?message={quote(msg)}#records", status_code=303)


@router.get("/reports/{report_id}", response_class=HTMLResponse)
def report_page(request: Request, report_id: DbInt) -> Response:
    user(request)
    with request.app.state.sessions() as s:
        report = get_or_404(s, Report, report_id)
        return stored_document(report.html)


@router.get("/reports/{report_id}/pdf")
def report_pdf(request: Request, report_id: DbInt) -> Response:
    user(request)
    with request.app.state.sessions() as s:
        report = s.get(Report, report_id)
        if report is None or report.pdf is None:
            raise NotFound(f"no PDF for report {report_id}")
        return Response(report.pdf, media_type="application/pdf",
                        headers={"Content-Disposition": f'inline; filename="report-{report_id}.pdf"'})


@router.post("/assets/{asset_id}/reports", name="createAssetReport")
def report_now(request: Request, asset_id: DbInt) -> Response:
    try:
        user(request, "write")
    except Forbidden as exc:
        return RedirectResponse(f"/assets/{asset_id}?error={quote('Report not built: ' + str(exc))}#reports",
                                status_code=303)
    with request.app.state.sessions() as s:
        start, end = default_period(s, asset_id)
        report = build_report(s, asset_id, start, end)
        s.commit()
        rid = report.id
    return RedirectResponse(f"/reports/{rid}", status_code=303)
