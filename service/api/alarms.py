"""Alarm rules (admin scope to change, read to list), alarms with acknowledgement and shelving
(write scope), and the event log with cursor paging."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, ConfigDict, Field

from db.models import Asset

from service.alarms import rules, store as alarm_store
from service.api.deps import CallerDep, SessionDep, scope
from service.fleet.hierarchy import check_path
from service.access.principal import Principal
from service.params import DbInt
from service.storage import get_or_404

router = APIRouter(prefix="/api/v1", tags=["alarms"])

PATH_QUERY = Query(description="a subtree: 'site/' matches site and below", max_length=500)
#: a level, a deadband: in the metric's unit; every metric's physical values lie within +-10^9
#: (hours to the limit, data age in hours, um, mm/s, p-values, indicators)
MetricValue = Annotated[float, Field(ge=-1e9, le=1e9)]
Threshold = Literal["threshold:mild", "threshold:moderate", "threshold:severe"]
LevelField = MetricValue | Threshold | None
LEVEL_HELP = ("a number from -10^9 to 10^9, or 'threshold:mild', 'threshold:moderate', 'threshold:severe' "
              "(the asset's own thresholds)")
RULE_NAME = r"^[\w.-]{1,100}$"
Metric = Literal[rules.METRICS]  # type: ignore[valid-type]
SpeedRange = list[Annotated[float, Field(ge=0, le=1e5)]]
TorqueRange = list[Annotated[float, Field(ge=0, le=1e7)]]


class RuleCreate(BaseModel):
    """A rule; the fields are checked by ``service.alarms.rules.check_rule`` (422 naming the field)."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(pattern=RULE_NAME, description="1-100 letters, digits, '-', '_' or '.'")
    path: str = Field(default="", max_length=500, description="the prefix it applies to; '' is the root")
    metric: Metric
    comparison: Literal[">", "<"] = Field(default=">", description="'>': alarm above the levels, '<': below")
    alert: LevelField = Field(default=None, description=LEVEL_HELP)
    danger: LevelField = Field(default=None, description=LEVEL_HELP)
    deadband: float = Field(default=0.0, ge=0, le=1e9, description=(
        "clears once the value is back past the level by this much, 0 to 10^9"))
    delay_records: int = Field(default=0, ge=0, le=rules.MAX_DELAY_RECORDS, description=(
        "consecutive records beyond a level waited out before it raises, 0 to 10,000"))
    delay_hours: float = Field(default=0.0, ge=0, le=1e6, description="hours beyond a level before it raises, 0 to 10^6")
    speed_rpm_range: SpeedRange | None = Field(default=None, min_length=2, max_length=2, description=(
        "[lo, hi], 0 to 100,000 rpm"))
    torque_nm_range: TorqueRange | None = Field(default=None, min_length=2, max_length=2, description=(
        "[lo, hi], 0 to 10^7 N m"))
    basis: Literal["value", "bound"] = Field(default="value", description=(
        "'bound': the 95 % interval end farthest from the alarm side"))
    enabled: bool = True


class RuleUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # left out: unchanged; null is refused (422) but where it means "none" (a level, a band)
    name: str = Field(default=None, pattern=RULE_NAME)
    path: str = Field(default=None, max_length=500)
    metric: Metric = None
    comparison: Literal[">", "<"] = None
    alert: LevelField = None
    danger: LevelField = None
    deadband: float = Field(default=None, ge=0, le=1e9)
    delay_records: int = Field(default=None, ge=0, le=rules.MAX_DELAY_RECORDS)
    delay_hours: float = Field(default=None, ge=0, le=1e6)
    speed_rpm_range: SpeedRange | None = Field(default=None, min_length=2, max_length=2)
    torque_nm_range: TorqueRange | None = Field(default=None, min_length=2, max_length=2)
    basis: Literal["value", "bound"] = None
    enabled: bool = None


class RulePublic(BaseModel):
    id: int | None
    implicit: bool
    name: str
    path: str
    metric: str
    comparison: str
    alert: LevelField
    danger: LevelField
    deadband: float
    delay_records: int
    delay_hours: float
    speed_rpm_range: list[float] | None
    torque_nm_range: list[float] | None
    basis: str
    enabled: bool
    #: records received before this time are not judged by the rule (an implicit rule an upgrade added)
    judges_from: str | None = None
    levels: dict[str, float | None] | None = None


class RulesPublic(BaseModel):
    data: list[RulePublic]
    count: int


class AlarmPublic(BaseModel):
    id: int
    asset_id: int
    asset: str
    path: str
    rule: str
    rule_path: str
    metric: str
    level: str
    state: str
    value: float | None
    raised_at: datetime
    raised_record_id: int | None
    acknowledged_by: str | None
    acknowledged_at: datetime | None
    comment: str | None
    shelved_until: datetime | None
    cleared_at: datetime | None


class AlarmsPublic(BaseModel):
    data: list[AlarmPublic]
    count: int


class AckBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    comment: str | None = Field(default=None, max_length=2000)


class ShelveBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    until: datetime = Field(description="ISO 8601; at most 30 days ahead")
    comment: str | None = Field(default=None, max_length=2000)


class EventPublic(BaseModel):
    id: int
    alarm_id: int
    asset_id: int
    rule: str | None
    kind: str
    at: datetime
    by: str | None
    cause: str | None
    level: str | None
    value: float | None
    record_id: int | None
    comment: str | None
    metric: str | None = Field(None, description="the alarm's metric (None for an alarm of no metric)")
    unit: str | None = Field(None, description="the metric's unit, as the value is in (None: dimensionless)")
    audit_id: int | None = Field(default=None, description="the audit row of the request that made a user's event "
                                 "(GET /api/v1/audit); null for the system's")


class EventsPublic(BaseModel):
    data: list[EventPublic]
    next_cursor: str | None
    has_more: bool


@router.get("/alarm-rules", response_model=RulesPublic, operation_id="listAlarmRules", dependencies=[scope("read")])
def list_rules(session: SessionDep, who: CallerDep, path: Annotated[str | None, PATH_QUERY] = None) -> Any:
    """The explicit rules (of the ``path`` subtree) and the root's implicit defaults (``id`` null):
    those that apply to the caller's assets (above or within its paths)."""
    data = [r for r in alarm_store.list_rules(session, path) if who.sees_rule(r["path"])]
    return {"data": data, "count": len(data)}


@router.post("/alarm-rules", status_code=201, response_model=RulePublic, operation_id="createAlarmRule",
             dependencies=[scope("admin")])
def create_rule(body: RuleCreate, session: SessionDep, who: CallerDep) -> Any:
    """Create a rule; the assets below its path are evaluated against it at once."""
    who.require_at(check_path(body.path), "admin", "an alarm rule")
    return alarm_store.create_rule(session, body.model_dump())


@router.get("/alarm-rules/{rule_id}", response_model=RulePublic, operation_id="getAlarmRule",
            dependencies=[scope("read")])
def get_rule(rule_id: DbInt, session: SessionDep) -> Any:
    return alarm_store.get_rule(session, rule_id)


@router.patch("/alarm-rules/{rule_id}", response_model=RulePublic, operation_id="updateAlarmRule",
              dependencies=[scope("admin")])
def update_rule(rule_id: DbInt, body: RuleUpdate, session: SessionDep, who: CallerDep) -> Any:
    if body.path is not None:
        who.require_at(check_path(body.path), "admin", "an alarm rule")
    return alarm_store.update_rule(session, rule_id, body.model_dump(exclude_unset=True))


@router.delete("/alarm-rules/{rule_id}", status_code=204, operation_id="deleteAlarmRule",
               dependencies=[scope("admin")])
def delete_rule(rule_id: DbInt, session: SessionDep) -> Response:
    alarm_store.delete_rule(session, rule_id)
    return Response(status_code=204)


@router.get("/assets/{asset_id}/alarm-rules", response_model=RulesPublic, operation_id="listAssetAlarmRules",
            dependencies=[scope("read")])
def asset_rules(asset_id: DbInt, session: SessionDep) -> Any:
    """The rules that apply to the asset (the deepest of each name), with their levels in numbers."""
    asset = get_or_404(session, Asset, asset_id)
    rules = alarm_store.rules_for(session, asset.path)
    data = [alarm_store.rule_public(r, asset.thresholds_um) for _, r in sorted(rules.items())]
    return {"data": data, "count": len(data)}


@router.get("/alarms", response_model=AlarmsPublic, operation_id="listAlarms", dependencies=[scope("read")])
def list_alarms(session: SessionDep, who: CallerDep,
                state: Literal["active", "acknowledged", "shelved", "cleared"] | None = None,
                path: Annotated[str | None, PATH_QUERY] = None, asset_id: DbInt | None = None,
                limit: Annotated[DbInt, Query(ge=1, le=1000)] = 100, offset: Annotated[DbInt, Query(ge=0)] = 0) -> Any:
    """Alarms, standing ones first (danger before alert), then newest first."""
    data, count = alarm_store.list_alarms(session, state=state, path=path, asset_id=asset_id, limit=limit,
                                          offset=offset, within=who.within(Asset.path))
    return {"data": data, "count": count}


@router.post("/alarms/{alarm_id}/ack", response_model=AlarmPublic, operation_id="acknowledgeAlarm",
             responses={404: {"description": "Unknown alarm"}, 409: {"description": "Cleared or acknowledged"}})
def acknowledge(alarm_id: DbInt, body: AckBody, session: SessionDep, who: Annotated[Principal, scope("write")]) -> Any:
    """Acknowledge an alarm with a comment; it stands until its value clears it."""
    return alarm_store.acknowledge(session, alarm_id, who.name, body.comment)


@router.post("/alarms/{alarm_id}/shelve", response_model=AlarmPublic, operation_id="shelveAlarm",
             responses={404: {"description": "Unknown alarm"}, 409: {"description": "Cleared"}})
def shelve(alarm_id: DbInt, body: ShelveBody, session: SessionDep, who: Annotated[Principal, scope("write")]) -> Any:
    """Shelve an alarm until a time: it leaves the standing alarms until then (it still clears)."""
    return alarm_store.shelve(session, alarm_id, who.name, body.until, body.comment)


@router.get("/events", response_model=EventsPublic, operation_id="listEvents", dependencies=[scope("read")])
def list_events(session: SessionDep, who: CallerDep, cursor: Annotated[str | None, Query(pattern=r"^[0-9]{0,10}$", description=(
                    "the next_cursor of a page: an event id, 0 to 2^31-1"))] = None, limit: Annotated[DbInt, Query(ge=1, le=1000)] = 100,
                order: Literal["asc", "desc"] = "asc", asset_id: DbInt | None = None, alarm_id: DbInt | None = None,
                kind: Literal["raised", "escalated", "acknowledged", "shelved", "cleared"] | None = None,
                path: Annotated[str | None, PATH_QUERY] = None) -> Any:
    """The alarm events (the alarms' history; a person's event names its audit row) by id: ``asc`` after ``cursor``, ``desc`` before it; pass
    ``next_cursor`` back for the next page."""
    return alarm_store.list_events(session, cursor=cursor, limit=limit, order=order, asset_id=asset_id,
                                   alarm_id=alarm_id, kind=kind, path=path, within=who.within(Asset.path))
