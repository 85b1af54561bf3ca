"""Authorisation by path: keys and users holding roles on two sites each see and change only
their own site; an asset of the other site, and every object reached through it, is 404.

Every route of the application is enumerated (the API and the dashboard, form posts included):
a route whose URL names an object is called with the other site's objects and must be 404, and
with its own must pass the path check; a route that names none must be listed below as a list
(checked not to show the other site) or as whole-tree, so a new route cannot slip past."""

from __future__ import annotations

import re
from datetime import datetime, timedelta, timezone

import pytest
from fastapi.testclient import TestClient
from starlette.routing import Mount

from db.models import Alarm, AlarmEvent, AlarmRule, Inspection, Record, Report, ReportSchedule, Subscription, User
from service.access.keys import create_key
from service.access.paths import OBJECTS
from service.app import create_app
from service.web.guard import SESSION_COOKIE
from tests.service.helpers import ORIGIN, PRESET, csrf, h

#: routes whose URL names no object, each checked not to disclose the other site (GET) or kept to
#: the caller's paths by what their body names (POST): a route missing here fails the enumeration
LISTS = {("GET", "/api/v1/assets"), ("GET", "/api/v1/fleet/health"), ("GET", "/api/v1/report-schedules"),
         ("GET", "/api/v1/reports"), ("GET", "/api/v1/alarm-rules"), ("GET", "/api/v1/alarms"),
         ("GET", "/api/v1/events"), ("GET", "/api/v1/subscriptions"), ("GET", "/api/v1/keys"),
         ("GET", "/"), ("GET", "/fleet.csv"), ("GET", "/api/v1/audit"), ("GET", "/api/v1/audit.csv"),
         ("GET", "/audit"), ("GET", "/audit.csv"),
         ("POST", "/api/v1/assets"), ("POST", "/api/v1/report-schedules"), ("POST", "/api/v1/alarm-rules"),
         ("POST", "/api/v1/subscriptions"), ("POST", "/api/v1/keys"), ("POST", "/assets/new")}
#: of the whole tree: a role on "" is needed
WHOLE_TREE = {("GET", "/api/v1/agents"), ("GET", "/agents"), ("POST", "/api/v1/fleet/reports")}
#: by name, not by id: checked in their own tests (keys here, agents' heartbeats carry no asset)
BY_NAME = {("DELETE", "/api/v1/keys/{name}"), ("POST", "/api/v1/agents/{name}/heartbeat")}
#: before any principal: health, the sign-in form and the machine-readable documents
OPEN = {("GET", "/healthz"), ("GET", "/readyz"), ("GET", "/metrics"), ("GET", "/openapi.json"),
        ("GET", "/docs"), ("GET", "/login"), ("POST", "/login"), ("POST", "/logout"), ("GET", "/auth/oidc/login"),
        ("GET", "/auth/oidc/callback")}


def app_routes(app) -> list[tuple[str, str]]:
    """(method, path) of every route of the application, included routers and pages too."""
    out = set()

    def walk(routes) -> None:
        for r in routes:
            if hasattr(r, "original_router"):
                walk(r.original_router.routes)
            elif isinstance(r, Mount):
                continue  # the static files
            else:
                out.update((m, r.path) for m in (r.methods or ()) if m != "HEAD")

    walk(app.routes)
    return sorted(out)


def _plant(s, asset_id: int, site: str) -> dict[str, int]:
    """One of each object of an asset (rows as the service leaves them; no file behind the record)."""
    now = datetime.now(timezone.utc)
    record = Record(asset_id=asset_id, recorded_at=now, content_hash=site * 8, blob=f"{site}.wav", filename="r.wav",
                    size_bytes=1, fs_hz=1.0, samples=1, channels=[], read_options={})
    s.add(record)
    s.flush()
    alarm = Alarm(asset_id=asset_id, rule="wear", rule_path="", metric="wear_depth_um", level="alert", state="active",
                  raised_at=now)
    s.add(alarm)
    s.flush()
    s.add(AlarmEvent(alarm_id=alarm.id, asset_id=asset_id, kind="raised", key="raised", at=now, comment=f"at {site}"))
    inspection = Inspection(asset_id=asset_id, inspected_at=now, operating_hours=1.0, max_wear_depth_um=2.0,
                            uncertainty_um=1.0, member="pinion", method="replica", created_by="root")
    report = Report(asset_id=asset_id, period_start=now - timedelta(days=1), period_end=now, summary={}, html="<p/>")
    schedule = ReportSchedule(name=f"daily-{site}", asset_id=asset_id, interval_s=86400, anchor=now, format="html")
    rule = AlarmRule(name=f"rule-{site}", path=site, metric="wear_depth_um", comparison=">", alert=1.0, danger=2.0)
    sub = Subscription(path=site, min_level="alert", channel="email", target=f"ops@{site}.example")
    s.add_all([inspection, report, schedule, rule, sub])
    s.commit()
    return {"asset_id": asset_id, "record_id": record.id, "alarm_id": alarm.id, "inspection_id": inspection.id,
            "report_id": report.id, "schedule_id": schedule.id, "rule_id": rule.id, "subscription_id": sub.id}


@pytest.fixture
def sites(settings, sessions):
    with sessions() as s:
        root = create_key(s, "root", "admin")
        keys = {"site-a": create_key(s, "a-admin", "admin", "site-a/"),
                "site-b": create_key(s, "b-admin", "admin", "site-b")}
        s.add_all([User(issuer="https://idp.example", subject=f"u-{site}", name=f"tech-{site}",
                        grants=[{"path": site, "role": "admin"}]) for site in keys])
        s.commit()
    with TestClient(create_app(settings)) as client:
        objects = {}
        for site in ("site-a", "site-b"):
            r = client.post("/api/v1/assets", json={"name": f"gb-{site}", "preset": PRESET, "path": f"{site}/line-1/m1"},
                            headers=h(root))
            assert r.status_code == 201, r.text
            with sessions() as s:
                objects[site] = _plant(s, r.json()["id"], site)
        yield client, root, keys, objects


def _url(path: str, objects: dict[str, int]) -> str:
    return re.sub(r"\{([^}]+)\}", lambda m: str(objects[m.group(1)]), path)


def _asset_ids(value: object) -> set[int]:
    if isinstance(value, dict):
        return {v for k, v in value.items() if k == "asset_id"} | {i for v in value.values() for i in _asset_ids(v)}
    if isinstance(value, list):
        return {i for v in value for i in _asset_ids(v)}
    return set()


def _mentions(r, site: str, asset_id: int) -> bool:
    """Whether an answer shows something of ``site``: its name in the text (the asset's name and
    path, its rule's, its subscription's target, its event's comment), or its asset's id in JSON."""
    if site in r.text:
        return True
    return r.headers["content-type"].startswith("application/json") and asset_id in _asset_ids(r.json())


def _web_session(client: TestClient, key: str) -> tuple[dict[str, str], str]:
    """A dashboard session of ``key``: its cookie and the CSRF token of its forms."""
    client.cookies.clear()
    token = csrf(client.get("/login").text)
    r = client.post("/login", data={"key": key, "csrf_token": token}, headers=ORIGIN, follow_redirects=False)
    assert r.status_code == 303, r.text
    cookie = {SESSION_COOKIE: client.cookies[SESSION_COOKIE]}
    return cookie, csrf(client.get("/").text)


#: a body that passes the path check and stops before the work (a report is seconds to build)
BODIES = {("POST", "/api/v1/assets/{asset_id}/reports"): {"from": "2026-01-02T00:00:00Z", "to": "2026-01-01T00:00:00Z"}}


def _user_session(client: TestClient, subject: str) -> tuple[dict[str, str], str]:
    """A dashboard session of the user ``subject`` (as the provider's sign-in leaves it)."""
    with client.app.state.sessions() as s:
        user_id = s.query(User.id).filter_by(subject=subject).scalar()
    cookie = {SESSION_COOKIE: client.app.state.web_sessions.start_user(user_id)}
    client.cookies.clear()
    client.cookies.update(cookie)
    page = client.get("/")
    assert f"tech-{subject[2:]}" in page.text
    return cookie, csrf(page.text)


def _call(client: TestClient, method: str, url: str, key: str, web: tuple[dict[str, str], str],
          body: object = None) -> object:
    if url.startswith("/api/"):
        return client.request(method, url, headers=h(key), json=body)
    client.cookies.clear()
    client.cookies.update(web[0])
    if method == "GET":
        return client.get(url, follow_redirects=False)
    return client.post(url, data={"csrf_token": web[1]}, headers=ORIGIN, follow_redirects=False)


def test_every_route_is_classified(settings) -> None:
    """A route is reached by an object id (checked through its asset) or listed here."""
    routes = app_routes(create_app(settings))
    assert len(routes) >= 70
    unlisted = [(m, p) for m, p in routes if not set(re.findall(r"\{([^}]+)\}", p)) & set(OBJECTS)
                and (m, p) not in LISTS | WHOLE_TREE | BY_NAME | OPEN and not p.startswith("/api/v1/keys/id/")]
    assert not unlisted, f"routes without an object id nor a place in the path checks: {unlisted}"


def test_each_site_sees_and_changes_only_its_own(sites) -> None:
    client, _, keys, objects = sites
    # the pages: site-a's user of the identity provider, site-b's key signed in
    webs = {"site-a": _user_session(client, "u-site-a"), "site-b": _web_session(client, keys["site-b"])}
    pairs = (("site-a", "site-b"), ("site-b", "site-a"))
    for me, other in pairs:
        for method, path in sorted(LISTS):
            if method == "GET":
                r = _call(client, method, path, keys[me], webs[me])
                assert r.status_code == 200, (me, path, r.text[:300])
                assert not _mentions(r, other, objects[other]["asset_id"]), (me, path, r.text[:1000])
                assert _mentions(r, me, objects[me]["asset_id"]) or path == "/api/v1/keys", (me, path, r.text[:1000])
    # deletions last, the assets' the very last: every route meets both sites' objects
    routes = sorted((r for r in app_routes(client.app) if set(re.findall(r"\{([^}]+)\}", r[1])) & set(OBJECTS)),
                    key=lambda r: (r[0] == "DELETE", r == ("DELETE", "/api/v1/assets/{asset_id}")))
    for method, path in routes:
        for me, other in pairs:
            body = BODIES.get((method, path))
            theirs = _call(client, method, _url(path, objects[other]), keys[me], webs[me], body)
            assert theirs.status_code == 404, (me, method, path, theirs.status_code, theirs.text[:300])
            if me == "site-b":
                continue  # its own objects pass as site-a's do (one direction keeps the test short)
            mine = _call(client, method, _url(path, objects[me]), keys[me], webs[me], body)
            assert mine.status_code not in (401, 403), (me, method, path, mine.status_code, mine.text[:300])
            assert "has%20scope" not in mine.headers.get("location", ""), (me, method, path)  # a form's refusal
            if mine.status_code == 404:  # a record without a file, say: not the path check's answer
                assert mine.text != theirs.text, (me, method, path)
    assert len(routes) >= 40


def test_nobody_puts_anything_in_the_other_site_or_the_whole_tree(sites) -> None:
    client, root, keys, objects = sites
    a = h(keys["site-a"])
    spec = {"name": "x", "preset": PRESET}
    assert client.post("/api/v1/assets", json=spec | {"path": "site-b/x"}, headers=a).status_code == 403
    assert client.post("/api/v1/assets", json=spec | {"path": "site-a/x"}, headers=a).status_code == 201
    moved = client.patch(f"/api/v1/assets/{objects['site-a']['asset_id']}", json={"path": "site-b/y"}, headers=a)
    assert moved.status_code == 403, moved.text
    rule = {"name": "r", "path": "site-b", "metric": "wear_depth_um", "comparison": ">", "alert": 1, "danger": 2}
    assert client.post("/api/v1/alarm-rules", json=rule, headers=a).status_code == 403
    assert client.post("/api/v1/alarm-rules", json=rule | {"path": ""}, headers=a).status_code == 403
    assert client.post("/api/v1/alarm-rules", json=rule | {"path": "site-a"}, headers=a).status_code == 201
    # a root rule judges site-a's assets: site-a reads it, only a holder of admin on "" changes it
    root_rule = client.post("/api/v1/alarm-rules", json=rule | {"name": "root", "path": ""}, headers=h(root)).json()
    assert client.get(f"/api/v1/alarm-rules/{root_rule['id']}", headers=a).status_code == 200
    assert "root" in {r["name"] for r in client.get("/api/v1/alarm-rules", headers=a).json()["data"]}
    assert client.patch(f"/api/v1/alarm-rules/{root_rule['id']}", json={"enabled": False}, headers=a).status_code == 403
    assert client.delete(f"/api/v1/alarm-rules/{root_rule['id']}", headers=a).status_code == 403
    assert client.delete(f"/api/v1/alarm-rules/{root_rule['id']}", headers=h(root)).status_code == 204
    sub = {"path": "site-b", "channel": "email", "target": "x@site-b.example"}
    assert client.post("/api/v1/subscriptions", json=sub, headers=a).status_code == 403
    schedule = {"name": "s", "asset_id": objects["site-b"]["asset_id"], "interval_s": 86400}
    assert client.post("/api/v1/report-schedules", json=schedule, headers=a).status_code == 404
    assert client.post("/api/v1/fleet/reports", headers=a).status_code == 403
    assert client.get("/api/v1/agents", headers=a).status_code == 403
    assert client.get("/api/v1/agents", headers=h(root)).status_code == 200


def test_keys_grant_no_more_than_their_holder_has(sites, cli, settings, monkeypatch) -> None:
    client, root, keys, _ = sites
    a = h(keys["site-a"])
    assert client.post("/api/v1/keys", json={"name": "k1", "scope": "read", "path": "site-b"}, headers=a).status_code == 403
    assert client.post("/api/v1/keys", json={"name": "k2", "scope": "read"}, headers=a).status_code == 403
    made = client.post("/api/v1/keys", json={"name": "k3", "scope": "write", "path": "site-a/line-1/"}, headers=a)
    assert made.status_code == 201 and made.json()["path"] == "site-a/line-1", made.text
    # the site-a admin sees and revokes only its subtree's keys; b's key is not found
    names = {k["name"] for k in client.get("/api/v1/keys", headers=a).json()["data"]}
    assert names == {"a-admin", "k3"}
    assert client.delete("/api/v1/keys/b-admin", headers=a).status_code == 404
    assert client.delete("/api/v1/keys/k3", headers=a).status_code == 204
    # the narrower key reaches its line only: writes there, nothing elsewhere
    narrow = client.post("/api/v1/keys", json={"name": "k4", "scope": "read", "path": "site-a/line-1"}, headers=a).json()
    assert {x["name"] for x in client.get("/api/v1/assets", headers=h(narrow["key"])).json()["data"]} == {"gb-site-a"}
    # the command line holds the database: it grants anything, on a path given with --path
    monkeypatch.setenv("GEARWATCH_DATABASE_URL", settings.database)
    code, out = cli("keys", "create", "--name", "cli-b", "--scope", "read", "--path", "site-b/", "--json")[:2]
    assert code == 0 and '"path": "site-b"' in out, out
    listed = {k["name"]: k["path"] for k in client.get("/api/v1/keys", headers=h(root)).json()["data"]}
    assert listed["cli-b"] == "site-b" and listed["root"] == ""


def test_a_reader_of_one_site_and_writer_of_another_cannot_write_to_the_first(sites, sessions) -> None:
    """Grants on two subtrees: the scope of a write route is checked on the asset it names, not
    anywhere the principal holds it."""
    client, _, _, objects = sites
    with sessions() as s:
        s.add(User(issuer="https://idp.example", subject="u-mixed", name="mixed",
                   grants=[{"path": "site-a", "role": "write"}, {"path": "site-b", "role": "read"}]))
        s.commit()
        user_id = s.query(User.id).filter_by(subject="u-mixed").scalar()
    client.cookies.set(SESSION_COOKIE, client.app.state.web_sessions.start_user(user_id))
    fleet = client.get("/").text
    token = csrf(fleet)
    assert "You (write scope on site-a, site-b) may view" in fleet  # the page says where the user may act
    b, a = objects["site-b"], objects["site-a"]
    assert client.get(f"/assets/{b['asset_id']}").status_code == 200
    post = {"data": {"csrf_token": token, "comment": "seen"}, "headers": ORIGIN, "follow_redirects": False}
    refused = client.post(f"/alarms/{b['alarm_id']}/ack", **post)
    assert refused.status_code == 303 and "needs%20%27write%27" in refused.headers["location"], refused.headers
    done = client.post(f"/alarms/{a['alarm_id']}/ack", **post)
    assert done.status_code == 303 and "acknowledged" in done.headers["location"], done.headers
    with sessions() as s:
        assert s.get(Alarm, b["alarm_id"]).state == "active" and s.get(Alarm, a["alarm_id"]).state == "acknowledged"


def test_an_admin_of_a_site_reads_the_audit_trail_of_that_site_only(sites) -> None:
    client, root, keys, _ = sites
    every = client.get("/api/v1/audit?limit=1000", headers=h(root)).json()["data"]
    assert {r["path"].split("/")[0] for r in every if r["path"]} == {"site-a", "site-b"}, every
    for me in ("site-a", "site-b"):
        mine = client.get("/api/v1/audit?limit=1000", headers=h(keys[me])).json()["data"]
        assert mine and all(r["path"] is not None and r["path"].startswith(me + "/") for r in mine), mine
        assert len(mine) < len(every)
        csv_rows = client.get("/api/v1/audit.csv", headers=h(keys[me])).text.splitlines()[1:]
        assert len(csv_rows) == len(mine) and not any(("site-b" if me == "site-a" else "site-a") in x for x in csv_rows)
