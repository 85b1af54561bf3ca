"""Report schedules and reports. A report answers by the ``Accept`` header: JSON (default), HTML."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import func, select

from db.models import Asset, Report, ReportSchedule

from service.access.paths import of_visible_assets
from service.api.deps import CallerDep, OutboundDep, SessionDep, scope
from service.errors import NotAcceptable, NotFound, ServiceError
from service.reports.health import build_report, default_period
from service.jobs.scheduler import MIN_INTERVAL_S, check_schedule
from service.notify.outbox import abandon_waiting
from service.storage import commit_unique, get_or_404
from service.params import DB_INT_MAX, DbInt, check_time
from service.web.guard import stored_document
from service.fleet.export import negotiate

router = APIRouter(prefix="/api/v1", tags=["reports"])

FORMATS = ("json", "html")
WEBHOOK_URL = ("receives each report's JSON summary: http or https, no credentials, to an address the outbound "
               "policy admits (GEARWATCH_OUTBOUND_ALLOW opens private ones)")
SECRET = "write-only: signs each webhook body, X-Gearwatch-Signature: sha256=<hex HMAC-SHA256>"


class ScheduleCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=200)
    asset_id: DbInt | None = Field(default=None, description="The asset; none for a fleet report.")
    cron: str | None = Field(default=None, min_length=9, max_length=100, description=(
        "Crontab expression in UTC, e.g. '0 6 * * 1'."))
    interval_s: int | None = Field(default=None, ge=MIN_INTERVAL_S, le=DB_INT_MAX, description=(
        "Or a fixed period in seconds, 60 to 2^31-1."))
    anchor: datetime | None = Field(default=None, description=(
        "Start of the first period, 1970-01-01 to before 2200-01-01 (UTC; default: now)."))
    format: str = Field(default="html", pattern="^(json|html)$")
    webhook_url: str | None = Field(default=None, max_length=500, description=WEBHOOK_URL)
    secret: str | None = Field(default=None, min_length=16, max_length=500, description=SECRET)
    enabled: bool = True


class ScheduleUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # left out: unchanged; null is refused (422), as a schedule is on or off
    enabled: bool = Field(default=None)
    webhook_url: str | None = Field(default=None, max_length=500, description=WEBHOOK_URL)
    secret: str | None = Field(default=None, min_length=16, max_length=500, description=SECRET + "; null removes it")


class SchedulePublic(BaseModel):
    id: int
    name: str
    asset_id: int | None
    cron: str | None
    interval_s: int | None
    anchor: datetime
    format: str
    webhook_url: str | None
    has_secret: bool
    enabled: bool
    created_at: datetime
    outbound_refused: bool = Field(description="the outbound policy refuses the webhook_url (found at the "
                                   "service's start): nothing is delivered to it until the policy allows it")
    outbound_refused_reason: str | None = Field(description="why, when refused")
    skipped_periods: int = Field(default=0, description=(
        "Due periods the catch-up did not make: it makes the most recent GEARWATCH_REPORT_CATCHUP_MAX ones"))


class ReportBody(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    from_: datetime | None = Field(default=None, alias="from", description="1970-01-01 to before 2200-01-01 (UTC)")
    to: datetime | None = Field(default=None, description="1970-01-01 to before 2200-01-01 (UTC)")


def _schedule_public(row: ReportSchedule) -> dict[str, Any]:
    return {"id": row.id, "name": row.name, "asset_id": row.asset_id, "cron": row.cron, "interval_s": row.interval_s,
            "anchor": row.anchor, "format": row.format, "webhook_url": row.webhook_url,
            "has_secret": bool(row.secret), "enabled": row.enabled, "created_at": row.created_at,
            "outbound_refused": row.outbound_refused is not None, "outbound_refused_reason": row.outbound_refused,
            "skipped_periods": row.skipped_periods}


def _report_public(r: Report) -> dict[str, Any]:
    return {"id": r.id, "schedule_id": r.schedule_id, "asset_id": r.asset_id, "period_start": r.period_start.isoformat(),
            "period_end": r.period_end.isoformat(), "created_at": r.created_at.isoformat(),
            "state": r.summary.get("state"), "formats": ["application/json", "text/html"] + (
                ["application/pdf"] if r.has_pdf else [])}


@router.post("/report-schedules", status_code=201, response_model=SchedulePublic, operation_id="createReportSchedule",
             dependencies=[scope("write")])
def create_schedule(body: ScheduleCreate, session: SessionDep, policy: OutboundDep, who: CallerDep) -> Any:
    """A report schedule; a ``webhook_url`` the outbound policy refuses is a 422, the secret is
    never shown again."""
    check_schedule(body.cron, body.interval_s)
    if body.webhook_url is not None:
        policy.admit(body.webhook_url, field="webhook_url")
    anchor = datetime.now(timezone.utc) if body.anchor is None else check_time("anchor", body.anchor)
    if body.asset_id is None:
        who.require_tree("write", "a report schedule of the whole fleet")
    else:
        asset = session.get(Asset, body.asset_id)
        if asset is None or not who.sees(asset.path):
            raise NotFound(f"no asset with id {body.asset_id}")
        who.require_on(asset.path, "write")
    row = ReportSchedule(name=body.name, asset_id=body.asset_id, cron=body.cron, interval_s=body.interval_s,
                         anchor=anchor, format=body.format,
                         webhook_url=body.webhook_url, secret=body.secret, enabled=body.enabled)
    session.add(row)
    commit_unique(session, f"a report schedule named {body.name!r} exists already")
    return _schedule_public(row)


@router.get("/report-schedules", operation_id="listReportSchedules", dependencies=[scope("read")])
def list_schedules(session: SessionDep, who: CallerDep, limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                   offset: Annotated[DbInt, Query(ge=0)] = 0,
                   outbound_refused: Annotated[bool | None, Query(
                       description="true: only those whose webhook_url the outbound policy refuses; "
                                   "false: the others")] = None) -> dict[str, Any]:
    cond = [of_visible_assets(who, ReportSchedule.asset_id)]
    if outbound_refused is not None:
        cond.append(ReportSchedule.outbound_refused.is_not(None) if outbound_refused
                    else ReportSchedule.outbound_refused.is_(None))
    count = session.scalar(select(func.count(ReportSchedule.id)).where(*cond)) or 0
    rows = session.scalars(select(ReportSchedule).where(*cond).order_by(ReportSchedule.id)
                           .limit(limit).offset(offset)).all()
    return {"data": [SchedulePublic.model_validate(_schedule_public(r)).model_dump(mode="json") for r in rows],
            "count": int(count)}


@router.get("/report-schedules/{schedule_id}", response_model=SchedulePublic, operation_id="getReportSchedule",
            dependencies=[scope("read")])
def get_schedule(schedule_id: DbInt, session: SessionDep) -> Any:
    return _schedule_public(get_or_404(session, ReportSchedule, schedule_id))


@router.patch("/report-schedules/{schedule_id}", response_model=SchedulePublic, operation_id="updateReportSchedule",
              dependencies=[scope("write")])
def update_schedule(schedule_id: DbInt, body: ScheduleUpdate, session: SessionDep, policy: OutboundDep) -> Any:
    """Switch a schedule on or off, change its webhook (checked by the outbound policy, 422) or its secret."""
    row = get_or_404(session, ReportSchedule, schedule_id)
    changes = body.model_dump(exclude_unset=True)
    if "webhook_url" in changes:
        if changes["webhook_url"] is not None:
            policy.admit(changes["webhook_url"], field="webhook_url")
        row.outbound_refused = None  # a new target, which the policy admits now
    for k, v in changes.items():
        setattr(row, k, v)
    session.commit()
    return _schedule_public(row)


@router.delete("/report-schedules/{schedule_id}", status_code=204, operation_id="deleteReportSchedule",
               dependencies=[scope("admin")])
def delete_schedule(schedule_id: DbInt, session: SessionDep) -> Response:
    """Delete a schedule (its reports stay); its webhooks still waiting are given up."""
    session.delete(get_or_404(session, ReportSchedule, schedule_id))
    abandon_waiting(session, f"report schedule {schedule_id} was deleted", schedule_id=schedule_id)
    session.commit()
    return Response(status_code=204)


def _period(session: Any, asset_id: int | None, body: ReportBody | None) -> tuple[datetime, datetime]:
    start = None if body is None or body.from_ is None else check_time("from", body.from_)
    end = None if body is None or body.to is None else check_time("to", body.to)
    if asset_id is not None and (start is None or end is None):
        d_start, d_end = default_period(session, asset_id)
        start, end = start or d_start, end or d_end
    now = datetime.now(timezone.utc)
    end = end or now
    start = start or end.replace(hour=0, minute=0, second=0, microsecond=0)
    if start >= end:
        raise ServiceError(f"from={start.isoformat()} must be before to={end.isoformat()}")
    return start, end


@router.post("/assets/{asset_id}/reports", status_code=201, operation_id="createAssetReport",
             dependencies=[scope("write")])
def create_asset_report(asset_id: DbInt, session: SessionDep, body: ReportBody | None = None) -> dict[str, Any]:
    """Build the asset's health report now (default period: its first record to now)."""
    get_or_404(session, Asset, asset_id)
    start, end = _period(session, asset_id, body)
    report = build_report(session, asset_id, start, end)
    session.commit()
    return _report_public(report)


@router.post("/fleet/reports", status_code=201, operation_id="createFleetReport", dependencies=[scope("write")])
def create_fleet_report(session: SessionDep, who: CallerDep, body: ReportBody | None = None) -> dict[str, Any]:
    who.require_tree("write", "a report of the whole fleet")
    start, end = _period(session, None, body)
    report = build_report(session, None, start, end)
    session.commit()
    return _report_public(report)


@router.get("/reports", operation_id="listReports", dependencies=[scope("read")])
def list_reports(session: SessionDep, who: CallerDep, asset_id: DbInt | None = None, schedule_id: DbInt | None = None,
                 limit: Annotated[int, Query(ge=1, le=1000)] = 50, offset: Annotated[DbInt, Query(ge=0)] = 0) -> dict[str, Any]:
    cond = [of_visible_assets(who, Report.asset_id)]
    if asset_id is not None:
        cond.append(Report.asset_id == asset_id)
    if schedule_id is not None:
        cond.append(Report.schedule_id == schedule_id)
    count = session.scalar(select(func.count(Report.id)).where(*cond)) or 0
    rows = session.scalars(select(Report).where(*cond).order_by(Report.id.desc()).limit(limit).offset(offset)).all()
    return {"data": [_report_public(r) for r in rows], "count": int(count)}


@router.get("/reports/{report_id}", operation_id="getReport", dependencies=[scope("read")],
            responses={200: {"content": {"application/json": {}, "text/html": {}, "application/pdf": {}}},
                       406: {"description": "None of the accepted media types is available"}})
def get_report(report_id: DbInt, request: Request, session: SessionDep) -> Response:
    report = get_or_404(session, Report, report_id)
    offered = ["application/json", "text/html"] + (["application/pdf"] if report.has_pdf else [])
    chosen = negotiate(request.headers.get("accept", ""), offered)
    if chosen is None:
        raise NotAcceptable(f"the report is available as {', '.join(offered)}")
    if chosen == "text/html":
        return stored_document(report.html)
    if chosen == "application/pdf":
        return Response(report.pdf, media_type="application/pdf",
                        headers={"Content-Disposition": f'inline; filename="report-{report.id}.pdf"'})
    return JSONResponse(_report_public(report) | {"summary": report.summary})
