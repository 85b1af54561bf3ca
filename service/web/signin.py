"""Who a dashboard request acts for: the key of its ``X-API-Key`` header or of its session cookie.

Underneath every page module (the pages, their alarm actions and the management forms all ask
:func:`user`), so that none of them imports another for it."""

from __future__ import annotations

from typing import Any

from fastapi import Request

from service.access.gate import API_PREFIX, principal as api_principal
from service.access.keys import authenticate
from service.access.paths import check_reached, named_objects, reach
from service.access.principal import Principal
from service.errors import Unauthorized
from service.web.guard import SESSION_COOKIE


class SignInRequired(Exception):
    """Raised by a page without a valid key: answered by a redirect to the sign-in form."""

    def __init__(self, next_url: str, message: str = "") -> None:
        self.next_url = next_url
        self.message = message


def user(request: Request, needed: str = "read") -> str:
    """The name of the key or user the request acts for (by ``X-API-Key`` or by the session
    cookie), whose scope covers ``needed`` somewhere: :class:`SignInRequired` without one,
    :class:`Forbidden` below the scope. Its :class:`Principal` is kept in ``request.state.principal``:
    a page shows only the forms its scope may send (:func:`may`), and the assets it reaches are
    checked on their paths (:mod:`service.access.paths`)."""
    who = signed_in(request)
    who.require(needed)
    check_reached(request, who, needed)
    return who.name


def signed_in(request: Request) -> Principal:
    """The request's :class:`Principal` (see :func:`user`), found once per request."""
    known = getattr(request.state, "principal", None)
    if known is not None:
        return known
    key = request.headers.get("x-api-key")
    if key:
        with request.app.state.sessions() as s:
            try:
                principal = authenticate(s, key)
            except Unauthorized as exc:
                raise SignInRequired(str(request.url.path), str(exc)) from None
        request.state.principal = principal  # the page shows what this key may do
        return principal
    cookie = request.cookies.get(SESSION_COOKIE)
    principal = request.app.state.web_sessions.resolve(cookie)
    if principal is None:
        raise SignInRequired(str(request.url.path),
                             "the session has ended (signed out, expired or its key revoked): sign in again"
                             if cookie else "")
    request.state.principal = principal
    request.state.session_cookie = cookie
    return principal


def request_principal(request: Request) -> Principal:
    """The principal of any request: the API key the gate admitted, or the dashboard's signed-in one."""
    if request.url.path.startswith(API_PREFIX):
        return api_principal(request)
    return signed_in(request)


def reach_objects(request: Request) -> None:
    """The dependency of every route (see :mod:`service.access.paths`): the objects its URL names
    must lie within the caller's paths, else 404."""
    objects = named_objects(request.path_params)
    if not objects:
        return
    who = request_principal(request)
    with request.app.state.sessions() as s:
        reach(request, who, s, objects)


def may(request: Request) -> dict[str, Any]:
    """What the request's key may do on a page, by the scopes the form routes require: ``write``
    (acknowledge, shelve, upload, settings, baselines, reports, new assets) and ``admin``
    (inspections). Nothing before :func:`user` has found the key."""
    principal = getattr(request.state, "principal", None)
    paths = [] if principal is None else [g.path for g in principal.grants]
    return {"write": principal is not None and principal.covers("write"),
            "admin": principal is not None and principal.covers("admin"),
            "scope": None if principal is None else principal.scope,
            "who": "Your key" if principal is None or principal.kind == "key" else "You",
            # a principal of part of the tree is told which part
            "where": "" if "" in paths else " on " + ", ".join(paths)}
