"""/metrics discloses asset names and wear, so it needs the Bearer token of
GEARWATCH_METRICS_TOKEN when that is set, and a loopback client when it is not. /docs and
/openapi.json stay open (they hold no data)."""

from __future__ import annotations

import httpx
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from tests.security.access_server import serve
from tests.service.helpers import PRESET, h

TOKEN = "metrics-token-0123456789abcdef"


def _client(settings, host: str, **changes) -> TestClient:
    return TestClient(create_app(settings.model_copy(update=changes)), client=(host, 50000))


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "::ffff:127.0.0.1", "10.0.0.7", "203.0.113.9"])
def test_with_token_only_the_token_opens_it(settings, keys, host) -> None:
    with _client(settings, host, metrics_token=TOKEN) as c:
        c.post("/api/v1/assets", json={"name": "secret-turbine", "preset": PRESET}, headers=h(keys["write"]))
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"},
                        {"X-API-Key": "not-a-key"}, {"Authorization": f"Bearer {TOKEN}x"}):
            r = c.get("/metrics", headers=headers)
            assert r.status_code == 401, (headers, r.status_code)
            assert r.headers["content-type"].startswith("application/problem+json")
            assert "secret-turbine" not in r.text and "GEARWATCH_METRICS_TOKEN" in r.json()["detail"]
            assert r.headers["www-authenticate"].startswith("Bearer")
        ok = c.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 200 and 'asset="secret-turbine"' in ok.text


@pytest.mark.parametrize("host, allowed", [("127.0.0.1", True), ("127.8.9.10", True), ("::1", True),
                                           ("::ffff:127.0.0.1", True), ("10.0.0.7", False), ("::ffff:10.0.0.7", False),
                                           ("2001:db8::1", False), ("testclient", False)])
def test_without_token_loopback_only(settings, keys, host, allowed) -> None:
    with _client(settings, host) as c:
        c.post("/api/v1/assets", json={"name": "secret-turbine", "preset": PRESET}, headers=h(keys["write"]))
        r = c.get("/metrics")
        if allowed:
            assert r.status_code == 200 and 'asset="secret-turbine"' in r.text
        else:
            assert r.status_code == 403 and "secret-turbine" not in r.text
            assert "loopback" in r.json()["detail"] and "GEARWATCH_METRICS_TOKEN" in r.json()["detail"]
        # no data in these: open to anyone
        assert c.get("/openapi.json").status_code == 200 and c.get("/docs").status_code == 200


def test_real_server_over_loopback_and_with_token(tmp_path) -> None:
    """Through the real server. A reverse proxy on the same host connects from loopback but names
    the client in X-Forwarded-For, which uvicorn trusts from 127.0.0.1: that client is refused."""
    with serve(tmp_path / "open") as srv:
        r = httpx.get(f"{srv.url}/metrics")
        assert r.status_code == 200 and "gearwatch_http_request_duration_seconds" in r.text
        proxied = httpx.get(f"{srv.url}/metrics", headers={"X-Forwarded-For": "203.0.113.9"})
        assert proxied.status_code == 403 and "203.0.113.9" in proxied.json()["detail"]
    with serve(tmp_path / "token", metrics_token=TOKEN) as srv:
        assert httpx.get(f"{srv.url}/metrics").status_code == 401
        assert httpx.get(f"{srv.url}/metrics", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200


@pytest.mark.parametrize("host", ["127.0.0.1", "203.0.113.9"])
@pytest.mark.parametrize("token", [None, TOKEN])
def test_a_key_with_a_role_on_the_whole_tree_opens_it_a_key_of_a_site_does_not(settings, keys, sessions, host,
                                                                                  token) -> None:
    """/metrics shows every asset's wear: an object of the whole tree, for a role on "" (a read key
    of the whole tree), not for a key of one site, wherever the request comes from."""
    from service.access.keys import create_key

    with sessions() as s:
        site_admin = create_key(s, "site-admin", "admin", "site-a")
    with _client(settings, host, metrics_token=token) as c:
        c.post("/api/v1/assets", json={"name": "secret-turbine", "preset": PRESET}, headers=h(keys["write"]))
        for key in (keys["read"], keys["admin"]):
            for headers in ({"X-API-Key": key}, {"Authorization": f"Bearer {key}"}):
                r = c.get("/metrics", headers=headers)
                assert r.status_code == 200 and 'asset="secret-turbine"' in r.text, (headers, r.text[:300])
        r = c.get("/metrics", headers={"X-API-Key": site_admin})
        assert r.status_code == 403 and "secret-turbine" not in r.text and "whole tree" in r.json()["detail"], r.text
