"""Records: upload with analysis, list, get, raw download, plot arrays, delete; calibration baselines;
the asset's twin curve and synthetic records.

The routes are plain ``def`` functions, which FastAPI runs in its worker thread pool, but for the
upload: it reads its body as a stream into the staging area (:mod:`service.uploads`), then stores
and analyses in that thread pool, the analysis itself in the monitor's process pool, so an upload
never blocks the event loop.
"""

from __future__ import annotations

import asyncio
import math
import time
from datetime import datetime
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from pydantic_core import to_json
from sqlalchemy import select
from starlette.concurrency import run_in_threadpool

from db.models import Analysis, Asset, Baseline, Record
from twin.synthesis import SynthesisSpec

from service.access.gate import allow_body
from service.audit.trail import about
from service.fleet.assets import asset_machine, asset_stage_index, outside_operating_range
from service.alarms import store as alarm_store
from service.api.deps import MonitorDep, SessionDep, scope
from service.access.principal import Principal
from service.storage import get_or_404
from service.errors import Forbidden, InvalidInput, NotFound, TooManyRequests
from service.ingest.filenames import content_disposition
from service.ingest.downloads import raw_download
from service.params import DB_INT_MAX, DbInt, parse_time
from service.curves.keys import asset_context
from service.monitor import Monitor
from service.records.derived import rebuild_derived
from service.records.reanalyse import check_raw
from service.analysis.pipeline import alternative_labels, analysis_curve
from service.analysis.synthetic_files import synthetic_file
from service.analysis.twin_views import spectrum_markers
from service.analysis import views
from service.api.dashboard import CSV_TOO
from service.fleet import export
from service.uploads import FORM_OVERHEAD_BYTES, UploadForm, receive_upload, store_upload
from service.jobs.queued import accept_upload

router = APIRouter(prefix="/api/v1")

MAX_SYNTHETIC_SAMPLES = 4_000_000
SPEED_HELP = "Driver speed of the monitored stage, 1 to 100,000 rpm (default the asset's nominal)."
TORQUE_HELP = "Driver torque of the monitored stage, 0 to 10^7 N m (default the asset's nominal)."
#: What a refused upload tells the client to wait: about one upload's analysis.
UPLOAD_RETRY_S = 5
#: The longest ``?wait=`` of a queued upload, and how often it looks at its record meanwhile.
MAX_WAIT_S = 60
WAIT_POLL_S = 0.1


class RecordPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    asset_id: int
    recorded_at: datetime
    operating_hours: float | None
    speed_rpm: float | None
    torque_nm: float | None
    torque_uncertainty_pct: float | None = None
    content_hash: str
    filename: str
    original_filename: str | None = Field(default=None, description=(
        "The file name as the client sent it, control characters and '%' percent-encoded (UTF-8); "
        "`filename` is the stored, sanitised name."))
    size_bytes: int
    fs_hz: float
    fs_source: Literal["file", "given"] | None = Field(default=None, description=(
        "Where `fs_hz` came from: `file` (the file's own field, `fs_field`) or `given` (the upload's `fs`; "
        "`fs_field` names the file's own rate where it has one, which agreed)."))
    fs_field: str | None = Field(default=None, description=(
        "The file's field that carries the rate, e.g. `Data1_header.SampleRate` (a MAT header struct), "
        "`/acc/x@sample_rate` (an HDF5 dataset's attribute), `fmt.nSamplesPerSec` (WAV)."))
    unit: str | None = Field(default=None, description="The vibration's unit as recorded (converted to m/s^2).")
    unit_source: Literal["given", "sensor", "file", "default"] | None = Field(default=None, description=(
        "Where `unit` came from, first to last: the upload's `unit` (`given`), the asset's `sensor.unit` "
        "(`sensor`), the file's header (`file`, its field `unit_field`), else m/s^2 (`default`)."))
    unit_field: str | None = None
    samples: int
    channels: list[str]
    baseline_depth_um: float | None = None
    state: str | None = None
    wear_depth_um: float | None = None
    created_at: datetime
    status: str = Field(default="analysed", description=(
        "`queued` (stored; its analysis is a job on the queue), `analysed` or `failed` (`error` says why). "
        "Always `analysed` in embedded mode."))
    error: str | None = None
    raw: Literal["present", "expired"] = Field(default="present", description=(
        "`expired`: the raw file was removed by the raw-file retention (GEARWATCH_RAW_RETENTION_DAYS or "
        "the asset's `raw_retention_days`), its analysis and stored plots kept; the raw download answers 410."))
    raw_expired_at: datetime | None = None
    context: dict[str, Any] | None = Field(default=None, description=(
        "The operating point read beside the record, as the upload's `context` gave it: "
        "{name: {value, node, at}}, e.g. an agent's OPC UA reading of the PLC's `speed_rpm`."))


class RecordWithAnalysis(RecordPublic):
    analysis: dict[str, Any] | None
    duplicate: bool = False
    differs: list[str] = Field(default_factory=list, description=(
        "Of a duplicate (the asset has these bytes): the fields sent with it that differ from the stored "
        "record's, which the duplicate does not apply; `PATCH /api/v1/assets/{asset_id}/records/{record_id}` "
        "changes them and analyses the record again."))
    analysis_meta: dict[str, Any] | None = None


class RecordCorrected(RecordWithAnalysis):
    changed: list[str] = Field(description="The fields whose value changed (the record was analysed again).")


class RecordCorrection(BaseModel):
    """A stored record's metadata, corrected: the fields given replace the record's (``null``
    clears one: the asset's operating point, the file's rate, the asset's sensor unit), as the
    upload's form would have set them, with the same bounds."""

    model_config = ConfigDict(extra="forbid")
    speed_rpm: float | None = Field(default=None, description=SPEED_HELP)
    torque_nm: float | None = Field(default=None, description=TORQUE_HELP)
    torque_uncertainty_pct: float | None = None
    operating_hours: float | None = None
    fs: float | None = Field(default=None, description="Sampling rate, Hz; one that contradicts the file's own is "
                             "rejected (422) unless force_fs is true.")
    force_fs: bool | None = None
    vibration_channel: str | None = None
    tacho_channel: str | None = None
    pulses_per_rev: int | None = None
    unit: Literal["m/s^2", "g", "mm/s^2", "V"] | None = None


class RecordsPublic(BaseModel):
    data: list[RecordPublic]
    count: int


class SpectrumPublic(BaseModel):
    record_id: int
    recorded_at: datetime
    x: list[float]
    amplitude: list[float]


class SpectraPublic(BaseModel):
    data: list[SpectrumPublic]
    count: int
    kind: views.SpectrumKind
    x_unit: str = Field(description="`order` (of the TSA's shaft) for the order and envelope spectra, `Hz` for the Hz spectrum.")
    units: str = Field(default="m/s^2", description="The amplitudes' unit.")


class LinePoint(BaseModel):
    record_id: int
    recorded_at: datetime
    x: float = Field(description="Where the line is in this record's spectrum (its nearest or largest line).")
    amplitude: float


class LineTrendPublic(BaseModel):
    data: list[LinePoint]
    count: int
    kind: views.SpectrumKind
    x: float
    width: float | None
    x_unit: str
    units: str = "m/s^2"


class BaselineBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    depth_um: float = Field(ge=0, description="The known wear depth of the record, um (0 for a new gear).")


class SyntheticBody(BaseModel):
    """The bounds are the upload table's (README): a wear state of a real gearbox, a record a real
    data logger takes. They are checked before any work; the work itself has the heavy requests'
    time budget (``service.heavy``), as 10^6 h of wear simulation is minutes of CPU."""

    model_config = ConfigDict(extra="forbid")
    depth_um: float | None = Field(default=None, ge=0, le=1000, description="Wear depth, 0 to 1000 um.")
    hours: float | None = Field(default=None, ge=0, le=1e6, description="Operating hours, 0 to 10^6 h.")
    duration_s: float = Field(default=10.0, gt=0, le=3600, description="Record length, over 0 to 3600 s.")
    fs: float = Field(default=25600.0, ge=100, le=1e6, description="Sampling rate, 100 Hz to 1 MHz.")
    snr_db: float = Field(default=20.0, ge=-40, le=200, description="Signal to noise ratio, -40 to 200 dB.")
    gain: float = Field(default=1.0, gt=0, lt=1e9, description="Transfer-path gain, over 0 to below 10^9.")
    seed: int = Field(default=0, ge=0, le=DB_INT_MAX)
    path_seed: int = Field(default=0, ge=0, le=DB_INT_MAX)
    format: str = Field(default="wav", pattern="^(wav|npz|csv)$")


def _public(record: Record, analysis: Analysis | None, baseline: float | None) -> dict[str, Any]:
    out = RecordPublic.model_validate(record).model_dump()
    out.update((record.read_options or {}).get("reading") or {})
    out["baseline_depth_um"] = baseline
    out["raw"] = "present" if record.raw_expired_at is None else "expired"
    if analysis is not None:
        out["state"] = analysis.state
        out["wear_depth_um"] = analysis.wear_depth_um
    return out


def _with_analysis(record: Record, analysis: Analysis | None, baseline: float | None,
                   duplicate: bool = False, differs: tuple[str, ...] = ()) -> dict[str, Any]:
    out = _public(record, analysis, baseline)
    out["analysis"] = None if analysis is None else analysis.payload
    out["analysis_meta"] = None if analysis is None else {
        "code_version": analysis.code_version, "curve_hash": analysis.curve_hash,
        "analysed_at": analysis.created_at.isoformat(), "calibrated": analysis.calibrated}
    out["duplicate"] = duplicate
    out["differs"] = list(differs)
    return out


def _baseline_of(session: Any, record_id: int) -> float | None:
    return session.scalar(select(Baseline.depth_um).where(Baseline.record_id == record_id))


class UploadFields(BaseModel):
    """One record and what the format does not say about it. Numbers are sent as text fields."""

    # documents the request body; the route reads the body as a stream (service.uploads)
    model_config = ConfigDict(title="UploadRecordForm")

    file: bytes = Field(description="The record: WAV, CSV/TXT, NPY/NPZ, MAT, TDMS, UFF or HDF5, optionally gzipped.")
    recorded_at: str | None = Field(default=None, description="ISO 8601; default: now.")
    operating_hours: str | None = None
    speed_rpm: str | None = Field(default=None, description="Default: the asset's operating point.")
    torque_nm: str | None = Field(default=None, description="A prior of the wear fit's torque; default: unknown, "
                                  "fitted over the asset's operating range.")
    torque_uncertainty_pct: str | None = Field(default=None, description="How well torque_nm is known, %; default 5.")
    baseline_depth_um: str | None = Field(default=None, description="Marks the record as a calibration baseline.")
    fs: str | None = Field(default=None, description="Sampling rate, Hz, where the format lacks it; one that "
                           "contradicts the file's own is rejected (422) unless force_fs=true.")
    force_fs: str | None = Field(default=None, description="true: use fs even where the file carries another rate.")
    vibration_channel: str | None = None
    tacho_channel: str | None = None
    pulses_per_rev: str | None = None
    unit: str | None = Field(default=None, description="The vibration's unit for this record (m/s^2, g, mm/s^2, V); "
                             "default: the asset's sensor.unit.")
    context: str | None = Field(default=None, description=(
        "JSON: the operating point read beside the record, {name: {value, node, at}} "
        "(`gearwatch agent` sends the PLC's speed_rpm, torque_nm, operating_hours); returned with the record."))


UPLOAD_BODY = {"requestBody": {"required": True, "content": {
    "multipart/form-data": {"schema": UploadFields.model_json_schema()}}}}


def _store_upload(monitor: Monitor, metrics: Any, asset_id: int, form: UploadForm) -> tuple[dict[str, Any], bool]:
    t0 = time.perf_counter()
    try:
        stored = store_upload(monitor, asset_id, form)
    except Exception:
        metrics.analyses.labels("rejected").inc()
        raise
    if stored.duplicate:
        metrics.duplicates.inc()
    else:
        metrics.analysis_seconds.observe(time.perf_counter() - t0)
        metrics.analyses.labels("stored").inc()
    with monitor.sessions() as s:
        baseline = _baseline_of(s, stored.record.id)
    return _with_analysis(stored.record, stored.analysis, baseline, stored.duplicate, stored.differs), stored.duplicate


def _accept_upload(monitor: Monitor, queue: Any, asset_id: int, form: UploadForm) -> tuple[dict[str, Any], bool]:
    accepted = accept_upload(monitor, queue, asset_id, form)
    return (_with_analysis(accepted.record, accepted.analysis, accepted.baseline_depth_um, accepted.duplicate,
                           accepted.differs), accepted.duplicate)


def _record_now(monitor: Monitor, record_id: int) -> dict[str, Any] | None:
    with monitor.sessions() as s:
        record = s.get(Record, record_id)
        if record is None:
            return None
        analysis = s.scalar(select(Analysis).where(Analysis.record_id == record_id))
        return _with_analysis(record, analysis, _baseline_of(s, record_id))


async def _queued_answer(monitor: Monitor, body: dict[str, Any], wait_s: float) -> JSONResponse:
    """202 with the queued record and where to poll it, or 201 once its job ended within ``wait_s``."""
    deadline = time.monotonic() + wait_s
    while wait_s > 0 and time.monotonic() < deadline:
        await asyncio.sleep(WAIT_POLL_S)
        now = await run_in_threadpool(_record_now, monitor, body["id"])
        if now is None or now["status"] != "queued":
            body = now or body
            break
    status = 202 if body["status"] == "queued" else 201
    return JSONResponse(RecordWithAnalysis.model_validate(body).model_dump(mode="json"), status_code=status,
                        headers={"Location": f"/api/v1/records/{body['id']}"})


@router.post("/assets/{asset_id}/records", status_code=201, response_model=RecordWithAnalysis,
             operation_id="uploadRecord", tags=["records"], openapi_extra=UPLOAD_BODY,
             responses={200: {"description": "The same bytes were uploaded for this asset before: that record."},
                        202: {"description": "Queued mode: the record is stored with status `queued` and "
                                             "`analysis: null`; poll `Location`.", "model": RecordWithAnalysis},
                        413: {"description": "Too large"}, 415: {"description": "Unsupported format"},
                        422: {"description": "Unreadable or meaningless content"}})
async def upload_record(asset_id: DbInt, request: Request, monitor: MonitorDep,
                        who: Annotated[Principal, scope("write")],
                        wait: Annotated[float, Query(ge=0, le=MAX_WAIT_S, description=(
                            "Queued mode: wait up to this many seconds for the analysis (201 when it ends in "
                            "time, else 202). Embedded mode always answers with the analysis."))] = 0) -> Any:
    """Upload one record (multipart field ``file`` plus the optional fields of the form) and answer
    with the stored record and its analysis. The body is streamed into the staging area as it
    arrives; the analysis and the database work run off the event loop. A key runs at most
    ``GEARWATCH_MAX_UPLOADS_PER_KEY`` uploads at once (429 with Retry-After beyond). In queued mode
    (``GEARWATCH_QUEUE_URL``) every check that the form and the file's headers decide runs first
    (4xx, nothing stored; what only the samples show fails the record in its job, ``error`` saying
    why); the record is then stored ``queued``, its analysis put on the job queue, and the answer is 202
    with ``Location`` to poll (or 201 with ``?wait=``, when the analysis ends in time)."""
    limit = monitor.settings.max_upload_bytes
    queue = getattr(request.app.state, "queue", None)
    with monitor.upload_slots.hold(who.name) as slot:
        if slot is None:
            raise TooManyRequests(f"the key {who.name!r} has {monitor.settings.max_uploads_per_key} uploads running "
                                  "(GEARWATCH_MAX_UPLOADS_PER_KEY); send this one when one of them is done",
                                  UPLOAD_RETRY_S)
        allow_body(request, limit + FORM_OVERHEAD_BYTES, "GEARWATCH_MAX_UPLOAD_BYTES")
        form = await receive_upload(request, monitor.blobs, limit)
        if queue is not None:
            body, duplicate = await run_in_threadpool(_accept_upload, monitor, queue, asset_id, form)
        else:
            body, duplicate = await run_in_threadpool(_store_upload, monitor, request.app.state.metrics, asset_id, form)
    if queue is not None and not duplicate:
        return await _queued_answer(monitor, body, wait)
    if duplicate:
        return JSONResponse(RecordWithAnalysis.model_validate(body).model_dump(mode="json"), status_code=200)
    return body


@router.get("/assets/{asset_id}/records", response_model=RecordsPublic, operation_id="listRecords",
            tags=["records"], dependencies=[scope("read")], responses=CSV_TOO)
def list_records(asset_id: DbInt, session: SessionDep, request: Request,
                 limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                 offset: Annotated[DbInt, Query(ge=0)] = 0, from_: Annotated[str | None, Query(alias="from")] = None,
                 to: str | None = None, order: Annotated[str, Query(pattern="^(asc|desc)$")] = "desc") -> Any:
    """``Accept: text/csv``: the page of records as a table (``export.RECORD_COLUMNS``)."""
    get_or_404(session, Asset, asset_id)
    cond = [Record.asset_id == asset_id]
    start, end = parse_time("from", from_), parse_time("to", to)
    if start is not None:
        cond.append(Record.recorded_at >= start)
    if end is not None:
        cond.append(Record.recorded_at <= end)
    rows, count = export.record_rows(session, cond, newest_first=order == "desc", limit=limit, offset=offset)
    if export.wants_csv(request.headers.get("accept", "")):
        return export.csv_response(export.records_csv(rows), f"asset-{asset_id}-records.csv")
    return {"data": [_public(r, a, b) for r, a, b in rows], "count": count}


@router.get("/assets/{asset_id}/spectra", response_model=SpectraPublic, operation_id="listSpectra", tags=["records"],
            dependencies=[scope("read")], responses=CSV_TOO)
def list_spectra(asset_id: DbInt, session: SessionDep, request: Request, kind: views.SpectrumKind = "order",
                 limit: Annotated[int, Query(ge=1, le=views.MAX_SPECTRA)] = 50) -> Any:
    """The stored spectra of the asset's latest ``limit`` records, oldest first (a waterfall's
    rows): the TSA order spectrum, the Hz spectrum or the envelope spectrum, as stored with each
    analysis (no raw file is read). ``Accept: text/csv``: ``x,amplitude`` of one record,
    ``record_id,x,amplitude`` of several."""
    get_or_404(session, Asset, asset_id)
    data = views.spectra_of(session, asset_id, kind, limit)
    if export.wants_csv(request.headers.get("accept", "")):
        return export.csv_response(export.spectra_csv(data), f"asset-{asset_id}-{kind}-spectra.csv")
    body = {"data": data, "count": len(data), "kind": kind, "x_unit": "Hz" if kind == "hz" else "order",
            "units": "m/s^2"}
    # encoded by pydantic-core directly: validating and encoding 200 spectra through the response
    # model took longer than reading them (the model documents the answer)
    return Response(to_json(body), media_type="application/json")


@router.get("/assets/{asset_id}/spectra/line", response_model=LineTrendPublic, operation_id="getSpectrumLineTrend",
            tags=["records"], dependencies=[scope("read")], responses=CSV_TOO)
def spectrum_line_trend(asset_id: DbInt, session: SessionDep, request: Request,
                        x: Annotated[str, Query(description="The line: an order (order and envelope spectra) or Hz.")],
                        kind: Annotated[str, Query(description="`order`, `hz` or `envelope`.")] = "order",
                        width: Annotated[str | None, Query(description=(
                            "Take the largest line within +-width of x (same unit); default: the nearest line."))] = None,
                        limit: Annotated[int, Query(ge=1, le=views.MAX_SPECTRA)] = views.MAX_SPECTRA) -> Any:
    """The amplitude of one line of the stored spectra over the asset's latest ``limit`` records,
    oldest first (a line picked in the spectrum, trended): read from the spectra stored with each
    analysis, no raw file. 422, quoting the value, for an unknown ``kind``, a non-numeric ``x`` or
    ``width``, or an ``x`` outside the stored spectra. ``Accept: text/csv``: ``t,value,record_id,x``."""
    # kind, x and width are read as text so that a bad one is refused with its value quoted
    spectrum, at, half = views.line_query(kind, x, width)
    get_or_404(session, Asset, asset_id)
    data = views.line_trend(session, asset_id, spectrum, at, half, limit)
    if export.wants_csv(request.headers.get("accept", "")):
        return export.csv_response(export.line_csv(data), f"asset-{asset_id}-{kind}-line-{at:g}.csv")
    return {"data": data, "count": len(data), "kind": spectrum, "x": at, "width": half,
            "x_unit": "Hz" if spectrum == "hz" else "order", "units": "m/s^2"}


@router.get("/records/{record_id}", response_model=RecordWithAnalysis, operation_id="getRecord", tags=["records"],
            dependencies=[scope("read")])
def get_record(record_id: DbInt, session: SessionDep) -> Any:
    record = get_or_404(session, Record, record_id)
    analysis = session.scalar(select(Analysis).where(Analysis.record_id == record_id))
    return _with_analysis(record, analysis, _baseline_of(session, record_id))


@router.patch("/assets/{asset_id}/records/{record_id}", response_model=RecordCorrected, operation_id="correctRecord",
              tags=["records"], dependencies=[scope("write")],
              responses={409: {"description": "The record's analysis is queued: correct it once analysed."},
                         410: {"description": "The raw file the new analysis needs expired under the raw-file "
                                              "retention (or is missing); the record is unchanged."},
                         422: {"description": "A field out of its bounds, an fs the file contradicts, or a "
                                              "channel the file does not have; the record is unchanged."}})
def correct_record(asset_id: DbInt, record_id: DbInt, body: RecordCorrection, monitor: MonitorDep) -> Any:
    """Correct a stored record's metadata (speed, torque, hours, fs, channels, unit), as an upload
    of the same bytes with corrected fields cannot (it answers the stored record, `duplicate: true`,
    naming the fields that differ): the record is analysed again from its raw file, and the
    asset's wear re-estimated and its alarms re-evaluated as after an upload."""
    changes = body.model_dump(include=body.model_fields_set)
    if body.pulses_per_rev is None and "pulses_per_rev" in changes:
        changes["pulses_per_rev"] = 1  # cleared: once per revolution, the form's default
    amended = monitor.amend(asset_id, record_id, changes)
    with monitor.sessions() as s:
        record = get_or_404(s, Record, record_id)
        analysis = s.scalar(select(Analysis).where(Analysis.record_id == record_id))
        return {**_with_analysis(record, analysis, _baseline_of(s, record_id)), "changed": list(amended.changed)}


@router.get("/records/{record_id}/raw", operation_id="downloadRecord", tags=["records"],
            dependencies=[scope("read")], response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}},
                       410: {"description": "The raw file is no longer in the blob store: expired under the "
                                            "raw-file retention, or missing (the analysis is kept)."}})
def download_record(record_id: DbInt, session: SessionDep, monitor: MonitorDep) -> Response:
    record = get_or_404(session, Record, record_id)
    check_raw(record)
    return raw_download(monitor.blobs, record)


@router.get("/records/{record_id}/plot", operation_id="getRecordPlot", tags=["records"], dependencies=[scope("read")])
def record_plot(record_id: DbInt, session: SessionDep) -> dict[str, Any]:
    """What the pages plot of the record (stored with its analysis: no raw file is read), with
    ``markers``: the gear train's kinematic lines (every shaft, every mesh with its shaft sidebands,
    the gear file's bearings' BPFO/BPFI/BSF/FTF) as {``order``, ``kind``, ``label``} in orders of the
    TSA's shaft, up to the order and envelope spectra's last order."""
    record = get_or_404(session, Record, record_id)
    plot = views.plot_of(session, record)
    top = max([0.0, *plot["order_spectrum"]["order"][-1:], *plot["envelope"]["order"][-1:]])
    asset = get_or_404(session, Asset, record.asset_id)
    machine = asset_machine(asset)
    plot["markers"] = spectrum_markers(machine, asset_stage_index(asset, machine), top)
    return plot


@router.delete("/records/{record_id}", status_code=204, operation_id="deleteRecord", tags=["records"],
               dependencies=[scope("admin")])
def delete_record(record_id: DbInt, session: SessionDep, monitor: MonitorDep) -> Response:
    """Delete a record and its analysis (the raw file stays in the content store while any asset
    uses the same bytes; ``gearwatch housekeeping`` removes it once no record references it)."""
    record = get_or_404(session, Record, record_id)
    asset_id = record.asset_id
    was_baseline = _baseline_of(session, record_id) is not None
    session.delete(record)
    session.flush()
    rebuild_derived(session, asset_id)
    alarm_store.reevaluate(session, asset_id, "record deleted")
    session.commit()
    if was_baseline:
        monitor.reestimate(asset_id)
    return Response(status_code=204)


@router.put("/records/{record_id}/baseline", operation_id="setBaseline", tags=["calibration"],
            dependencies=[scope("write"), about("baseline")])
def set_baseline(record_id: DbInt, body: BaselineBody, session: SessionDep, monitor: MonitorDep) -> dict[str, Any]:
    """Mark the record as a calibration baseline at a known wear depth; the asset's wear estimates
    are recomputed with the new calibration."""
    record = get_or_404(session, Record, record_id)
    n = monitor.set_baseline(record.asset_id, record_id, body.depth_um)
    return {"record_id": record_id, "depth_um": body.depth_um, "reestimated": n}


@router.delete("/records/{record_id}/baseline", operation_id="unsetBaseline", tags=["calibration"],
               dependencies=[scope("write"), about("baseline")])
def unset_baseline(record_id: DbInt, session: SessionDep, monitor: MonitorDep) -> dict[str, Any]:
    record = get_or_404(session, Record, record_id)
    row = session.scalar(select(Baseline).where(Baseline.record_id == record_id))
    if row is None:
        raise NotFound(f"record {record_id} is not a baseline")
    session.delete(row)
    session.commit()
    return {"record_id": record_id, "reestimated": monitor.reestimate(record.asset_id)}


@router.get("/assets/{asset_id}/baselines", operation_id="listBaselines", tags=["calibration"],
            dependencies=[scope("read")])
def list_baselines(asset_id: DbInt, session: SessionDep) -> dict[str, Any]:
    get_or_404(session, Asset, asset_id)
    rows = session.execute(select(Baseline, Record.recorded_at).join(Record, Record.id == Baseline.record_id)
                           .where(Baseline.asset_id == asset_id).order_by(Baseline.id)).all()
    data = [{"record_id": b.record_id, "depth_um": b.depth_um, "recorded_at": t.isoformat(),
             "marked_at": b.created_at.isoformat()} for b, t in rows]
    return {"data": data, "count": len(data)}


@router.delete("/assets/{asset_id}/baselines", operation_id="clearBaselines", tags=["calibration"],
               dependencies=[scope("write"), about("baseline")])
def clear_baselines(asset_id: DbInt, monitor: MonitorDep) -> dict[str, Any]:
    return {"asset_id": asset_id, "reestimated": monitor.clear_baselines(asset_id)}


def _curve_context(monitor: Monitor, asset_id: int, speed_rpm: float | None, torque_nm: float | None) -> Any:
    """The context of the asset's curve at the asked point, and the curve when it is built already
    (None: it needs a build)."""
    with monitor.sessions() as session:
        asset = get_or_404(session, Asset, asset_id)
        outside = outside_operating_range(asset, speed_rpm, torque_nm)
        if outside is not None:
            raise InvalidInput(outside)
        ctx = asset_context(asset, speed_rpm)
    try:
        return ctx, monitor.curve(ctx, may_build=False)
    except Forbidden:
        return ctx, None


#: what a heavy request (``service.heavy``) may answer besides its result
HEAVY = {429: {"description": "The key has GEARWATCH_MAX_HEAVY_PER_KEY heavy requests running; retry after Retry-After"},
         503: {"description": "The build slots (GEARWATCH_MAX_CURVE_BUILDS) are taken; retry after Retry-After"}}


@router.get("/assets/{asset_id}/twin/curve", operation_id="getTwinCurve", tags=["twin"], responses=HEAVY)
async def twin_curve(asset_id: DbInt, request: Request, monitor: MonitorDep, who: Annotated[Principal, scope("read")],
                     speed_rpm: Annotated[float | None, Query(ge=1, le=1e5, description=SPEED_HELP)] = None,
                     torque_nm: Annotated[float | None, Query(ge=0, le=1e7, description=TORQUE_HELP)] = None,
                     ) -> dict[str, Any]:
    """The twin curve the asset's analyses use at its (or the given) operating point, which must
    lie inside the asset's ``operating_range`` (422 outside). A curve not built yet is built for a
    key of scope write (a read key gets 403), as a heavy request (``service.heavy``: at most
    ``GEARWATCH_MAX_CURVE_BUILDS`` builds at once, 503 with Retry-After beyond;
    ``GEARWATCH_MAX_HEAVY_PER_KEY`` per key, 429 beyond; stopped past ``GEARWATCH_HEAVY_BUDGET_S``, 422)."""
    ctx, held = await run_in_threadpool(_curve_context, monitor, asset_id, speed_rpm, torque_nm)
    if held is None:
        if not who.covers("write"):
            raise Forbidden(f"the twin curve at speed_rpm={ctx.op.speed_rpm:g}, torque_nm={ctx.op.torque_nm:g} is "
                            "not built yet, and building one needs scope 'write'")
        built, built_key, _ = await request.app.state.heavy.run(request, who.name, analysis_curve, ctx,
                                                                  monitor.settings.cache_dir)
        await run_in_threadpool(monitor.curves.keep, built_key, built)
        held = built, built_key
    curve, key = held
    torque = curve.nominal_torque_nm if torque_nm is None else torque_nm
    # the curve holds a torque axis: the amplitudes at the asked torque, read off it
    amplitudes = np.stack([curve.at(d, torque) for d in curve.depth_um], axis=1)
    return {"input_hash": key, "wear_depth_um": curve.depth_um.tolist(), "hours": curve.hours.tolist(),
            "depth_end_um": curve.depth_end_um, "end_reason": curve.end_reason, "wear_limit_um": ctx.wear_limit_um,
            "amplitudes": amplitudes.tolist(), "units": "m/s^2 (at the twin's sensor, before calibration)",
            "alternatives": {"labels": list(alternative_labels()), "amplitudes": np.asarray(curve.alternatives).tolist(),
                             "torque_nm": curve.nominal_torque_nm},
            "torque_axis_nm": None if curve.torque_nm is None else np.asarray(curve.torque_nm).tolist(),
            "speed_rpm": ctx.op.speed_rpm, "torque_nm": torque, "teeth": ctx.pair.driver.teeth,
            "mesh_frequency_hz": ctx.pair.driver.teeth * ctx.op.speed_rad_s / (2 * math.pi)}


MEDIA = {"wav": "audio/wav", "npz": "application/octet-stream", "csv": "text/csv"}


@router.post("/assets/{asset_id}/twin/synthetic", operation_id="synthesizeRecord", tags=["twin"],
             response_class=Response,
             responses={200: {"content": {"audio/wav": {}, "text/csv": {}, "application/octet-stream": {}}}, **HEAVY})
async def synthetic_record(asset_id: DbInt, body: SyntheticBody, request: Request, monitor: MonitorDep,
                           who: Annotated[Principal, scope("read")]) -> Response:
    """A synthetic record of the asset for a wear state (give ``depth_um`` or ``hours``): vibration
    (channel 0, m/s^2) and a once-per-revolution tacho (channel 1); the truth is in the headers. A
    heavy request (``service.heavy``): in a process of its own within ``GEARWATCH_HEAVY_BUDGET_S``,
    at most ``GEARWATCH_MAX_HEAVY_PER_KEY`` at once per key."""
    if (body.hours is None) == (body.depth_um is None):
        raise InvalidInput(f"hours={body.hours!r}, depth_um={body.depth_um!r}: give exactly one of them")
    if body.duration_s * body.fs > MAX_SYNTHETIC_SAMPLES:
        raise InvalidInput(f"duration_s x fs = {body.duration_s * body.fs:.0f} samples is over {MAX_SYNTHETIC_SAMPLES}")
    if body.format == "wav" and body.fs != round(body.fs):
        raise InvalidInput(f"fs={body.fs!r}: a WAV file needs an integer sampling rate; ask for npz or csv")
    asset = await run_in_threadpool(_asset_of, monitor, asset_id)
    ctx = asset_context(asset)
    spec = SynthesisSpec(duration_s=body.duration_s, fs_hz=body.fs, snr_db=body.snr_db, gain=body.gain,
                         seed=body.seed, path_seed=body.path_seed,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(ctx.stage_index))
    made = await request.app.state.heavy.run(request, who.name, synthetic_file, ctx, body.hours, body.depth_um, spec,
                                             body.format)
    name = f"{asset.name}-{made.wear_depth_um:.2f}um.{body.format}"
    return Response(made.data, media_type=MEDIA[body.format], headers={
        "Content-Disposition": content_disposition(name),
        "X-Gearwatch-Wear-Depth-Um": f"{made.wear_depth_um:.6g}",
        "X-Gearwatch-Hours": f"{made.hours:.6g}",
        "X-Gearwatch-Mesh-Frequency-Hz": f"{made.mesh_frequency_hz:.6g}"})


def _asset_of(monitor: Monitor, asset_id: int) -> Asset:
    with monitor.sessions() as session:
        return get_or_404(session, Asset, asset_id)
