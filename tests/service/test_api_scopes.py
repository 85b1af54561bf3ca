"""Every /api route needs a key of the right scope: no key or a bad key -> 401, a key of a lower
scope -> 403, all as problem+json. The scope each route needs is pinned here."""

from __future__ import annotations

import re

import pytest

from service.app import create_app
from tests.service.helpers import h

#: (method, path) -> scope; GET is read and everything else write unless listed here.
READ_POSTS = {("POST", "/api/v1/assets/{asset_id}/twin/synthetic")}
#: deleting data and managing keys needs admin
ADMIN = {("DELETE", "/api/v1/assets/{asset_id}"), ("DELETE", "/api/v1/records/{record_id}"),
         ("DELETE", "/api/v1/report-schedules/{schedule_id}"), ("POST", "/api/v1/keys"), ("GET", "/api/v1/keys"),
         ("DELETE", "/api/v1/keys/{name}"), ("DELETE", "/api/v1/keys/id/{key_id}"),
         # changing alarm rules needs admin too
         ("POST", "/api/v1/alarm-rules"), ("PATCH", "/api/v1/alarm-rules/{rule_id}"),
         ("DELETE", "/api/v1/alarm-rules/{rule_id}"),
         # notification subscriptions carry targets and secrets: admin only, reading too
         ("POST", "/api/v1/subscriptions"), ("GET", "/api/v1/subscriptions"),
         ("GET", "/api/v1/subscriptions/{subscription_id}"), ("DELETE", "/api/v1/subscriptions/{subscription_id}"),
         ("GET", "/api/v1/subscriptions/{subscription_id}/deliveries"),
         # inspections (measured wear that updates the twin) are changed only by admin keys
         ("POST", "/api/v1/assets/{asset_id}/inspections"),
         ("PATCH", "/api/v1/assets/{asset_id}/inspections/{inspection_id}"),
         ("DELETE", "/api/v1/assets/{asset_id}/inspections/{inspection_id}"),
         # a rebuild of a failed twin curve takes a build slot for minutes: admin only
         ("POST", "/api/v1/assets/{asset_id}/twin/rebuild"),
         # the audit trail names every key's and user's changes: admin only
         ("GET", "/api/v1/audit"), ("GET", "/api/v1/audit.csv")}
SCOPES = ("read", "write", "admin")


def api_routes() -> list[tuple[str, str]]:
    paths = create_app().openapi()["paths"]
    return sorted((method.upper(), path) for path, ops in paths.items() if path.startswith("/api/") for method in ops)


def needed(method: str, path: str) -> str:
    if (method, path) in ADMIN:
        return "admin"
    return "read" if method == "GET" or (method, path) in READ_POSTS else "write"


def test_every_route_is_listed_and_guarded() -> None:
    routes = api_routes()
    assert len(routes) >= 30
    assert ("POST", "/api/v1/assets/{asset_id}/records") in routes and ("GET", "/api/v1/fleet/health") in routes
    assert ADMIN <= set(routes)


@pytest.mark.contract
@pytest.mark.parametrize("method, path", api_routes())
def test_scope_of_every_route(client, keys, method, path) -> None:
    url = re.sub(r"\{[^}]+\}", "1", path)
    call = getattr(client, method.lower())
    for headers in ({}, h("gw_not-a-key"), {"Authorization": "Bearer gw_not-a-key"}):
        r = call(url, headers=headers)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["content-type"].startswith("application/problem+json") and r.json()["status"] == 401
    scope = needed(method, path)
    for lower in SCOPES[:SCOPES.index(scope)]:
        low = call(url, headers=h(keys[lower]))
        assert low.status_code == 403 and "scope" in low.json()["detail"], (method, path, lower)
    ok = call(url, headers=h(keys[scope]))
    assert ok.status_code not in (401, 403), (method, path, ok.text)
    admin = call(url, headers={"Authorization": f"Bearer {keys['admin']}"})
    assert admin.status_code not in (401, 403)


def test_revoked_key_is_refused(client, keys, settings, cli, monkeypatch) -> None:
    monkeypatch.setenv("GEARWATCH_DATABASE_URL", settings.database)
    assert client.get("/api/v1/assets", headers=h(keys["read"])).status_code == 200
    assert cli("keys", "revoke", "read-key")[0] == 0
    r = client.get("/api/v1/assets", headers=h(keys["read"]))
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
