"""Who may use the API, checked before the application reads anything of a request.

FastAPI reads and validates a request's body before it solves the route's dependencies, so a key
check in a dependency comes too late: a 300 MB body without a key was read in full before its 401.
:class:`ApiGate` is plain ASGI middleware in front of the application. For every ``/api/`` request
it authenticates the key (``X-API-Key`` or ``Authorization: Bearer``) and answers 401 without
reading the body, with ``Connection: close`` so the server drops the rest of what the client sends.
The key's :class:`~service.access.principal.Principal` is left in the request's state; the scope each
route needs stays declared and checked per route (:func:`service.api.deps.scope`), on the paths of
the objects its URL names (:mod:`service.access.paths`).

It also caps every ``/api/`` body at ``GEARWATCH_MAX_JSON_BYTES``: 413 when the Content-Length
says more, or as soon as the bytes the application receives pass it (a chunked body has no length).
The cap is checked when the application first reads, so a route that streams a larger body under a
limit of its own (the record upload) raises the cap for its request first (:func:`allow_body`).

``/metrics`` is guarded by :func:`check_metrics_access`: an API key with a role on the whole tree,
or a Bearer token when ``GEARWATCH_METRICS_TOKEN`` is set, else loopback clients only.
"""

from __future__ import annotations

import hmac
import ipaddress
from typing import Any

from sqlalchemy.exc import InterfaceError, OperationalError
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import ContentTooLarge, Forbidden, ServiceError, Unauthorized, database_unavailable, problem
from service.access.keys import authenticate, key_from_headers
from service.access.principal import Principal

API_PREFIX = "/api/"
PRINCIPAL = "gearwatch_principal"

BODY_LIMIT = "gearwatch_body_limit"


def allow_body(request: Request, limit_bytes: int, setting: str) -> None:
    """Let this request's body be up to ``limit_bytes`` (call before reading it); ``setting`` names
    the limit in the 413."""
    request.scope["state"][BODY_LIMIT] = (limit_bytes, setting)


def principal(request: Request) -> Principal:
    """The key holder :class:`ApiGate` admitted for this ``/api/`` request."""
    who = request.scope.get("state", {}).get(PRINCIPAL)
    if who is None:  # only a route outside /api/ could get here: none declares a scope
        raise Unauthorized(f"{request.url.path} is not behind the API key check")
    return who


async def send_problem(scope: Scope, receive: Receive, send: Send, exc: ServiceError,
                       headers: dict[str, str] | None = None) -> None:
    """Answer ``exc`` as problem+json from middleware (the app's exception handlers are further in)."""
    response = problem(exc.status, detail=str(exc), instance=scope["path"], headers={**exc.headers, **(headers or {})})
    await response(scope, receive, send)


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope["headers"]:
        if key == name:
            return value.decode("latin-1")
    return None


class ApiGate:
    """ASGI middleware: the key and the body cap of every ``/api/`` request (see the module docstring)."""

    def __init__(self, app: ASGIApp, max_json_bytes: int) -> None:
        self.app = app
        self.max_json_bytes = max_json_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith(API_PREFIX):
            await self.app(scope, receive, send)
            return
        key = key_from_headers(_header(scope, b"x-api-key"), _header(scope, b"authorization"))
        try:
            who = await run_in_threadpool(self._authenticate, scope, key)
        except Unauthorized as exc:
            # the body stays unread: close the connection rather than drain it
            await send_problem(scope, receive, send, exc, {"Connection": "close"})
            return
        except (OperationalError, InterfaceError):  # the database is down: nothing was read or stored
            await send_problem(scope, receive, send, database_unavailable(), {"Connection": "close"})
            return
        state = scope.setdefault("state", {})
        state[PRINCIPAL] = who
        state[BODY_LIMIT] = (self.max_json_bytes, "GEARWATCH_MAX_JSON_BYTES")
        await self._capped(scope, receive, send)

    @staticmethod
    def _authenticate(scope: Scope, key: str | None) -> Principal:
        with scope["app"].state.sessions() as session:
            return authenticate(session, key)

    async def _capped(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Run the application with its body counted against ``state[BODY_LIMIT]``; past it, the
        application sees the client gone and the client gets 413 (unless an answer had started)."""
        state = scope["state"]
        declared = _header(scope, b"content-length")
        received = 0
        over: tuple[int, str] | None = None  # the limit passed, and its name
        started = False

        async def counting_receive() -> Message:
            nonlocal received, over
            limit = state[BODY_LIMIT]
            if received == 0 and declared is not None and declared.strip().isdigit() and int(declared) > limit[0]:
                over = limit  # before a byte is read
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit[0]:
                    over = limit
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if over is not None and not started:
                return  # the application's answer to the "disconnect": replaced by the 413 below
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except Exception:
            if over is None or started:
                raise
        if over is not None and not started:
            exc = ContentTooLarge(f"the request body is over the {over[0]}-byte limit ({over[1]})")
            await send_problem(scope, receive, send, exc, {"Connection": "close"})


def _is_loopback(host: str | None) -> bool:
    try:
        addr = ipaddress.ip_address(host or "")
    except ValueError:  # no address, or a test client's made-up name
        return False
    mapped = getattr(addr, "ipv4_mapped", None)  # ::ffff:127.0.0.1 from a dual-stack socket
    return (mapped or addr).is_loopback


def check_metrics_access(request: Request, token: str | None, sessions: Any) -> None:
    """``/metrics`` discloses every asset's name and wear, the whole tree's: it opens for an API key
    whose holder has a role on the whole tree (as every whole-tree object), for the Bearer token of
    ``GEARWATCH_METRICS_TOKEN`` (a scraper holds no key), and, with no token set, for loopback
    clients (a scraper on the host). A key of a subtree is 403; with a token set, anything else 401."""
    given = key_from_headers(request.headers.get("x-api-key"), request.headers.get("authorization"))
    if token is not None and given is not None and hmac.compare_digest(given.encode(), token.encode()):
        return
    if given is not None:
        with sessions() as s:
            try:
                who: Principal | None = authenticate(s, given)
            except Unauthorized:
                who = None
        if who is not None:
            if who.role_on("") is None:
                raise Forbidden(f"{who.label} holds no role on the whole tree; /metrics shows every asset's")
            return
    if token is not None:
        raise Unauthorized("/metrics needs Authorization: Bearer with the token of GEARWATCH_METRICS_TOKEN, "
                           "or an API key with a role on the whole tree")
    host = request.client.host if request.client else None
    if not _is_loopback(host):
        raise Forbidden(f"/metrics answers loopback clients only (this one is {host!r}); set GEARWATCH_METRICS_TOKEN "
                        "to scrape it from elsewhere with a Bearer token, or send an API key with a role on the "
                        "whole tree")
