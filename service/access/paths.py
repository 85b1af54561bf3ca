"""Authorisation by path, in one place for every route: the objects a route names in its URL are
found on the asset tree before the route runs.

Each path parameter that names an object (``asset_id``, ``record_id``, ``alarm_id`` ...) is looked up
to the path of the asset it belongs to (:data:`OBJECTS`); an object of the whole tree (a fleet
report, a schedule of the fleet, a root alarm rule) is at "". The request's principal must hold a
role there, else the object is answered as not found (404: the URL of another site's asset
tells nothing); the paths reached are kept on the request, and the scope each route declares
(:func:`service.api.deps.scope`, :func:`service.web.signin.user`) is then checked on every one of
them (:func:`check_reached`), so a reader of plant-b who is a writer of plant-a cannot write to
plant-b through a write route. Lists filter their queries by :meth:`Principal.within`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from sqlalchemy import ColumnElement, or_, select
from sqlalchemy.orm import Session
from starlette.requests import Request

from db.models import Alarm, AlarmRule, Asset, Inspection, Record, Report, ReportSchedule, Subscription

from service.access.principal import Principal, rank
from service.params import DB_INT_MAX

REACHED = "gearwatch_reached_paths"


def _asset_path(s: Session, asset_id: int | None) -> str | None:
    if asset_id is None:  # an object of the whole fleet
        return ""
    return s.scalar(select(Asset.path).where(Asset.id == asset_id))


def _through(model: type, s: Session, object_id: int) -> str | None:
    """The path of the asset of ``model`` row ``object_id``; None when there is no such row."""
    found = s.execute(select(model.asset_id).where(model.id == object_id)).first()
    return None if found is None else _asset_path(s, found[0])


def _own_path(model: type, s: Session, object_id: int) -> str | None:
    return s.scalar(select(model.path).where(model.id == object_id))


#: path parameter -> (what it is, the path of the object's asset or None when it does not exist)
OBJECTS: Mapping[str, tuple[str, Callable[[Session, int], str | None]]] = {
    "asset_id": ("the asset", _asset_path),
    "record_id": ("the record", lambda s, i: _through(Record, s, i)),
    "report_id": ("the report", lambda s, i: _through(Report, s, i)),
    "alarm_id": ("the alarm", lambda s, i: _through(Alarm, s, i)),
    "inspection_id": ("the inspection", lambda s, i: _through(Inspection, s, i)),
    "schedule_id": ("the report schedule", lambda s, i: _through(ReportSchedule, s, i)),
    "rule_id": ("the alarm rule", lambda s, i: _own_path(AlarmRule, s, i)),
    "subscription_id": ("the subscription", lambda s, i: _own_path(Subscription, s, i)),
}


def named_objects(path_params: Mapping[str, str]) -> dict[str, int]:
    """The object ids of a request's path parameters (a malformed one is left to the route's 422)."""
    out = {}
    for name, value in path_params.items():
        if name in OBJECTS and str(value).isascii() and str(value).isdigit() and int(value) <= DB_INT_MAX:
            out[name] = int(value)
    return out


#: objects that judge the assets below them (alarm rules): a reader of any asset below sees them,
#: as the rules' list shows them; changing one still needs the role on its own path
JUDGES_BELOW = frozenset({"rule_id"})


def reach(request: Request, who: Principal, s: Session, objects: Mapping[str, int]) -> None:
    """Find the paths of ``objects`` and keep them on the request: :class:`NotFound` for one
    outside ``who``'s grants (an object that does not exist is left to the route's own 404)."""
    reached = []
    for name, object_id in objects.items():
        what, path_of = OBJECTS[name]
        path = path_of(s, object_id)
        if path is None:
            continue
        above = name in JUDGES_BELOW
        if not (above and who.sees_rule(path)):
            who.require_on(path, "read", what)
        reached.append((path, above))
    request.scope.setdefault("state", {})[REACHED] = tuple(reached)


def check_reached(request: Request, who: Principal, needed: str) -> None:
    """The scope a route needs, on every path its URL reached (:func:`reach`)."""
    for path, above in request.scope.get("state", {}).get(REACHED, ()):
        if above and who.sees_rule(path):
            if needed != "read":  # seen from below, changed only by a holder of the role on it
                who.require_at(path, needed, "a change of the alarm rule")
        else:
            who.require_on(path, needed)


def of_visible_assets(who: Principal, asset_id: Any, needed: str = "read") -> ColumnElement[bool]:
    """SQL for rows that belong to an asset (``asset_id``, a column): those of the assets ``who``
    holds ``needed`` on; a row of the whole fleet (``asset_id`` NULL) needs ``needed`` on ""."""
    mine = asset_id.in_(select(Asset.id).where(who.within(Asset.path, needed)))
    role = who.role_on("")
    if role is not None and rank(role) >= rank(needed):
        return or_(asset_id.is_(None), mine)
    return mine
