"""The error answers of the OpenAPI document, in one place.

Every error the API gives is an RFC 9457 problem (``application/problem+json``, the ``Problem``
schema). Which statuses an operation can answer follows from its shape, so they are added here
from the generated document instead of by hand on each route: every ``/api`` operation needs a key
(401, 403), and so does ``/metrics`` (its token, or loopback only); a path parameter or an id in the body names something that may not exist (404); any
parameter or body can fail validation (422), or query values or a body contradict each other
(400, also for a ``Host`` the service does not answer, on every operation); a body can be too large or of the wrong type (413, 415) and a name created or changed by a
JSON body can clash (409); an upload can be one too many
of its key's (429). A status a route declares itself (406 of a report, 503 of a busy resource)
gets the same problem content.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import FastAPI

from service.errors import PROBLEM
PROBLEM_REF = "#/components/schemas/Problem"

#: RFC 9457 section 3.1; ``detail`` always says what was wrong and what to do. Further members
#: may be added by an answer (the RFC allows extensions), so the object stays open.
PROBLEM_SCHEMA: dict[str, Any] = {
    "title": "Problem",
    "type": "object",
    "description": "An RFC 9457 problem: what went wrong (title, by status) and what to do (detail).",
    "required": ["type", "title", "status", "detail"],
    "properties": {
        "type": {"type": "string", "description": "Always about:blank: the status says the kind."},
        "title": {"type": "string", "description": "The status's phrase, e.g. 'Unprocessable content'."},
        "status": {"type": "integer", "minimum": 400, "maximum": 599},
        "detail": {"type": "string", "description": "What was wrong, quoting the bad value, and what to do."},
        "instance": {"type": "string", "description": "The path of the request."},
    },
}

DESCRIPTIONS = {
    400: "The request is malformed or its values contradict each other",
    401: "No API key, or an unknown or revoked one",
    403: "The key's scope does not cover the operation",
    404: "What the path (or the body) names does not exist",
    409: "The name is taken, or the change conflicts with what is stored",
    413: "The body is over its size limit",
    415: "The body's media type or the record's format is not supported",
    422: "A parameter or a field of the body has a bad value (the detail names it)",
    429: "Too many requests of this key at once; retry after the Retry-After seconds",
    503: "Busy; retry after the Retry-After seconds",
}

BODY_METHODS = frozenset({"post", "put", "patch"})


def _body_fields(spec: dict[str, Any], body: dict[str, Any]) -> set[str]:
    names: set[str] = set()
    for media in body.get("content", {}).values():
        schema = media.get("schema", {})
        for ref in [schema.get("$ref")] + [s.get("$ref") for s in schema.get("anyOf", [])]:
            if ref:
                schema = spec["components"]["schemas"][ref.rsplit("/", 1)[1]]
        names |= set(schema.get("properties", {}))
    return names


def error_statuses(spec: dict[str, Any], path: str, method: str, operation: dict[str, Any]) -> set[int]:
    """The error statuses ``operation`` can answer (see the module docstring)."""
    params = operation.get("parameters", [])
    body = operation.get("requestBody")
    out: set[int] = set()
    if path.startswith("/api/") or path == "/metrics":  # /metrics: a token, or loopback clients only
        out |= {401, 403}
    if any(p["in"] == "path" for p in params):
        out.add(404)
    if params or body:
        out.add(422)
    out.add(400)  # a Host the service does not answer (GEARWATCH_ALLOWED_HOSTS), whatever else
    if body:
        out |= {413, 415}
        if any(name.endswith("_id") for name in _body_fields(spec, body)):
            out.add(404)
        if method in BODY_METHODS and "application/json" in body.get("content", {}):
            out.add(409)
        if "multipart/form-data" in body.get("content", {}):
            out.add(429)
    return out


def document_errors(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with the Problem schema and every operation's error answers as problem+json
    (FastAPI's own 422 schema, which the API never sends, replaced)."""
    schemas = spec.setdefault("components", {}).setdefault("schemas", {})
    schemas["Problem"] = PROBLEM_SCHEMA
    for path, operations in spec.get("paths", {}).items():
        for method, operation in operations.items():
            responses = operation.setdefault("responses", {})
            for status in error_statuses(spec, path, method, operation):
                responses.setdefault(str(status), {"description": DESCRIPTIONS[status]})
            for status, response in responses.items():
                if status.isdigit() and int(status) >= 400:
                    if response.get("description") in (None, "", "Validation Error"):
                        response["description"] = DESCRIPTIONS.get(int(status), "Error")
                    response["content"] = {PROBLEM: {"schema": {"$ref": PROBLEM_REF}}}
    for unused in ("HTTPValidationError", "ValidationError"):
        schemas.pop(unused, None)
    return spec


def install(app: FastAPI) -> None:
    """Make ``app.openapi()`` answer the document with its error answers (built once, cached)."""
    generate: Callable[[], dict[str, Any]] = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = document_errors(generate())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
