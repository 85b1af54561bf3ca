"""The audit trail on the API (admin scope): every state-changing request of a user or a key, by
id with the cursor paging of ``GET /api/v1/events``, filtered by actor, action, object and time; as
CSV at ``GET /api/v1/audit.csv``."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, Field

from db.models import AuditEntry
from service.api.deps import CallerDep, SessionDep, scope
from service.audit import store
from service.fleet.export import csv_response
from service.params import DbInt

router = APIRouter(prefix="/api/v1", tags=["audit"], dependencies=[scope("admin")])



class ActorPublic(BaseModel):
    kind: Literal["user", "key"]
    name: str


class ObjectPublic(BaseModel):
    type: str
    id: str | None


class AuditPublic(BaseModel):
    id: int
    at: datetime
    actor: ActorPublic
    action: str
    object: ObjectPublic
    asset_id: int | None
    path: str | None = Field(description="where the object sat in the site/area/machine tree; null: the whole tree's")
    before: dict[str, Any] | None
    after: dict[str, Any] | None
    changes: list[dict[str, Any]]
    client: str | None
    request: str


class AuditPagePublic(BaseModel):
    data: list[AuditPublic]
    next_cursor: str | None
    has_more: bool


def _filter(actor: str | None, actor_kind: str | None, action: str | None, object_type: str | None,
            object_id: str | None, asset_id: int | None, from_: str | None, to: str | None,
            path: str | None) -> store.AuditFilter:
    return store.AuditFilter(actor, actor_kind, action, object_type, object_id, asset_id, from_, to, path)


Cursor = Annotated[str | None, Query(pattern=r"^[0-9]{0,10}$", description=(
    "the next_cursor of a page: an audit row id, 0 to 2^31-1"))]
Text = Annotated[str | None, Query(max_length=200)]
From = Annotated[str | None, Query(alias="from", max_length=64, description="ISO 8601, from this time on")]
To = Annotated[str | None, Query(max_length=64, description="ISO 8601, up to this time")]
Kind = Annotated[Literal["user", "key"] | None, Query()]
Subtree = Annotated[str | None, Query(max_length=500, description="a subtree: 'site/' matches site and below")]


@router.get("/audit", response_model=AuditPagePublic, operation_id="listAudit")
def list_audit(session: SessionDep, who: CallerDep, cursor: Cursor = None, limit: Annotated[DbInt, Query(ge=1, le=1000)] = 100,
               order: Literal["asc", "desc"] = "asc", actor: Text = None, actor_kind: Kind = None, action: Text = None,
               object_type: Text = None, object_id: Text = None, asset_id: DbInt | None = None, from_: From = None,
               to: To = None, path: Subtree = None) -> Any:
    """Who changed what, when and from where: one row per state-changing request, with the fields
    of its object before and after. ``asc`` after ``cursor``, ``desc`` before it; pass
    ``next_cursor`` back for the next page."""
    which = _filter(actor, actor_kind, action, object_type, object_id, asset_id, from_, to, path)
    return store.page(session, which, cursor=cursor, limit=limit, order=order,
                      within=who.within(AuditEntry.path, "admin"))


@router.get("/audit.csv", operation_id="exportAudit", response_class=Response,
            responses={200: {"content": {"text/csv": {}}}})
def export_audit(session: SessionDep, who: CallerDep, cursor: Cursor = None,
                 limit: Annotated[DbInt, Query(ge=1, le=store.MAX_CSV_ROWS)] = store.MAX_CSV_ROWS,
                 order: Literal["asc", "desc"] = "asc", actor: Text = None, actor_kind: Kind = None,
                 action: Text = None, object_type: Text = None, object_id: Text = None,
                 asset_id: DbInt | None = None, from_: From = None, to: To = None, path: Subtree = None) -> Response:
    """The rows of ``GET /api/v1/audit`` (same filters and paging) as CSV; ``before`` and ``after``
    as JSON text. ``X-Next-Cursor`` and ``X-Has-More`` continue it."""
    which = _filter(actor, actor_kind, action, object_type, object_id, asset_id, from_, to, path)
    body = store.page(session, which, cursor=cursor, limit=limit, order=order,
                      within=who.within(AuditEntry.path, "admin"))
    response = csv_response(store.as_csv(body["data"]), "audit.csv")
    response.headers["X-Next-Cursor"] = body["next_cursor"] or ""
    response.headers["X-Has-More"] = "true" if body["has_more"] else "false"
    return response
