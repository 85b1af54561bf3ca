"""The service's one error root; every user-facing failure of the shell is a :class:`ServiceError`."""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from http import HTTPStatus
from typing import Any

from starlette.responses import JSONResponse

PROBLEM = "application/problem+json"

#: The ``title`` of a problem (RFC 9457) by status. Its ``type`` is always ``about:blank``, for which
#: the RFC asks the title to be the status's phrase: so one title per status, whichever error raised it.
TITLES = {400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found", 405: "Method not allowed",
          406: "Not acceptable", 409: "Conflict", 413: "Content too large", 415: "Unsupported media type",
          422: "Unprocessable content", 429: "Too many requests", 500: "Internal server error",
          503: "Service unavailable"}


def title_of(status: int) -> str:
    """The problem title of ``status`` (the HTTP phrase for one not in :data:`TITLES`)."""
    try:
        return TITLES.get(status) or HTTPStatus(status).phrase
    except ValueError:
        return "Error"


class ServiceError(Exception):
    """Root of the errors raised by :mod:`service`; the message says what to do. ``status`` is the
    HTTP status the API answers with (RFC 9457 problem+json, titled by :func:`title_of`)."""

    status = 400

    @property
    def headers(self) -> dict[str, str]:
        """Headers the answer carries besides the problem body (``Retry-After``, ...)."""
        return {}


class NotFound(ServiceError):
    status = 404


class Conflict(ServiceError):
    status = 409


class Unauthorized(ServiceError):
    status = 401

    @property
    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": 'Bearer realm="gearwatch"'}  # a 401 names its scheme (RFC 9110)


class Forbidden(ServiceError):
    status = 403


class InvalidInput(ServiceError):
    """A parameter with a bad value (the message quotes it)."""

    status = 422


class NotAcceptable(ServiceError):
    status = 406


class GearFileError(ServiceError):
    """A gear file that cannot be read or parsed."""


class _RetryLater(ServiceError):
    """A refusal the client may repeat after ``retry_after_s`` seconds (the ``Retry-After`` header)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s

    @property
    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}


class TooManyRequests(_RetryLater):
    status = 429


class Unavailable(_RetryLater):
    status = 503


def database_unavailable() -> Unavailable:
    """The 503 of a request the database could not serve (down or restarting): a transaction that
    did not commit stored nothing."""
    return Unavailable("the database is unavailable; nothing of this request was stored: try again shortly", 5)


class ContentTooLarge(ServiceError):
    status = 413
#: A Python repr such as ``<_io.BytesIO object at 0x7f...>`` or ``<_io.BufferedReader name='/...'>``
#: that a library put in its message: it tells the client nothing, and the server's memory layout or
#: its own file paths a little.
_REPR = re.compile(r"<[^<>]* at 0x[0-9a-fA-F]+>|<_io\.[A-Za-z]+[^<>]*>")


def public_text(text: str) -> str:
    """``text`` fit for a client: Python reprs of objects replaced by "the input"."""
    return _REPR.sub("the input", text)


#: fields whose value a 422 does not repeat (an answer may end up in a log or a ticket)
CONFIDENTIAL = ("secret", "password", "token", "key")


def validation_detail(errors: Sequence[Mapping[str, Any]]) -> str:
    """The ``detail`` of a 422 for a request that fails validation: ``where: what`` per error, with
    the value given when it is a number or a short text (a bound's message then quotes both)."""
    def one(e: Mapping[str, Any]) -> str:
        where = ".".join(str(p) for p in e["loc"])
        given = e.get("input")
        scalar = isinstance(given, (int, float)) or (isinstance(given, str) and len(given) <= 100)
        if any(word in where.lower() for word in CONFIDENTIAL):
            scalar = False
        return f"{where}: {e['msg']}" + (f" (given {given!r})" if scalar else "")

    return "; ".join(one(e) for e in errors)


def problem(status: int, *, detail: str, instance: str | None = None,
            headers: Mapping[str, str] | None = None) -> JSONResponse:
    """An RFC 9457 problem answer, titled by its status (:func:`title_of`: one title per status),
    its detail without Python reprs. Keyword-only, so a call that still passes a title fails loudly."""
    body: dict[str, Any] = {"type": "about:blank", "title": title_of(status), "status": status,
                            "detail": public_text(detail)}
    if instance:
        body["instance"] = instance
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)
