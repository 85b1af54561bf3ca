"""Dashboard queries: metric trends, fleet health, wear rate with the projection to the limit."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request

from db.models import Asset

from service.alarms import store as alarm_store
from service.fleet import export
from service.fleet import trends as dashboard
from service.fleet.hierarchy import by_severity
from service.storage import get_or_404
from service.api.deps import CallerDep, SessionDep, scope
from service.params import DbInt, parse_time

router = APIRouter(prefix="/api/v1", tags=["dashboard"])
#: what a route that also answers ``Accept: text/csv`` documents
CSV_TOO: dict[int | str, dict[str, Any]] = {200: {"content": {"application/json": {}, export.CSV_MEDIA_TYPE: {}}}}


@router.get("/assets/{asset_id}/trend", operation_id="getTrend", dependencies=[scope("read")], responses=CSV_TOO)
def get_trend(asset_id: DbInt, session: SessionDep, request: Request, metric: str = "wear_depth_um",
              from_: Annotated[str | None, Query(alias="from")] = None, to: str | None = None,
              bucket: Annotated[str | None, Query(pattern="^(hour|day|week)$")] = None,
              agg: Annotated[str, Query(pattern="^(mean|min|max)$")] = "mean") -> Any:
    """Trend of ``metric`` (``wear_depth_um``, an indicator of ``analyze``, ``h1``..``h4``) from
    ``from`` (default: the first record) to ``to`` (default: now); without ``bucket``, every record.
    ``Accept: text/csv``: the points as ``t,value,lo,hi`` (and ``n`` per bucket)."""
    trend = dashboard.trend(session, asset_id, metric, parse_time("from", from_), parse_time("to", to), bucket, agg)
    if export.wants_csv(request.headers.get("accept", "")):
        return export.csv_response(export.trend_csv(trend), f"asset-{asset_id}-{metric}.csv")
    return trend


@router.get("/assets/{asset_id}/metrics", operation_id="listMetrics", dependencies=[scope("read")])
def list_metrics(asset_id: DbInt, session: SessionDep) -> dict[str, Any]:
    get_or_404(session, Asset, asset_id)
    names = dashboard.known_metrics(session, asset_id)
    return {"data": names, "count": len(names)}


@router.get("/assets/{asset_id}/wear-rate", operation_id="getWearRate", dependencies=[scope("read")])
def get_wear_rate(asset_id: DbInt, session: SessionDep, limit_um: Annotated[float | None, Query(
        gt=0, le=1000, description="The wear limit, over 0 to 1000 um (default the asset's)")] = None) -> dict[str, Any]:
    """Wear rate and projected operating hours to the wear limit (the asset's, or ``limit_um``)."""
    return dashboard.wear_rate(session, asset_id, limit_um)


@router.get("/fleet/health", operation_id="getFleetHealth", dependencies=[scope("read")], responses=CSV_TOO)
def get_fleet_health(session: SessionDep, request: Request, who: CallerDep, path: Annotated[str | None, Query(
        description="a subtree: 'site/' matches site and below")] = None) -> Any:
    """Every asset (of the ``path`` subtree), worst first (the worse of its standing alarm and its
    latest informative estimate), each with its ``alarm_level`` (the highest standing alarm) and
    ``stale`` flag (older than its ``data_age_h`` rule); the wear of its latest record with a depth
    (``estimate``), and ``latest_flag`` when its latest record has none.
    ``Accept: text/csv``: the assets as a table (``wear_ci95_um`` as ``wear_lo_um,wear_hi_um``)."""
    fleet = dashboard.fleet_health(session, path, within=who.within(Asset.path))
    alarm_store.annotate(session, fleet["assets"])
    by_severity(fleet["assets"])
    if export.wants_csv(request.headers.get("accept", "")):
        return export.csv_response(export.fleet_csv(fleet["assets"]), "fleet-health.csv")
    return fleet
