"""The dashboard's agents page: each data-collection agent's last heartbeat, how long ago that was
(a silent agent is a plant whose records no longer arrive) and its backlog per source."""

from __future__ import annotations

from datetime import datetime, timezone

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from service.fleet.agents import list_agents
from service.web.pages import render
from service.web.signin import signed_in, user

router = APIRouter(include_in_schema=False)


@router.get("/agents", response_class=HTMLResponse)
def agents_page(request: Request) -> HTMLResponse:
    name = user(request)
    signed_in(request).require_tree("read", "the list of agents")
    now = datetime.now(timezone.utc)
    with request.app.state.sessions() as s:
        rows = [{"name": a.name, "last_seen": a.last_seen.isoformat(timespec="seconds"),
                 "silent_s": max(0.0, (now - a.last_seen).total_seconds()), "backlog": a.backlog,
                 "version": a.version, "sources": a.sources or []} for a in list_agents(s)]
    return render(request, "agents.html.j2", user=name, agents=rows)
