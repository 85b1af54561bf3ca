"""Dashboard sessions, CSRF and the security headers.

A session is held server-side and its cookie carries no key; revoking the key, expiry and signing
out end it; a forged cookie is refused. Every form of every page carries the page's CSRF token (first
in a multipart form), and every state-changing dashboard route, sign-in included, refuses a request
without the site's Origin or without the token of the browser's own cookie, before anything is done.
Every answer carries the CSP, X-Frame-Options and Referrer-Policy; the pages need no inline style."""

from __future__ import annotations

import base64
import hashlib
import re
from datetime import timedelta
from html.parser import HTMLParser

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from pydantic import SecretStr

from db.models import WebSession, utcnow
from service.records.documents import service_sessions
from db.session import make_engine
from service.web import manage as web_manage
from service.web import pages as web
from service.app import create_app
from service.access.keys import create_key, revoke_key
from service.web.sessions import SECRET_FILE
from service.web.guard import CSP, LOGIN_COOKIE, SESSION_COOKIE
from tests.service.helpers import ORIGIN, csrf, h, synthetic_wav, upload


def sign_in(client: TestClient, key: str) -> str:
    """Sign in through the form; the session cookie's value."""
    token = csrf(client.get("/login").text)
    r = client.post("/login", data={"key": key, "csrf_token": token}, headers=ORIGIN, follow_redirects=False)
    assert r.status_code == 303, r.text
    return client.cookies[SESSION_COOKIE]


def db_sessions(settings):
    engine = make_engine(settings.database)
    return engine, service_sessions(settings, engine)


def count_sessions(settings) -> int:
    engine, factory = db_sessions(settings)
    with factory() as s:
        n = s.scalar(sa.select(sa.func.count()).select_from(WebSession))
    engine.dispose()
    return n


class Forms(HTMLParser):
    """The POST forms of a page: (action, enctype, names of their inputs in order, csrf value)."""

    def __init__(self) -> None:
        super().__init__()
        self.forms: list[dict] = []

    def handle_starttag(self, tag, attrs) -> None:
        a = dict(attrs)
        if tag == "form" and a.get("method", "get").lower() == "post":
            self.forms.append({"action": a.get("action"), "enctype": a.get("enctype"), "inputs": [], "csrf": None})
        elif tag == "input" and self.forms:
            self.forms[-1]["inputs"].append(a.get("name"))
            if a.get("name") == "csrf_token":
                self.forms[-1]["csrf"] = a.get("value")

    def handle_endtag(self, tag) -> None:
        if tag == "form" and self.forms:
            self.forms[-1]["closed"] = True


def forms_of(html: str) -> list[dict]:
    parser = Forms()
    parser.feed(html)
    return parser.forms


@pytest.fixture
def seeded(client, keys, asset):
    assert upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0).status_code == 201
    report = client.post(f"/api/v1/assets/{asset['id']}/reports", headers=h(keys["write"])).json()
    return {"asset": asset["id"], "report": report["id"]}


def test_session_cookie_holds_no_key_and_is_stored_hashed(client, keys, settings) -> None:
    cookie = sign_in(client, keys["read"])
    assert keys["read"] not in cookie and keys["read"] not in client.get("/").text
    session_id = cookie.rsplit(".", 1)[0]
    engine, factory = db_sessions(settings)
    with factory() as s:
        rows = s.scalars(sa.select(WebSession)).all()
    engine.dispose()
    assert [r.id_hash for r in rows] == [hashlib.sha256(session_id.encode()).hexdigest()]
    assert timedelta(hours=7.9) < rows[0].expires_at - rows[0].created_at <= timedelta(hours=8)


def test_every_form_of_every_page_carries_the_csrf_token(client, keys, seeded) -> None:
    # a record that is not a baseline: its row has the form that marks it as one
    assert upload(client, keys["write"], seeded["asset"], synthetic_wav(3.0, 1)).status_code == 201
    login = client.get("/login").text
    sign_in(client, keys["admin"])  # a page shows only the forms the key's scope may send: all of them
    pages = {"/login": login, "/": client.get("/").text, f"/assets/{seeded['asset']}": client.get(f"/assets/{seeded['asset']}").text}
    actions = set()
    for path, html in pages.items():
        forms = forms_of(html)
        assert forms, path
        for form in forms:
            assert form["csrf"], (path, form)
            if form["enctype"] == "multipart/form-data":  # read by the guard before the file part
                assert form["inputs"][0] == "csrf_token", (path, form)
            actions.add(re.sub(r"/\d+/", "/{id}/", form["action"]))
    # every state-changing route of the dashboard (the alarms' forms are tested with alarms) has its form on a page
    routes = {re.sub(r"\{[a-z_]+\}", "{id}", r.path) for module in (web, web_manage) for r in module.router.routes
              if set(getattr(r, "methods", ())) - {"GET", "HEAD"}}
    assert routes == actions, (routes, actions)


def _refused(r, words: str) -> None:
    assert r.status_code == 403 and r.headers["content-type"].startswith("application/problem+json"), r.text
    assert words in r.json()["detail"]


def test_state_changing_routes_refuse_forgeries_before_acting(client, keys, seeded, settings) -> None:
    """Each POST of the dashboard without the site's Origin, with another site's, without a token,
    or with a token of another browser: 403 and nothing done."""
    sign_in(client, keys["write"])
    page = client.get(f"/assets/{seeded['asset']}").text
    token = csrf(page)
    with TestClient(create_app(settings)) as other:  # another browser, signed in with the same key
        sign_in(other, keys["write"])
        foreign_token = csrf(other.get(f"/assets/{seeded['asset']}").text)
    a = seeded["asset"]
    posts = {f"/assets/{a}/upload": {"files": {"file": ("f.wav", synthetic_wav(3.0, 5))}},
             f"/assets/{a}/reports": {}, "/logout": {}, "/login": {"data": {"key": keys["admin"]}}}
    records = client.get(f"/api/v1/assets/{a}/records", headers=h(keys["read"])).json()["count"]
    reports = client.get("/api/v1/reports", headers=h(keys["read"])).json()["count"]
    sessions = count_sessions(settings)
    for path, body in posts.items():
        data = dict(body.get("data", {}))
        files = body.get("files")
        cases = [({}, {"csrf_token": token}, "does not come from a page of this site"),
                 ({"Origin": "https://evil.example"}, {"csrf_token": token}, "evil.example"),
                 ({"Origin": "null"}, {"csrf_token": token}, "does not come from a page of this site"),
                 ({"Referer": "https://evil.example/page"}, {"csrf_token": token}, "evil.example"),
                 (ORIGIN, {}, "csrf_token"),
                 (ORIGIN, {"csrf_token": "0" * 64}, "csrf_token"),
                 (ORIGIN, {"csrf_token": foreign_token}, "csrf_token")]
        for headers, extra, words in cases:
            r = client.post(path, data={**extra, **data}, files=files, headers=headers, follow_redirects=False)
            _refused(r, words)
    # a multipart form whose token is not its first part is refused too
    r = client.post(f"/assets/{a}/upload", files={"file": ("f.wav", synthetic_wav(3.0, 5)), "csrf_token": (None, token)},
                    headers=ORIGIN, follow_redirects=False)
    _refused(r, "csrf_token")
    assert client.get(f"/api/v1/assets/{a}/records", headers=h(keys["read"])).json()["count"] == records
    assert client.get("/api/v1/reports", headers=h(keys["read"])).json()["count"] == reports
    assert count_sessions(settings) == sessions  # no forged sign-in, no forged sign-out
    assert client.get("/", follow_redirects=False).status_code == 200  # still signed in
    # the same requests from the site's own page go through: Origin, or Referer alone
    ok = client.post(f"/assets/{a}/reports", data={"csrf_token": token}, headers={"Referer": "http://testserver/x"},
                     follow_redirects=False)
    assert ok.status_code == 303 and ok.headers["location"].startswith("/reports/")
    up = client.post(f"/assets/{a}/upload", data={"csrf_token": token}, files={"file": ("f.wav", synthetic_wav(3.0, 5))},
                     headers=ORIGIN, follow_redirects=False)
    assert up.status_code == 303 and "stored" in up.headers["location"]


def test_sign_in_cannot_be_forged_cross_site(client, keys, settings) -> None:
    """Login CSRF: the sign-in form's token is bound to the pre-session cookie of the browser that
    loaded the form, so another site can neither post it nor sign the victim in as the attacker."""
    attacker = TestClient(create_app(settings))
    with attacker:
        attacker_token = csrf(attacker.get("/login").text)
    client.get("/login")  # the victim's browser has its own pre-session cookie
    r = client.post("/login", data={"key": keys["read"], "csrf_token": attacker_token}, headers=ORIGIN,
                    follow_redirects=False)
    _refused(r, "csrf_token")
    fresh = TestClient(create_app(settings))  # no pre-session cookie at all
    with fresh:
        _refused(fresh.post("/login", data={"key": keys["read"], "csrf_token": attacker_token}, headers=ORIGIN),
                 "csrf_token")
    assert count_sessions(settings) == 0
    token = csrf(client.get("/login").text)
    assert client.post("/login", data={"key": keys["read"], "csrf_token": token}, headers={"Origin": "https://evil.example"}
                       ).status_code == 403
    assert count_sessions(settings) == 0
    # after a sign-in the pre-session cookie is dropped and a new session id is issued each time
    first = sign_in(client, keys["read"])
    assert LOGIN_COOKIE not in client.cookies
    second = sign_in(client, keys["read"])
    assert first != second and count_sessions(settings) == 1  # the earlier session of the browser ended


def test_revoking_the_key_ends_its_sessions(client, keys, settings) -> None:
    sign_in(client, keys["read"])
    assert client.get("/", follow_redirects=False).status_code == 200
    engine, factory = db_sessions(settings)
    with factory() as s:
        revoke_key(s, "read-key")
    engine.dispose()
    r = client.get("/", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"].startswith("/login")
    assert "revoked" in r.headers["location"]
    engine, factory = db_sessions(settings)
    with factory() as s:
        assert all(row.revoked_at is not None for row in s.scalars(sa.select(WebSession)))
    engine.dispose()
    assert count_sessions(settings) == 1


def test_deleting_the_key_deletes_its_sessions(client, settings) -> None:
    engine, factory = db_sessions(settings)
    with factory() as s:
        key = create_key(s, "short-lived", "read")
    sign_in(client, key)
    with factory() as s:
        s.execute(sa.text("DELETE FROM api_keys WHERE name = 'short-lived'"))
        s.commit()
    engine.dispose()
    assert count_sessions(settings) == 0
    assert client.get("/", follow_redirects=False).status_code == 303


def page_with(client: TestClient, cookie: str) -> int:
    """The status of the fleet page for a browser that sends only ``cookie`` as its session."""
    with TestClient(client.app) as browser:  # the same app, an empty cookie jar
        return browser.get("/", headers={"Cookie": f"{SESSION_COOKIE}={cookie}"}, follow_redirects=False).status_code


def test_expired_forged_and_signed_out_sessions_are_refused(client, keys, settings) -> None:
    cookie = sign_in(client, keys["read"])
    session_id, mac = cookie.rsplit(".", 1)
    assert page_with(client, cookie) == 200
    for forged in (f"{session_id}.{'0' * len(mac)}", f"{session_id[:-1]}{'B' if session_id.endswith('A') else 'A'}.{mac}", session_id, ".", "x.y"):
        assert page_with(client, forged) == 303, forged
    engine, factory = db_sessions(settings)
    with factory() as s:
        s.execute(sa.update(WebSession).values(expires_at=utcnow() - timedelta(seconds=1)))
        s.commit()
    engine.dispose()
    assert page_with(client, cookie) == 303
    # signing out deletes the session: the cookie, kept by a thief, no longer works
    fresh = sign_in(client, keys["read"])  # (ends the browser's expired session too)
    assert page_with(client, fresh) == 200
    token = csrf(client.get("/").text)
    assert client.post("/logout", data={"csrf_token": token}, headers=ORIGIN, follow_redirects=False).status_code == 303
    assert SESSION_COOKIE not in client.cookies
    assert count_sessions(settings) == 0
    assert page_with(client, fresh) == 303


def test_expired_sessions_are_purged_at_the_next_sign_in(client, keys, settings) -> None:
    with TestClient(client.app) as other:
        sign_in(other, keys["read"])
    engine, factory = db_sessions(settings)
    with factory() as s:
        s.execute(sa.update(WebSession).values(expires_at=utcnow() - timedelta(seconds=1)))
        s.commit()
    engine.dispose()
    sign_in(client, keys["read"])
    assert count_sessions(settings) == 1


def test_the_scope_is_the_keys_at_each_request(client, keys, seeded) -> None:
    sign_in(client, keys["read"])
    token = csrf(client.get(f"/assets/{seeded['asset']}").text)
    r = client.post(f"/assets/{seeded['asset']}/reports", data={"csrf_token": token}, headers=ORIGIN,
                    follow_redirects=False)
    assert r.status_code == 303 and "scope" in r.headers["location"]


def test_the_secret_is_generated_once_per_data_directory(settings, keys) -> None:
    """Two processes (apps) on one data directory share the generated secret: a session started
    by one is valid on the other. GEARWATCH_SESSION_SECRET, when set, is used instead."""
    with TestClient(create_app(settings)) as one, TestClient(create_app(settings)) as two:
        cookie = sign_in(one, keys["read"])
        assert page_with(two, cookie) == 200
    path = settings.data_dir / SECRET_FILE
    assert path.stat().st_mode & 0o777 == 0o600 and len(path.read_text().strip()) == 64
    other = settings.model_copy(update={"session_secret": SecretStr("s" * 40)})
    with TestClient(create_app(other)) as three:
        assert page_with(three, cookie) == 303  # signed with another secret
        assert page_with(three, sign_in(three, keys["read"])) == 200
    assert path.read_text().strip() != "s" * 40


def _sha256(block: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(block.encode()).digest()).decode() + "'"


def test_every_answer_carries_the_security_headers(client, keys, seeded) -> None:
    anonymous = {"/login": 200, "/static/gearwatch.css": 200, "/healthz": 200, "/api/v1/assets": 401, "/nope": 404}
    for path, status in anonymous.items():
        r = client.get(path, follow_redirects=False)
        assert r.status_code == status, path
        assert r.headers["content-security-policy"] == CSP, path
        assert r.headers["x-frame-options"] == "DENY" and r.headers["referrer-policy"] == "same-origin", path
        assert r.headers["x-content-type-options"] == "nosniff"
    assert "frame-ancestors 'none'" in CSP and "'unsafe-inline'" not in CSP and "script-src 'self';" in CSP
    assert CSP.startswith("default-src 'none'")  # no object, frame or connection; scripts of the site only
    sign_in(client, keys["read"])
    for path in ("/", f"/assets/{seeded['asset']}"):
        r = client.get(path)
        assert r.headers["content-security-policy"] == CSP
        # what the policy forbids is not on the pages: the charts are styled by attributes, and the
        # only scripts are the site's own files and JSON data blocks (no inline script)
        scripts = re.findall(r"<script([^>]*)>", r.text)
        assert all(re.fullmatch(r' src="/static/[\w.-]+\.js" defer', s) or s.startswith(' type="application/json"')
                   for s in scripts), (path, scripts)
        assert " style=" not in r.text and "<style" not in r.text, path
    # a stored report has its own style sheet: allowed by its hash, nothing else inline
    for r in (client.get(f"/reports/{seeded['report']}"),
              client.get(f"/api/v1/reports/{seeded['report']}", headers={**h(keys["read"]), "Accept": "text/html"})):
        assert r.status_code == 200 and r.headers["x-frame-options"] == "DENY"
        blocks = re.findall(r"<style[^>]*>(.*?)</style>", r.text, re.S)
        assert len(blocks) == 1 and " style=" not in r.text and "<script" not in r.text
        policy = r.headers["content-security-policy"]
        assert f"style-src 'self' {_sha256(blocks[0])};" in policy and "'unsafe-inline'" not in policy
    # the API documentation loads Swagger UI from the site itself (no CDN), under a policy of its own
    docs = client.get("/docs")
    policy = docs.headers["content-security-policy"]
    assert docs.status_code == 200 and docs.headers["x-frame-options"] == "DENY"
    assert "script-src 'self';" in policy and "connect-src 'self'" in policy and "http" not in policy
    assets = re.findall(r'(?:src|href)="([^"]+)"', docs.text)
    assert assets and all(a.startswith("/") and not a.startswith("//") for a in assets), assets
    assert "<script>" not in docs.text  # no inline script
    for a in assets:
        r = client.get(a)
        assert r.status_code == 200 and len(r.content) > 100, a
