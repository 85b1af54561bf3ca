"""The access matrix: every /api route by every kind of key (none, unknown, revoked, read, write,
admin), the admin routes (deletes, key management) included; the key API and the CLI share one
store."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from tests.service.helpers import PRESET, h
from tests.service.test_api_scopes import ADMIN, SCOPES, api_routes, needed

NEW_ADMIN_ROUTES = {("POST", "/api/v1/keys"), ("GET", "/api/v1/keys"), ("DELETE", "/api/v1/keys/{name}"),
                    ("DELETE", "/api/v1/keys/id/{key_id}"),
                    ("DELETE", "/api/v1/assets/{asset_id}"), ("DELETE", "/api/v1/records/{record_id}"),
                    ("DELETE", "/api/v1/report-schedules/{schedule_id}"),
                    # changing alarm rules needs admin too
                    ("POST", "/api/v1/alarm-rules"), ("PATCH", "/api/v1/alarm-rules/{rule_id}"),
                    ("DELETE", "/api/v1/alarm-rules/{rule_id}"),
                    # notification subscriptions carry targets and secrets: admin only, reading too
                    ("POST", "/api/v1/subscriptions"), ("GET", "/api/v1/subscriptions"),
                    ("GET", "/api/v1/subscriptions/{subscription_id}"), ("DELETE", "/api/v1/subscriptions/{subscription_id}"),
                    ("GET", "/api/v1/subscriptions/{subscription_id}/deliveries"),
                    # changing inspections (measured wear that updates the twin)
                    ("POST", "/api/v1/assets/{asset_id}/inspections"),
                    ("PATCH", "/api/v1/assets/{asset_id}/inspections/{inspection_id}"),
                    ("DELETE", "/api/v1/assets/{asset_id}/inspections/{inspection_id}"),
                    # a rebuild of a twin curve whose build failed (a build is minutes of a core)
                    ("POST", "/api/v1/assets/{asset_id}/twin/rebuild"),
                    # the audit trail names every caller's changes
                    ("GET", "/api/v1/audit"), ("GET", "/api/v1/audit.csv")}


@pytest.fixture
def client(settings, keys):
    with TestClient(create_app(settings)) as c:
        c.post("/api/v1/keys", json={"name": "gone", "scope": "admin"}, headers=h(keys["admin"]))
        yield c


def test_admin_routes_are_the_deletes_and_key_management() -> None:
    assert ADMIN == NEW_ADMIN_ROUTES
    assert {r for r in api_routes() if needed(*r) == "admin"} == NEW_ADMIN_ROUTES


def test_matrix(client, keys) -> None:
    """One call per route and kind of key: the answer is 401, 403 or admitted exactly as the
    route's scope says (admitted: any status but 401/403, since the path ids may not exist)."""
    revoked = client.post("/api/v1/keys", json={"name": "revoked", "scope": "admin"}, headers=h(keys["admin"])).json()
    assert client.delete("/api/v1/keys/revoked", headers=h(keys["admin"])).status_code == 204
    callers = {"none": {}, "unknown": h("gw_unknown"), "revoked": h(revoked["key"]),
               **{scope: h(keys[scope]) for scope in SCOPES}}
    cells = 0
    for method, path in api_routes():
        url = re.sub(r"\{[^}]+\}", "999", path)
        want = needed(method, path)
        for who, headers in callers.items():
            if (method, path) == ("DELETE", "/api/v1/keys/{name}") and who == "admin":
                url = "/api/v1/keys/gone"  # one that exists, and is not the caller's own key
            r = client.request(method, url, headers=headers)
            if who in ("none", "unknown", "revoked"):
                expected = {401}
            elif SCOPES.index(who) < SCOPES.index(want):
                expected = {403}
            else:
                expected = None
            if expected is None:
                assert r.status_code not in (401, 403), (method, path, who, r.text)
            else:
                assert r.status_code in expected, (method, path, who, r.status_code, r.text)
                assert r.headers["content-type"].startswith("application/problem+json")
                if r.status_code == 403:
                    assert f"needs {want!r}" in r.json()["detail"], r.text
            cells += 1
    assert cells == 6 * len(api_routes()) >= 6 * 33


def test_write_key_cannot_delete_but_admin_can(client, keys) -> None:
    aid = client.post("/api/v1/assets", json={"name": "gb", "preset": PRESET}, headers=h(keys["write"])).json()["id"]
    sid = client.post("/api/v1/report-schedules", json={"name": "s", "interval_s": 3600},
                      headers=h(keys["write"])).json()["id"]
    for url in (f"/api/v1/assets/{aid}", f"/api/v1/report-schedules/{sid}"):
        r = client.delete(url, headers=h(keys["write"]))
        assert r.status_code == 403 and "'admin'" in r.json()["detail"]
        assert client.get(url, headers=h(keys["read"])).status_code == 200  # still there
        assert client.delete(url, headers=h(keys["admin"])).status_code == 204
        assert client.get(url, headers=h(keys["read"])).status_code == 404


def test_key_api_create_list_revoke_and_the_cli_agrees(client, keys, settings, cli, monkeypatch) -> None:
    admin = h(keys["admin"])
    made = client.post("/api/v1/keys", json={"name": "ci", "scope": "write"}, headers=admin)
    assert made.status_code == 201
    body = made.json()
    assert body["name"] == "ci" and body["scope"] == "write" and body["key"].startswith("gw_")
    assert body["revoked_at"] is None and body["created_at"]
    # the key works at its scope, and only there
    assert client.post("/api/v1/assets", json={"name": "by-ci", "preset": PRESET}, headers=h(body["key"])).status_code == 201
    assert client.get("/api/v1/keys", headers=h(body["key"])).status_code == 403
    # the list shows names and scopes, never a key or its hash
    listed = client.get("/api/v1/keys", headers=admin)
    assert listed.status_code == 200
    data = listed.json()["data"]
    assert {k["name"] for k in data} >= {"read-key", "write-key", "admin-key", "ci"}
    assert listed.json()["count"] == len(data)
    assert body["key"] not in listed.text and all(set(k) == {"id", "name", "scope", "path", "created_at", "revoked_at"} for k in data)
    # the CLI sees the same store
    monkeypatch.setenv("GEARWATCH_DATABASE_URL", settings.database)
    code, out, err = cli("keys", "list", "--json")
    assert code == 0 and "ci" in out
    code, out, _ = cli("keys", "create", "--name", "from-cli", "--scope", "read", "--json")
    assert code == 0
    assert "from-cli" in {k["name"] for k in client.get("/api/v1/keys", headers=admin).json()["data"]}
    # revoking on the API refuses the key at once; revoking again is a no-op; unknown is 404
    assert client.delete("/api/v1/keys/ci", headers=admin).status_code == 204
    r = client.get("/api/v1/assets", headers=h(body["key"]))
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    assert client.delete("/api/v1/keys/ci", headers=admin).status_code == 204
    assert next(k for k in client.get("/api/v1/keys", headers=admin).json()["data"] if k["name"] == "ci")["revoked_at"]
    missing = client.delete("/api/v1/keys/nobody", headers=admin)
    assert missing.status_code == 404 and "nobody" in missing.json()["detail"]


@pytest.mark.parametrize("body, status, words", [
    ({"name": "ci", "scope": "root"}, 422, "scope"),
    ({"name": "", "scope": "read"}, 422, "name"),
    ({"name": "x" * 201, "scope": "read"}, 422, "name"),
    ({"name": "ci"}, 422, "scope"),
    ({"name": "ci", "scope": "read", "key": "gw_mine"}, 422, "key"),
    ({"name": "admin-key", "scope": "read"}, 409, "exists already"),
])
def test_key_api_rejections(client, keys, body, status, words) -> None:
    r = client.post("/api/v1/keys", json=body, headers=h(keys["admin"]))
    assert r.status_code == status and words in r.json()["detail"], r.text
    assert r.headers["content-type"].startswith("application/problem+json")
