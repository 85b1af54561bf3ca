"""The API key is checked before any body is read or validated, and ``/api``
bodies are capped at ``GEARWATCH_MAX_JSON_BYTES``."""

from __future__ import annotations

import json
import threading

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from tests.security.access_server import read_response, serve
from tests.service.helpers import PRESET, h, synthetic_wav, upload

BODY_BYTES = 20 * 1024 * 1024
MEMORY_BUDGET_KIB = 64 * 1024


def _post_raw(srv, path: str, body: bytes, headers: str = "") -> tuple[bytes, OSError | None]:
    """POST ``body`` in full from one thread while another reads the answer (as a client that does
    not wait for the server before sending would)."""
    sock = srv.connect()
    head = (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n{headers}\r\n").encode()
    failed: list[OSError] = []

    def push() -> None:
        try:
            sock.sendall(head + body)
        except OSError as exc:  # the server closed the connection without reading the body
            failed.append(exc)

    sender = threading.Thread(target=push)
    sender.start()
    answer = read_response(sock)
    sender.join(timeout=60)
    sock.close()
    return answer, failed[0] if failed else None


def test_20_mb_body_without_key_is_401_without_memory_growth(tmp_path) -> None:
    body = json.dumps({"name": "x" * BODY_BYTES, "preset": PRESET}).encode()
    with serve(tmp_path) as srv:
        before = srv.rss_kib()
        srv.reset_peak_rss()
        for _ in range(3):
            answer, send_error = _post_raw(srv, "/api/v1/assets", body)
            head, _, payload = answer.partition(b"\r\n\r\n")
            assert head.startswith(b"HTTP/1.1 401 "), head
            assert b"content-type: application/problem+json" in head.lower()
            assert b"connection: close" in head.lower()
            assert json.loads(payload)["status"] == 401
            # the server stopped reading: the client could not deliver its 20 MB
            assert send_error is not None
        peak = srv.rss_kib("VmHWM")
    assert peak - before < MEMORY_BUDGET_KIB, f"resident memory grew by {(peak - before) / 1024:.1f} MiB"


@pytest.fixture
def app_client(settings, keys):
    with TestClient(create_app(settings.model_copy(update={"max_json_bytes": 4096}))) as c:
        yield c


@pytest.mark.parametrize("body, content_type", [
    (b"{not json", "application/json"),
    (b'{"name": 5}', "application/json"),
    (b"name=x", "application/x-www-form-urlencoded"),
    (b"--b\r\nContent-Disposition: form-data; name=\"file\"\r\n\r\nx\r\n--b--\r\n", "multipart/form-data; boundary=b"),
])
def test_no_body_is_validated_before_the_key(app_client, body, content_type) -> None:
    for path in ("/api/v1/assets", "/api/v1/assets/1/records", "/api/v1/keys", "/api/v1/report-schedules"):
        r = app_client.post(path, content=body, headers={"Content-Type": content_type})
        assert r.status_code == 401, (path, r.status_code, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.headers["www-authenticate"].startswith("Bearer")
    bad = app_client.patch("/api/v1/assets/1", content=body, headers={**h("gw_nope"), "Content-Type": content_type})
    assert bad.status_code == 401 and "unknown or revoked" in bad.json()["detail"]


def test_json_body_capped_by_length_and_by_counting(app_client, keys) -> None:
    w = h(keys["write"])
    small = app_client.post("/api/v1/assets", json={"name": "ok", "preset": PRESET, "tags": ["t"] * 100}, headers=w)
    assert small.status_code == 201, small.text
    big = {"name": "big", "preset": PRESET, "tags": ["t" * 100] * 100}  # ~10 kB
    r = app_client.post("/api/v1/assets", json=big, headers=w)
    assert r.status_code == 413 and r.headers["content-type"].startswith("application/problem+json")
    assert "4096-byte limit" in r.json()["detail"] and "GEARWATCH_MAX_JSON_BYTES" in r.json()["detail"]

    def chunks():  # no Content-Length: the cap counts what is read
        data = json.dumps(big).encode()
        for i in range(0, len(data), 1000):
            yield data[i:i + 1000]

    r = app_client.post("/api/v1/assets", content=chunks(), headers={**w, "Content-Type": "application/json"})
    assert r.status_code == 413 and "4096-byte limit" in r.json()["detail"], r.text
    # nothing was created by either, and a body under the cap still works after them
    names = [a["name"] for a in app_client.get("/api/v1/assets", headers=w).json()["data"]]
    assert names == ["ok"]
    patch = app_client.patch(f"/api/v1/assets/{small.json()['id']}", json={"tags": ["x" * 5000]}, headers=w)
    assert patch.status_code == 413


def test_uploads_keep_their_own_limit(app_client, keys) -> None:
    """The record upload streams its body under GEARWATCH_MAX_UPLOAD_BYTES, not the JSON cap."""
    asset = app_client.post("/api/v1/assets", json={"name": "gb", "preset": PRESET}, headers=h(keys["write"])).json()
    data = synthetic_wav(0.0, 0)
    assert len(data) > 4096
    r = upload(app_client, keys["write"], asset["id"], data)
    assert r.status_code == 201, r.text
