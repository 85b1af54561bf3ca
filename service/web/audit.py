"""The dashboard's audit page (admin scope, as ``GET /api/v1/audit``): the newest changes first,
filtered as the API filters them, paged on with the API's cursor; ``/audit.csv`` downloads the
filtered rows (as ``GET /api/v1/audit.csv``) with the browser's session."""

from __future__ import annotations

import json
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, Response

from db.models import AuditEntry
from service.audit import store
from service.fleet.export import csv_response
from service.web.pages import render
from service.web.signin import signed_in, user

router = APIRouter(include_in_schema=False)

PAGE_ROWS = 100
Text = Annotated[str | None, Query(max_length=200)]
Subtree = Annotated[str | None, Query(max_length=500)]


From = Annotated[str | None, Query(alias="from", max_length=64)]
To = Annotated[str | None, Query(max_length=64)]


def _filters(actor: str | None, action: str | None, object_type: str | None, object_id: str | None,
             from_: str | None, to: str | None, path: str | None) -> tuple[dict[str, str | None], store.AuditFilter]:
    """The form's filters (an empty field: no filter) and the rows they select."""
    filters = {"actor": actor or None, "action": action or None, "object_type": object_type or None,
               "object_id": object_id or None, "from": from_ or None, "to": to or None, "path": path or None}
    return filters, store.AuditFilter(filters["actor"], None, filters["action"], filters["object_type"],
                                      filters["object_id"], None, filters["from"], filters["to"], filters["path"])


@router.get("/audit.csv")
def audit_csv(request: Request, actor: Text = None, action: Text = None, object_type: Text = None,
              object_id: Text = None, from_: From = None, to: To = None, path: Subtree = None) -> Response:
    user(request, "admin")
    _, which = _filters(actor, action, object_type, object_id, from_, to, path)
    with request.app.state.sessions() as s:
        body = store.page(s, which, limit=store.MAX_CSV_ROWS, order="desc",
                          within=signed_in(request).within(AuditEntry.path, "admin"))
    return csv_response(store.as_csv(body["data"]), "audit.csv")


@router.get("/audit", response_class=HTMLResponse)
def audit_page(request: Request, cursor: Annotated[str | None, Query(pattern=r"^[0-9]{0,10}$")] = None,
               actor: Text = None, action: Text = None, object_type: Text = None, object_id: Text = None,
               from_: From = None, to: To = None, path: Subtree = None) -> HTMLResponse:
    name = user(request, "admin")
    filters, which = _filters(actor, action, object_type, object_id, from_, to, path)
    with request.app.state.sessions() as s:
        body = store.page(s, which, cursor=cursor, limit=PAGE_ROWS, order="desc",
                          within=signed_in(request).within(AuditEntry.path, "admin"))
    for row in body["data"]:
        row["before_text"] = "" if row["before"] is None else json.dumps(row["before"], sort_keys=True)
        row["after_text"] = "" if row["after"] is None else json.dumps(row["after"], sort_keys=True)
    given = {k: v for k, v in filters.items() if v}
    more = f"/audit?{urlencode(given | {'cursor': body['next_cursor']})}" if body["has_more"] else None
    csv = f"/audit.csv?{urlencode(given)}"
    return render(request, "audit.html.j2", user=name, rows=body["data"], filters=filters, more=more, csv=csv)
