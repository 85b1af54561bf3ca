"""The dashboard's alarm parts: what the fleet and asset pages show of alarms (standing alarms first,
the tree with the worst status rolled up, the event history, the stale flag) and the acknowledge
and shelve forms (POST, write scope; each form carries the CSRF token of the page)."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Form, Request
from fastapi.responses import RedirectResponse, Response
from sqlalchemy.orm import Session

from service.alarms import store as alarm_store
from service.errors import ServiceError
from service.params import DbInt
from service.fleet.hierarchy import by_severity, prefixes, table_rows, tree
from service.web.signin import user

router = APIRouter(include_in_schema=False)
#: Shelving choices of the form, hours (the API takes any time up to 30 days ahead).
SHELVE_HOURS = (1, 8, 24, 72, 168)
#: Alarms a page lists (the standing ones first); the count says how many there are.
ALARMS_SHOWN = 25
EVENTS_SHOWN = 50


def fleet_view(s: Session, assets: list[dict[str, Any]], path: str | None, within: Any = None) -> dict[str, Any]:
    """Annotate the fleet's assets with their alarm level and stale flag; the open alarms (standing
    ones first; ``within``: of the assets the caller sees) and the table rows of the tree, alarms
    first at every level."""
    alarm_store.annotate(s, assets)
    by_severity(assets)
    alarms, count = alarm_store.list_alarms(s, path=path, limit=ALARMS_SHOWN, open_only=True, within=within)
    alarm_store.current_values(s, alarms)
    return {"alarms": alarms, "alarm_count": count, "rows": table_rows(tree(assets)), "path": path or "",
            "crumbs": prefixes(path or "")[1:], "shelve_hours": SHELVE_HOURS}


def asset_view(s: Session, asset_id: int, path: str, last_record_at: datetime | None) -> dict[str, Any]:
    """The asset's open alarms first, its event history (newest first) and its stale flag."""
    alarms, _ = alarm_store.list_alarms(s, asset_id=asset_id, limit=ALARMS_SHOWN, open_only=True)
    alarm_store.current_values(s, alarms)
    item = {"id": asset_id, "path": path, "last_record_at": None if last_record_at is None else last_record_at.isoformat()}
    alarm_store.mark_stale(s, [item])  # the page shows no roll-up: no standing level needed
    events = alarm_store.list_events(s, asset_id=asset_id, order="desc", limit=EVENTS_SHOWN)["data"]
    return {"alarms": alarms, "events": events, "stale": item["stale"],
            "crumbs": prefixes(path)[1:], "shelve_hours": SHELVE_HOURS}


def _back(next_url: str, fallback: str) -> str:
    return next_url if next_url.startswith("/") and not next_url.startswith("//") else fallback


def _act(request: Request, alarm_id: int, next_url: str, action: Any) -> Response:
    target = _back(next_url, "/")
    sep = "&" if "?" in target else "?"
    try:
        name = user(request, "write")
        with request.app.state.sessions() as s:
            done = action(s, name)
    except ServiceError as exc:  # a key without write scope, a cleared alarm: said on the page
        return RedirectResponse(f"{target}{sep}error={quote(f'Alarm {alarm_id}: {exc}')}#alarms", status_code=303)
    return RedirectResponse(f"{target}{sep}message={quote(f'Alarm {alarm_id} {done}')}#alarms", status_code=303)


@router.post("/alarms/{alarm_id}/ack", name="acknowledgeAlarm")
def ack_form(request: Request, alarm_id: DbInt, comment: Annotated[str, Form(max_length=2000)] = "",
             next: Annotated[str, Form()] = "/") -> Response:
    def action(s: Session, name: str) -> str:
        alarm_store.acknowledge(s, alarm_id, name, comment or None)
        return "acknowledged"

    return _act(request, alarm_id, next, action)


@router.post("/alarms/{alarm_id}/shelve", name="shelveAlarm")
def shelve_form(request: Request, alarm_id: DbInt, hours: Annotated[int, Form(ge=1, le=720)],
                comment: Annotated[str, Form(max_length=2000)] = "", next: Annotated[str, Form()] = "/") -> Response:
    def action(s: Session, name: str) -> str:
        until = datetime.now(timezone.utc) + timedelta(hours=hours)
        alarm_store.shelve(s, alarm_id, name, until, comment or None)
        return f"shelved until {until:%Y-%m-%d %H:%M} UTC"

    return _act(request, alarm_id, next, action)
