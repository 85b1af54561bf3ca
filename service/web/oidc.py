"""The dashboard's sign-in through the identity provider (:mod:`service.access.oidc`): a link on
the sign-in page starts it, the provider's callback ends it with a server-side session of the user,
as a key's sign-in does. Signing out (``POST /logout``) ends that session the same way."""

from __future__ import annotations

from html import escape

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response

from service.access.identity import Pending, SignInRefused
from service.access.users import signed_in_user
from service.errors import NotFound
from service.web.guard import SESSION_COOKIE
from service.web.pages import render

router = APIRouter(include_in_schema=False)

#: the cookie of a sign-in under way: SameSite=Lax, since the provider's redirect back is a
#: navigation from another site, which a Strict cookie would not come with
PENDING_COOKIE = "gearwatch_oidc"
PENDING_PURPOSE = "oidc-pending"
PENDING_MAX_AGE_S = 600


def _client(request: Request):  # noqa: ANN202 - the app's OidcClient
    client = request.app.state.oidc
    if client is None:
        raise NotFound("sign-in through an identity provider is not set up (GEARWATCH_OIDC_ISSUER)")
    return client


def _next(value: str) -> str:
    return value if value.startswith("/") and not value.startswith("//") else "/"


@router.get("/auth/oidc/login")
def oidc_login(request: Request, next: str = "/") -> Response:
    """Send the browser to the provider, with this sign-in's state, nonce and PKCE challenge."""
    try:
        url, pending = _client(request).begin(_next(next))
    except SignInRefused as exc:
        return render(request, "login.html.j2", status=401, next=_next(next), message=str(exc))
    response = RedirectResponse(url, status_code=303)
    sealed = request.app.state.web_sessions.seal(PENDING_PURPOSE, {
        "state": pending.state, "nonce": pending.nonce, "verifier": pending.verifier, "next": pending.next_url})
    response.set_cookie(PENDING_COOKIE, sealed, max_age=PENDING_MAX_AGE_S, httponly=True, samesite="lax",
                        secure=request.url.scheme == "https", path="/auth/oidc/")
    return response


@router.get("/auth/oidc/callback")
def oidc_callback(request: Request) -> Response:
    """The provider's answer: the code exchanged, the ID token verified, the user's session started.
    The pending sign-in is used once: the cookie is cleared whatever the outcome."""
    sessions = request.app.state.web_sessions
    data = sessions.unseal(PENDING_PURPOSE, request.cookies.get(PENDING_COOKIE))
    pending = None if data is None else Pending(data["state"], data["nonce"], data["verifier"], _next(data["next"]))
    try:
        identity = _client(request).finish(pending, dict(request.query_params))
        if not identity.grants:
            raise SignInRefused(f"{identity.name!r} is signed in by the provider, but none of their groups "
                                "maps to a role here (GEARWATCH_OIDC_ROLE_MAP)")
        with request.app.state.sessions() as s:
            user_id = signed_in_user(s, identity)
    except SignInRefused as exc:
        response = render(request, "login.html.j2", status=401, next=pending.next_url if pending else "/",
                          message=str(exc))
        response.delete_cookie(PENDING_COOKIE, path="/auth/oidc/")
        return response
    sessions.end(request.cookies.get(SESSION_COOKIE))
    target = escape(pending.next_url, quote=True)
    # a page of this site that moves on: the session cookie is SameSite=Strict, and a browser leaves
    # it off a redirect that a navigation from the provider's site started
    response = HTMLResponse(f'<!doctype html><html lang="en"><head><meta charset="utf-8">'
                            f'<meta http-equiv="refresh" content="0;url={target}"><title>Signed in</title></head>'
                            f'<body><p>Signed in as {escape(identity.name)}: <a href="{target}">continue</a>.</p>'
                            f'</body></html>')
    response.set_cookie(SESSION_COOKIE, sessions.start_user(user_id), max_age=int(sessions.ttl_s), httponly=True,
                        samesite="strict", secure=request.url.scheme == "https")
    response.delete_cookie(PENDING_COOKIE, path="/auth/oidc/")
    return response
