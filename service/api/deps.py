"""Dependencies shared by the routers: the request's database session, the app's monitor and
outbound policy, and API key scopes. Module-level, because FastAPI resolves the annotations of route signatures here."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any

from fastapi import Depends, Header, Request
from sqlalchemy.orm import Session

from service.access.gate import principal
from service.access.paths import check_reached
from service.access.principal import Principal
from service.monitor import Monitor
from service.notify.outbound import OutboundPolicy


def get_session(request: Request) -> Iterator[Session]:
    """A session of the app's own database (each app has its own engine: nothing global)."""
    with request.app.state.sessions() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


def scope(needed: str) -> Any:
    """A dependency that admits keys whose scope covers ``needed`` (somewhere, and on every object
    the URL names: :func:`service.access.paths.check_reached`); the key holder
    :class:`service.access.gate.ApiGate` admitted is handed to the route. The header parameters are
    unused but document the two ways to send a key."""

    def dependency(request: Request, x_api_key: Annotated[str | None, Header()] = None,
                   authorization: Annotated[str | None, Header()] = None) -> Principal:
        who = principal(request)
        who.require(needed)
        check_reached(request, who, needed)
        return who

    dependency.needed_scope = needed  # type: ignore[attr-defined]
    return Depends(dependency)


def caller(request: Request) -> Principal:
    """The request's principal, for routes whose scope is declared in ``dependencies=[scope(...)]``
    and whose queries keep to its paths (:meth:`Principal.within`)."""
    return principal(request)


CallerDep = Annotated[Principal, Depends(caller)]


def get_monitor(request: Request) -> Monitor:
    return request.app.state.monitor


MonitorDep = Annotated[Monitor, Depends(get_monitor)]


def get_outbound(request: Request) -> OutboundPolicy:
    """The app's outbound policy (``GEARWATCH_OUTBOUND_ALLOW``), which every webhook target saved passes."""
    return request.app.state.outbound


OutboundDep = Annotated[OutboundPolicy, Depends(get_outbound)]
