"""The front door: the outermost middleware of the application, before anything else looks at a
request.

- An unhandled exception is answered here as a 500 problem+json (and logged). Starlette's own 500
  handler re-raises the exception after answering, and uvicorn then closes the connection, so the
  client's next request on the same keep-alive connection was reset; here the exception ends with
  its answer and the connection stays usable.
- A ``Host`` that is not one of ``GEARWATCH_ALLOWED_HOSTS`` is a 400: the dashboard's same-origin
  check compares the ``Origin`` with the ``Host``, so a page of another site that also sets the
  ``Host`` (a DNS-rebinding page) would otherwise pass it.
- A method no route of the service takes (TRACE, CONNECT, anything made up) is a 405 before the
  key check, whatever the path.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import problem

log = logging.getLogger("gearwatch.api")

METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def host_name(value: str) -> str:
    """The name of a ``Host`` header without its port, lower case (``[::1]:8000`` is ``::1``)."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class FrontDoor:
    """ASGI middleware: the 500s, the hosts and the methods (see the module docstring).
    ``allow_of(scope)``: the ``Allow`` header of a 405 at the request's path."""

    def __init__(self, app: ASGIApp, hosts: Collection[str], allow_of: Callable[[Scope], str]) -> None:
        self.app = app
        self.hosts = frozenset(hosts)
        self.allow_of = allow_of

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        host = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"host"), "")
        if host_name(host) not in self.hosts:
            await problem(400, detail=f"Host {host!r} is not one this service answers (GEARWATCH_ALLOWED_HOSTS)",
                          instance=scope["path"], headers={"Connection": "close"})(scope, receive, send)
            return
        if scope["method"] not in METHODS:
            await problem(405, detail=f"{scope['method']} is not a method of this service",
                          instance=scope["path"], headers={"Allow": self.allow_of(scope)})(scope, receive, send)
            return
        started = False

        async def watched_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, watched_send)
        except Exception as exc:
            log.exception("unhandled error on %s", scope["path"])
            if started:  # the answer is half sent: only closing the connection ends it
                raise
            await problem(500, detail=f"{type(exc).__name__}: the error is logged; please report it",
                          instance=scope["path"])(scope, receive, send)
