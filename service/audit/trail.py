"""Every state-changing request of a user or a key leaves one audit row, written in the transaction
of the change, so that no route can change the plant's records without saying who did it.

:class:`AuditTrail` (ASGI middleware) opens a :class:`Recording` for each request of a
state-changing method and makes it the current one of the request's context: a context variable,
which holds one request's recording and which Starlette copies into the threads that run the
request's sync routes and dependencies (threads a request starts for background work, such as a
twin-curve build, are the system's: their writes are not the request's). :func:`install` listens to
the app's sessionmaker: after each flush of a session inside a request, the rows the flush inserted,
updated and deleted (the ORM's attribute history: the values before and after) are merged into the
request's changes and the request's audit row is written by the flush's own connection, so in the
same transaction. A later flush of the request (a second commit, another session) rewrites that
row; a rollback takes its changes back. The ORM's bulk UPDATE and DELETE statements
(``session.execute(update(...))``) are read the same way, their rows selected before and after.

What a row says:

- ``actor``: the principal the request was admitted as (:func:`actor_of`); a change without one
  (no route writes before its caller is known) is not recorded, and logged.
- ``action``: the route's ``operation_id`` (API routes; the dashboard's form routes are named after
  the API operation they mirror).
- ``object``: the row the route is about: :func:`about` where a route declares it, else the object
  its most specific path parameter names when that one changed, else the first object it created,
  else the object of that path parameter even unchanged (a twin rebuild changes only derived rows).
- ``before``/``after``: that object's changed fields (all of them for a creation or a deletion);
  ``changes``: every other row, field by field, but derived rows (analyses, roll-ups, caches,
  claims: recomputed from the others), which are counted by table and operation only.

Secrets (hashes of keys and sessions, webhook secrets) are never copied into the trail.
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import date, datetime
from typing import Any

from fastapi import Depends, Request
from sqlalchemy import event, insert, inspect, select, tuple_, update
from sqlalchemy.orm import Mapper, ORMExecuteState, Session, SessionTransaction, sessionmaker
from sqlalchemy.orm.attributes import set_committed_value
from starlette.types import ASGIApp, Receive, Scope, Send

from db.models import AlarmEvent, Asset, AuditEntry, InspectionChange, utcnow

from service.access.gate import PRINCIPAL

log = logging.getLogger("gearwatch.audit")

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

#: rows recomputed from the others (or a process's bookkeeping): counted, not listed field by field
DERIVED = frozenset({"analyses", "twin_curves", "curve_builds", "metric_rollups", "metric_rollups_daily",
                     "asset_latest", "outbox", "upload_claims", "curve_claims",
                     "implicit_rule_starts", "alarm_states", "prognosis_summaries", "audit_log"})
#: the histories kept beside their objects: they point to the audit row of the request that wrote them
HISTORIES = {AlarmEvent.__tablename__: AlarmEvent, InspectionChange.__tablename__: InspectionChange}
#: never copied into the trail
SECRET_COLUMNS = re.compile(r"hash|secret|token|password", re.I)
#: a path parameter's type, where its name does not say it
PARAM_TYPES = {"rule": "alarm_rule", "schedule": "report_schedule", "key": "api_key", "keys": "api_key",
               "agents": "agent"}

_current: contextvars.ContextVar[Recording | None] = contextvars.ContextVar("gearwatch_audit", default=None)


@dataclass(frozen=True, slots=True)
class Actor:
    """Who made a change: ``kind`` "user" or "key", and the user's or key's name."""

    kind: str
    name: str


def actor_of(state: dict[str, Any]) -> Actor | None:
    """The principal a request was admitted as: the API gate's (``/api/``), or the dashboard's
    (:func:`service.web.signin.user` keeps it in the request's state)."""
    who = state.get(PRINCIPAL) or state.get("principal")
    if who is None:
        return None
    return Actor(getattr(who, "kind", "key"), who.name)


def type_of(table: str) -> str:
    """An object's type: its table's name in the singular ("alarm_rules" -> "alarm_rule")."""
    return {"analyses": "analysis", "metric_rollups_daily": "metric_rollup_daily", "outbox": "outbox_message",
            "asset_latest": "asset_latest", "audit_log": "audit_entry"}.get(table, table.removesuffix("s"))


#: a value longer than this as JSON (a report's HTML, a large gear file) is named by its length: the
#: trail says that it changed; the object itself keeps it
MAX_VALUE_CHARS = 4000


def plain(value: Any) -> Any:
    """``value`` as JSON (times in ISO 8601, bytes by their length, long values by theirs)."""
    value = _plain(value)
    if isinstance(value, (str, dict, list)):
        size = len(value) if isinstance(value, str) else len(json.dumps(value))
        if size > MAX_VALUE_CHARS:
            return f"<{size} characters>"
    return value


def _plain(value: Any) -> Any:
    if isinstance(value, (datetime, date)):
        return value.isoformat()
    if isinstance(value, (bytes, bytearray, memoryview)):
        return f"<{len(value)} bytes>"
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


@dataclass(slots=True)
class Change:
    """One row's change in a request: ``op`` insert, update or delete; its fields before and after."""

    table: str
    ident: str
    op: str
    before: dict[str, Any] = field(default_factory=dict)
    after: dict[str, Any] = field(default_factory=dict)
    name: str | None = None
    asset_id: int | None = None

    @property
    def type(self) -> str:
        return type_of(self.table)

    def merged(self, later: Change) -> Change:
        """This change followed by ``later`` of the same row: the first value before, the last after."""
        op = self.op if self.op == "insert" or later.op != "delete" else "delete"
        if self.op == "insert" and later.op == "delete":
            op = "insert+delete"
        before = {**later.before, **self.before}
        after = {**self.after, **later.after}
        return Change(self.table, self.ident, op, before, after, later.name or self.name,
                      later.asset_id if later.asset_id is not None else self.asset_id)

    def public(self) -> dict[str, Any]:
        return {"type": self.type, "id": self.ident, "op": self.op, "before": self.before, "after": self.after}


@dataclass(slots=True)
class Recording:
    """What one request changed, and its audit row once written."""

    scope: Scope
    changes: dict[tuple[str, str], Change] = field(default_factory=dict)
    entry_id: int | None = None
    open: bool = True

    def add(self, change: Change) -> None:
        key = (change.table, change.ident)
        old = self.changes.get(key)
        self.changes[key] = change if old is None else old.merged(change)

    def path_objects(self) -> list[tuple[str, str]]:
        """(type, id) of the route's path parameters, the most specific (last in the path) first."""
        route = self.scope.get("route")
        params = self.scope.get("path_params") or {}
        if route is None or not params:
            return []
        segments = route.path.strip("/").split("/")
        out = []
        for i, seg in enumerate(segments):
            m = re.fullmatch(r"\{(\w+)(?::\w+)?\}", seg)
            if m is None or m.group(1) not in params:
                continue
            name = m.group(1)
            base = name.removesuffix("_id") if name.endswith("_id") else (segments[i - 1] if i else name)
            out.append((PARAM_TYPES.get(base, base.removesuffix("s")), str(params[name])))
        return out[::-1]

    def primary(self) -> tuple[str, str | None, Change | None]:
        """The object the request is about (module docstring): its type, id and change."""
        changes = [c for c in self.changes.values() if c.table not in DERIVED]
        declared = self.scope.get("state", {}).get(ABOUT)
        named = self.path_objects()
        if declared is not None:
            named = [n for n in named if n[0] == declared]
            for c in changes:
                if c.type == declared and (not named or named[0][1] in (c.ident, c.name)):
                    return c.type, c.ident, c
            return declared, named[0][1] if named else None, None
        for kind, ident in named[:1]:
            for c in changes:
                if c.type == kind and ident in (c.ident, c.name):
                    return c.type, c.ident, c
        for c in changes:
            if c.op.startswith("insert") and c.table not in HISTORIES:
                return c.type, c.ident, c
        if named:
            return named[0][0], named[0][1], None
        for c in changes:
            if c.table not in HISTORIES:
                return c.type, c.ident, c
        first = next(iter(self.changes.values()))
        return first.type, first.ident, None

    def row(self, actor: Actor, asset_path: Callable[[int], str | None]) -> dict[str, Any]:
        """The audit row's values; ``asset_path`` reads an asset's path (as the transaction sees it)."""
        kind, ident, main = self.primary()
        others = [c.public() for c in self.changes.values() if c is not main and c.table not in DERIVED]
        counts: dict[tuple[str, str], int] = {}
        for c in self.changes.values():
            if c.table in DERIVED:
                counts[(c.type, c.op)] = counts.get((c.type, c.op), 0) + 1
        others += [{"type": t, "op": op, "count": n} for (t, op), n in counts.items()]
        asset_id = None
        if kind == "asset" and ident is not None and ident.isdigit():
            asset_id = int(ident)
        elif main is not None:
            asset_id = main.asset_id
        if asset_id is None:
            asset_id = next((c.asset_id for c in self.changes.values() if c.asset_id is not None), None)
        path = None
        if main is not None and "path" in {**main.before, **main.after}:
            path = main.after.get("path", main.before.get("path"))  # an asset's, a rule's, a subscription's
        elif asset_id is not None:
            gone = self.changes.get(("assets", str(asset_id)))
            path = gone.before.get("path") if gone is not None and gone.op == "delete" else asset_path(asset_id)
        path = path or None  # "" (a key or a rule of the whole tree): the whole tree's, as null
        route = self.scope.get("route")
        action = getattr(route, "operation_id", None) or getattr(route, "name", None) or "unrouted"
        client = self.scope.get("client")
        return {"actor_kind": actor.kind, "actor_name": actor.name, "action": action, "object_type": kind,
                "object_id": ident, "asset_id": asset_id, "path": path,
                "before": None if main is None else main.before, "after": None if main is None else main.after,
                "changes": others, "client": client[0] if client else None,
                "request": f"{self.scope.get('method', '')} {self.scope.get('path', '')}"[:600]}


ABOUT = "gearwatch_audit_about"


def about(object_type: str) -> Any:
    """A route dependency declaring the type of the object the route is about, where the path does
    not say it (a baseline marked on a record)."""

    def dependency(request: Request) -> None:
        request.scope.setdefault("state", {})[ABOUT] = object_type

    return Depends(dependency)


def current() -> Recording | None:
    """The recording of the request this code runs for, while that request runs."""
    rec = _current.get()
    return rec if rec is not None and rec.open else None


@contextmanager
def recording(scope: Scope) -> Iterator[Recording]:
    """Record the changes made in this context (and the threads Starlette runs for it) as the
    request ``scope``'s."""
    rec = Recording(scope)
    token = _current.set(rec)
    try:
        yield rec
    finally:
        _current.reset(token)
        # a thread the request started and that inherited its context (Python 3.14 may) writes
        # as the system once the request has ended
        rec.open = False


class AuditTrail:
    """ASGI middleware: a :class:`Recording` for every request of a state-changing method."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in SAFE_METHODS:
            await self.app(scope, receive, send)
            return
        with recording(scope):
            await self.app(scope, receive, send)


# -- reading the changes ---------------------------------------------------------------------------
def _values(mapper: Mapper, values: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for attr in mapper.column_attrs:
        if attr.key in values and not SECRET_COLUMNS.search(attr.key):
            out[attr.key] = plain(values[attr.key])
    return out


def _ident(mapper: Mapper, values: dict[str, Any]) -> str:
    """The row's primary key as text (of a hash, its first 12 characters: enough to tell the rows apart)."""
    parts = []
    for c in mapper.primary_key:
        value = str(values.get(mapper.get_property_by_column(c).key))
        parts.append(value[:12] if SECRET_COLUMNS.search(c.name) else value)
    return "/".join(parts)


def _change_of(obj: Any, op: str) -> Change | None:
    state = inspect(obj)
    mapper = state.mapper
    table = mapper.local_table.name
    loaded = dict(state.dict)
    if table in DERIVED:  # counted only: no values read
        return Change(table, _ident(mapper, loaded), op)
    if op == "update":
        before, after = {}, {}
        for attr in mapper.column_attrs:
            hist = state.attrs[attr.key].history
            if not hist.added or SECRET_COLUMNS.search(attr.key):
                continue
            old = hist.deleted[0] if hist.deleted else None
            new = hist.added[0]
            if hist.deleted and old == new:
                continue
            before[attr.key], after[attr.key] = plain(old), plain(new)
        if not after:
            return None
    elif op == "insert":
        before, after = {}, _values(mapper, loaded)
    else:
        before, after = _values(mapper, loaded), {}
    return Change(table, _ident(mapper, loaded), op, before, after, _name(loaded), _asset(table, loaded))


def _name(values: dict[str, Any]) -> str | None:
    name = values.get("name")
    return name if isinstance(name, str) else None


def _asset(table: str, values: dict[str, Any]) -> int | None:
    if table == "assets":
        return values.get("id")
    asset_id = values.get("asset_id")
    return asset_id if isinstance(asset_id, int) else None


def _after_flush(session: Session, _context: Any) -> None:
    rec = current()
    if rec is None:
        return
    found = [_change_of(o, "insert") for o in session.new]
    found += [_change_of(o, "update") for o in session.dirty if session.is_modified(o, include_collections=False)]
    found += [_change_of(o, "delete") for o in session.deleted]
    news = [o for o in session.new if inspect(o).mapper.local_table.name in HISTORIES]
    _record(session, rec, [c for c in found if c is not None], news)


def _on_execute(state: ORMExecuteState) -> Any:
    """The rows of an ORM bulk UPDATE or DELETE, read before and after it runs."""
    rec = current()
    if rec is None or not (state.is_update or state.is_delete) or state.bind_mapper is None:
        return None
    mapper = state.bind_mapper
    table = mapper.local_table
    if table.name in DERIVED:
        return None
    where = state.statement.whereclause
    keys = {c.name: mapper.get_property_by_column(c).key for c in table.columns}
    query = select(table) if where is None else select(table).where(where)
    before = [{keys[k]: v for k, v in r._mapping.items()} for r in state.session.connection().execute(query)]
    result = state.invoke_statement()
    changes = []
    if state.is_delete:
        changes = [Change(table.name, _ident(mapper, b), "delete", _values(mapper, b), {}, _name(b),
                          _asset(table.name, b)) for b in before]
    elif before:
        pk = list(table.primary_key.columns)
        cond = [tuple(b[keys[c.name]] for c in pk) for b in before]
        rows = state.session.connection().execute(select(table).where(tuple_(*pk).in_(cond)))
        after = {_ident(mapper, a): a for a in ({keys[k]: v for k, v in r._mapping.items()} for r in rows)}
        for b in before:
            a = after.get(_ident(mapper, b), {})
            diff = [k for k in a if a[k] != b.get(k) and not SECRET_COLUMNS.search(k)]
            if diff:
                changes.append(Change(table.name, _ident(mapper, b), "update", {k: plain(b.get(k)) for k in diff},
                                      {k: plain(a[k]) for k in diff}, _name(a), _asset(table.name, a)))
    _record(state.session, rec, changes, [])
    return result


def _record(session: Session, rec: Recording, changes: Iterable[Change], histories: list[Any]) -> None:
    changes = list(changes)
    if not changes:
        return
    actor = actor_of(rec.scope.get("state", {}))
    if actor is None:
        log.warning("%s %s changed %d row(s) without a known caller: not in the audit trail",
                    rec.scope.get("method"), rec.scope.get("path"), len(changes))
        return
    if "gearwatch_audit_snapshot" not in session.info:
        # what a rollback of this transaction takes back
        session.info["gearwatch_audit_snapshot"] = (rec, rec.entry_id, dict(rec.changes))
    for c in changes:
        rec.add(c)
    conn = session.connection()
    assets = Asset.__table__
    values = rec.row(actor, lambda asset_id: conn.execute(select(assets.c.path).where(assets.c.id == asset_id))
                     .scalar())
    table = AuditEntry.__table__
    if rec.entry_id is None or not conn.execute(update(table).where(table.c.id == rec.entry_id)
                                                .values(**values)).rowcount:
        rec.entry_id = conn.execute(insert(table).values(at=utcnow(), **values)).inserted_primary_key[0]
    for obj in histories:
        model = type(obj)
        conn.execute(update(model.__table__).where(model.__table__.c.id == obj.id).values(audit_id=rec.entry_id))
        set_committed_value(obj, "audit_id", rec.entry_id)


def _after_commit(session: Session) -> None:
    session.info.pop("gearwatch_audit_snapshot", None)


def _after_transaction_end(session: Session, transaction: SessionTransaction) -> None:
    """A transaction that ends uncommitted (rolled back, or its session closed) takes its changes
    back out of the request's recording."""
    if transaction.parent is not None:
        return
    snapshot = session.info.pop("gearwatch_audit_snapshot", None)
    if snapshot is not None:
        rec, entry_id, changes = snapshot
        rec.entry_id, rec.changes = entry_id, changes


def install(sessions: sessionmaker[Session]) -> None:
    """Record the changes of every session of ``sessions`` made inside a request (module docstring)."""
    event.listen(sessions, "after_flush", _after_flush)
    event.listen(sessions, "do_orm_execute", _on_execute)
    event.listen(sessions, "after_commit", _after_commit)
    event.listen(sessions, "after_transaction_end", _after_transaction_end)
