"""Reading the audit trail: filtered pages with the cursor paging of the alarm events, its CSV, and
its retention (``GEARWATCH_AUDIT_RETENTION_DAYS``, applied by housekeeping)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import delete, select
from sqlalchemy.orm import Session, sessionmaker

from db.models import AuditEntry

from service.errors import InvalidInput
from service.fleet.export import csv_text
from service.fleet.hierarchy import check_path, in_subtree
from service.params import DB_INT_MAX, parse_time

#: one page of the CSV export at most (page on with ``cursor``, as the JSON)
MAX_CSV_ROWS = 10_000
CSV_COLUMNS = ("id", "at", "actor_kind", "actor_name", "action", "object_type", "object_id", "asset_id", "path", "client",
               "request", "before", "after")


@dataclass(frozen=True, slots=True)
class AuditFilter:
    """Which rows: by actor (name, kind), action, object (type, id), asset, subtree of the
    site/area/machine tree (``path``: "site/" is the site and below) and time range (ISO 8601)."""

    actor: str | None = None
    actor_kind: str | None = None
    action: str | None = None
    object_type: str | None = None
    object_id: str | None = None
    asset_id: int | None = None
    from_: str | None = None
    to: str | None = None
    path: str | None = None

    def where(self) -> list[Any]:
        cond = []
        for column, value in ((AuditEntry.actor_name, self.actor), (AuditEntry.actor_kind, self.actor_kind),
                              (AuditEntry.action, self.action), (AuditEntry.object_type, self.object_type),
                              (AuditEntry.object_id, self.object_id), (AuditEntry.asset_id, self.asset_id)):
            if value is not None:
                cond.append(column == value)
        if self.path is not None:
            cond.append(in_subtree(AuditEntry.path, check_path(self.path)))
        start, end = parse_time("from", self.from_), parse_time("to", self.to)
        if start is not None and end is not None and end < start:
            raise InvalidInput(f"to={self.to!r} is before from={self.from_!r}")
        if start is not None:
            cond.append(AuditEntry.at >= start)
        if end is not None:
            cond.append(AuditEntry.at <= end)
        return cond


def public(e: AuditEntry) -> dict[str, Any]:
    return {"id": e.id, "at": e.at.isoformat(), "actor": {"kind": e.actor_kind, "name": e.actor_name},
            "action": e.action, "object": {"type": e.object_type, "id": e.object_id}, "asset_id": e.asset_id, "path": e.path,
            "before": e.before, "after": e.after, "changes": e.changes, "client": e.client, "request": e.request}


def _after(cursor: str | None) -> int | None:
    if cursor in (None, ""):
        return None
    if not (cursor.isascii() and cursor.isdigit() and int(cursor) <= DB_INT_MAX):
        raise InvalidInput(f"cursor={cursor!r} is not a cursor of this API (give the next_cursor of a page, "
                           f"an audit row id from 0 to {DB_INT_MAX})")
    return int(cursor)


def page(s: Session, which: AuditFilter, *, cursor: str | None = None, limit: int = 100,
         order: str = "asc", within: Any = None) -> dict[str, Any]:
    """Rows by id (``asc``: after ``cursor``, oldest first; ``desc``: before it, newest first), as
    ``GET /api/v1/events``: ``next_cursor`` continues where this page ends (the same cursor again
    when it was empty). ``within``: SQL on ``AuditEntry.path``, the subtrees the reader administers
    (a row of the whole tree, path null, only for an admin of the whole tree)."""
    after = _after(cursor)
    q = select(AuditEntry).where(*which.where())
    if within is not None:
        q = q.where(within)
    if after is not None:
        q = q.where(AuditEntry.id > after if order == "asc" else AuditEntry.id < after)
    q = q.order_by(AuditEntry.id.asc() if order == "asc" else AuditEntry.id.desc()).limit(limit + 1)
    rows = list(s.scalars(q))
    data = [public(e) for e in rows[:limit]]
    return {"data": data, "next_cursor": str(data[-1]["id"]) if data else cursor, "has_more": len(rows) > limit}


def as_csv(rows: list[dict[str, Any]]) -> str:
    """Rows of :func:`page` as CSV (``before`` and ``after`` as JSON text)."""
    def cells(r: dict[str, Any]) -> list[Any]:
        flat = r | {"actor_kind": r["actor"]["kind"], "actor_name": r["actor"]["name"],
                    "object_type": r["object"]["type"], "object_id": r["object"]["id"],
                    "before": None if r["before"] is None else json.dumps(r["before"], sort_keys=True),
                    "after": None if r["after"] is None else json.dumps(r["after"], sort_keys=True)}
        return [flat[c] for c in CSV_COLUMNS]

    return csv_text(CSV_COLUMNS, (cells(r) for r in rows))


def expire(sessions: sessionmaker[Session], retention_days: float | None, now: datetime) -> int:
    """Delete the rows older than ``retention_days`` (None: kept forever); how many."""
    if retention_days is None:
        return 0
    with sessions() as s:
        n = s.execute(delete(AuditEntry).where(AuditEntry.at < now - timedelta(days=retention_days))).rowcount
        s.commit()
    return n or 0
