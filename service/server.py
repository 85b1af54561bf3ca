"""The HTTP server's guard against slow and lying clients (``gearwatch serve``).

uvicorn has no timeout for reading a request's headers, and an ASGI application sees nothing
before the headers are complete, nor a client that stops sending its body half-way (a Content-Length
it does not deliver): 100 such uploads held 100 connections and 100 staging files indefinitely.
:func:`guarded_protocol` subclasses uvicorn's h11 protocol with a watchdog per connection that
closes it

- when the headers of a request are not complete ``header_timeout_s`` after the connection began
  waiting for them (it opened, or the previous response ended);
- when a request body is under way and no byte of it arrived for ``body_timeout_s`` while the
  server was reading (time the application spends not reading, with reading paused, is not the
  client's fault and does not count);
- when, past the first ``RATE_GRACE_S`` seconds of reading a body, it arrived slower on average
  than ``min_body_rate_bps``.

A header timeout answers 408 (to a client that began a request) before closing; a body timeout just closes, and the application sees
the client gone (``http.disconnect``), so an upload removes its staging file as for any abandoned
upload.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from service.settings import Settings

log = logging.getLogger("gearwatch.server")

#: Seconds of reading a body before its average rate is held against the minimum.
RATE_GRACE_S = 10.0
#: The watchdog's period, at most (a tenth of the shortest timeout when that is shorter).
WATCH_PERIOD_S = 1.0

REQUEST_TIMEOUT = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain; charset=utf-8\r\n"
                   b"content-length: 36\r\nconnection: close\r\n\r\nthe request headers came too slowly\n")


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with the timeouts of the module docstring (class attributes, set by
    :func:`guarded_protocol`)."""

    header_timeout_s: float = 10.0
    body_timeout_s: float = 60.0
    min_body_rate_bps: float = 10_000.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._phase = "headers"
        self._phase_since = time.monotonic()
        self._body_bytes = 0
        self._reading_s = 0.0  # time spent reading the body with reading not paused
        self._last_data = self._last_tick = self._phase_since
        period = min(WATCH_PERIOD_S, self.header_timeout_s / 10, self.body_timeout_s / 10)
        self._period = max(period, 0.01)
        self._watch = self.loop.call_later(self._period, self._tick)

    def connection_lost(self, exc: Exception | None) -> None:
        self._watch.cancel()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        now = time.monotonic()
        self._last_data = now
        if self._phase == "body":
            self._body_bytes += len(data)
        super().data_received(data)
        self._follow(now)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._follow(time.monotonic())

    def _follow(self, now: float) -> None:
        """Track what the connection waits for: headers (h11 IDLE), a body (SEND_BODY), or nothing
        from the client (its request is complete, or the connection is closing)."""
        state = self.conn.their_state
        phase = "headers" if state is h11.IDLE else "body" if state is h11.SEND_BODY else "none"
        if phase != self._phase:
            self._phase, self._phase_since = phase, now
            self._body_bytes, self._reading_s, self._last_data = 0, 0.0, now

    def _tick(self) -> None:
        now = time.monotonic()
        elapsed, self._last_tick = now - self._last_tick, now
        self._watch = self.loop.call_later(self._period, self._tick)
        if self.transport.is_closing():
            return
        self._follow(now)
        if self._phase == "headers" and now - self._phase_since > self.header_timeout_s:
            # a 408 only to a client that began a request: to an idle one it could pass for the
            # answer to a request it sends at the same moment
            begun = self._last_data > self._phase_since
            self._close(f"no complete request headers within {self.header_timeout_s:g} s",
                        REQUEST_TIMEOUT if begun else None)
        elif self._phase == "body":
            if self.flow.read_paused:  # the application is not reading: the client is not late
                self._last_data = now
                return
            self._reading_s += elapsed
            if now - self._last_data > self.body_timeout_s:
                self._close(f"no body data for {self.body_timeout_s:g} s")
            elif self._reading_s > RATE_GRACE_S and self._body_bytes / self._reading_s < self.min_body_rate_bps:
                self._close(f"the body arrived at {self._body_bytes / self._reading_s:.0f} B/s, under the "
                            f"{self.min_body_rate_bps:g} B/s minimum")

    def _close(self, why: str, answer: bytes | None = None) -> None:
        client = "%s:%d" % self.client if self.client else "a client"
        log.warning("closing the connection of %s: %s", client, why)
        if answer is not None:
            self.transport.write(answer)
        self.transport.close()


def guarded_protocol(settings: Settings) -> type[GuardedH11Protocol]:
    """The protocol class for uvicorn's ``http=`` with the timeouts of ``settings``."""
    return type("GearwatchH11Protocol", (GuardedH11Protocol,), {
        "header_timeout_s": settings.header_timeout_s, "body_timeout_s": settings.body_timeout_s,
        "min_body_rate_bps": settings.min_body_rate_bps})


@functools.cache
def _environment_settings() -> Settings:
    return Settings()


class EnvironmentGuardedH11Protocol(GuardedH11Protocol):
    """The guarded protocol with the timeouts of the environment's settings: uvicorn's worker
    processes (``gearwatch serve --workers N``) import the protocol class by name, so it cannot be
    one made by :func:`guarded_protocol`."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        settings = _environment_settings()
        self.header_timeout_s = settings.header_timeout_s
        self.body_timeout_s = settings.body_timeout_s
        self.min_body_rate_bps = settings.min_body_rate_bps
        super().__init__(*args, **kwargs)
