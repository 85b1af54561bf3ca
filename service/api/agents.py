"""Data-collection agents: their heartbeat (write scope) and the list of them (read scope)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Path
from pydantic import BaseModel, ConfigDict, Field

from service.access.keys import NAME_PATTERN
from service.access.principal import Principal
from service.api.deps import CallerDep, SessionDep, scope
from service.fleet import agents as agent_logic

router = APIRouter(prefix="/api/v1", tags=["agents"])

AgentName = Annotated[str, Path(pattern=NAME_PATTERN, description="The agent's name: 1-200 printable characters, no '/'")]


class SourceCounts(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: str = Field(max_length=20, description="folder, mqtt or opcua")
    name: str = Field(max_length=500)
    pending: int = Field(default=0, ge=0)
    sent: int = Field(default=0, ge=0)
    rejected: int = Field(default=0, ge=0)
    last_error: str | None = Field(default=None, max_length=2000)


class Heartbeat(BaseModel):
    model_config = ConfigDict(extra="forbid")
    version: str = Field(max_length=100)
    backlog: int = Field(ge=0, le=2**31 - 1, description="Records the agent holds that the service has not yet stored.")
    sources: list[SourceCounts] = Field(default_factory=list, max_length=200)


class AgentPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    name: str
    last_seen: datetime
    backlog: int
    version: str
    sources: list[dict[str, Any]] = Field(default_factory=list)


@router.post("/agents/{name}/heartbeat", response_model=AgentPublic, operation_id="agentHeartbeat")
def heartbeat(name: AgentName, body: Heartbeat, session: SessionDep,
              who: Annotated[Principal, scope("write")]) -> Any:
    """An agent's heartbeat: it is alive, holds ``backlog`` records not yet stored, and its sources'
    counts; ``GET /api/v1/agents`` and the dashboard's agents page show the last one."""
    return agent_logic.beat(session, name, who.name, body.version, body.backlog,
                            [s.model_dump() for s in body.sources])


@router.get("/agents", response_model=list[AgentPublic], operation_id="listAgents", dependencies=[scope("read")])
def list_agents(session: SessionDep, who: CallerDep) -> Any:
    """Every agent that sent a heartbeat: when it was last seen, its backlog and version (agents
    are of the whole tree: a reader of "" sees them)."""
    who.require_tree("read", "the list of agents")
    return agent_logic.list_agents(session)
