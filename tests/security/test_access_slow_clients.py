"""Slow clients, against a real ``gearwatch serve``: half-sent headers and a stalled or
trickling body are closed within their timeouts and leave no staging file; a key runs at most
GEARWATCH_MAX_UPLOADS_PER_KEY uploads at once."""

from __future__ import annotations

import socket
import time

import httpx
import pytest

from tests.security.access_server import read_response, serve
from tests.service.helpers import PRESET, h, synthetic_wav

HEADER_TIMEOUT_S = 1.0
BODY_TIMEOUT_S = 1.5
#: what the watchdog's period and a loaded machine may add to a timeout
SLACK_S = 1.5
BOUNDARY = "gw-test-boundary"


@pytest.fixture(scope="module")
def srv(tmp_path_factory, curve_cache):
    with serve(tmp_path_factory.mktemp("slow"), curve_cache, header_timeout_s=HEADER_TIMEOUT_S,
               body_timeout_s=BODY_TIMEOUT_S, max_uploads_per_key=2) as served:
        r = httpx.post(f"{served.url}/api/v1/assets", json={"name": "gb", "preset": PRESET},
                       headers=h(served.keys["write"]))
        assert r.status_code == 201, r.text
        yield served


def multipart(data: bytes) -> bytes:
    return (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"r.wav\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n").encode() + data + f"\r\n--{BOUNDARY}--\r\n".encode()


def start_upload(srv, key: str, body: bytes, send_bytes: int) -> socket.socket:
    """An upload that declares all of ``body`` but sends only its first ``send_bytes``."""
    sock = srv.connect()
    sock.sendall((f"POST /api/v1/assets/1/records HTTP/1.1\r\nHost: 127.0.0.1\r\nX-API-Key: {key}\r\n"
                  f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {len(body)}\r\n\r\n"
                  ).encode() + body[:send_bytes])
    return sock


def closed_after(sock: socket.socket, t0: float) -> tuple[float, bytes]:
    answer = read_response(sock)
    sock.close()
    return time.monotonic() - t0, answer


def wait_for(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


def test_half_sent_headers_are_closed_with_408(srv) -> None:
    sock = srv.connect()
    t0 = time.monotonic()
    sock.sendall(b"POST /api/v1/assets HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Le")
    took, answer = closed_after(sock, t0)
    assert HEADER_TIMEOUT_S * 0.9 < took < HEADER_TIMEOUT_S + SLACK_S, took
    assert answer.startswith(b"HTTP/1.1 408 ")


def test_trickled_headers_are_closed_too(srv) -> None:
    """A byte every 0.2 s keeps no connection alive past the header timeout (slowloris)."""
    sock = srv.connect()
    sock.settimeout(0.2)
    t0 = time.monotonic()
    answer = None
    for byte in b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Padding: " + b"a" * 100:
        try:
            sock.sendall(bytes([byte]))
        except OSError:  # closed (and reset) by the server
            answer = b""
            break
        try:
            answer = sock.recv(65536)  # the 408, or EOF
            break
        except socket.timeout:
            continue
    took = time.monotonic() - t0
    sock.close()
    assert answer is not None and took < HEADER_TIMEOUT_S + SLACK_S, took
    assert answer == b"" or answer.startswith(b"HTTP/1.1 408 ")


def test_stalled_upload_is_closed_and_its_staging_file_removed(srv) -> None:
    body = multipart(synthetic_wav(0.0, 0))
    assert not srv.staged_files()
    sock = start_upload(srv, srv.keys["write"], body, 200_000)
    t0 = time.monotonic()
    assert wait_for(lambda: len(srv.staged_files()) == 1, 1.0)  # being staged while the client stalls
    took, answer = closed_after(sock, t0)
    assert BODY_TIMEOUT_S * 0.9 < took < BODY_TIMEOUT_S + SLACK_S, took
    assert wait_for(lambda: not srv.staged_files(), 2.0), srv.staged_files()
    assert httpx.get(f"{srv.url}/api/v1/assets/1/records", headers=h(srv.keys["read"])).json()["count"] == 0


def test_per_key_upload_cap(srv) -> None:
    """Two uploads of one key under way (cap 2): its third is 429 with Retry-After, another key's
    upload goes through; once the two are gone, the key uploads again."""
    body = multipart(synthetic_wav(0.0, 1))
    records = [synthetic_wav(0.0, 2), synthetic_wav(0.0, 3)]  # made first: the stalled ones time out soon
    stalled = [start_upload(srv, srv.keys["write"], body, 50_000) for _ in range(2)]
    t0 = time.monotonic()
    assert wait_for(lambda: len(srv.staged_files()) == 2, 1.0)
    files = {"file": ("r.wav", records[0])}
    third = httpx.post(f"{srv.url}/api/v1/assets/1/records", files=files, headers=h(srv.keys["write"]), timeout=60)
    assert third.status_code == 429 and third.headers["retry-after"].isdigit(), third.text
    assert "GEARWATCH_MAX_UPLOADS_PER_KEY" in third.json()["detail"] and "write-key" in third.json()["detail"]
    assert time.monotonic() - t0 < BODY_TIMEOUT_S  # the two were still under way
    other = httpx.post(f"{srv.url}/api/v1/assets/1/records", files=files, headers=h(srv.keys["admin"]), timeout=120)
    assert other.status_code == 201, other.text
    for sock in stalled:
        closed_after(sock, t0)
    assert wait_for(lambda: not srv.staged_files(), 2.0)
    files = {"file": ("r.wav", records[1])}
    again = httpx.post(f"{srv.url}/api/v1/assets/1/records", files=files, headers=h(srv.keys["write"]), timeout=120)
    assert again.status_code == 201, again.text


@pytest.mark.slow
def test_trickling_body_is_closed_by_the_rate_floor(srv) -> None:
    """500 B every 0.25 s (2 kB/s) defeats the between-chunks timeout but not the 10 kB/s floor
    after the first 10 s of the body."""
    body = multipart(synthetic_wav(0.0, 4))
    sock = start_upload(srv, srv.keys["write"], body, 1000)
    t0 = time.monotonic()
    sent = 1000
    sock.settimeout(0.25)
    closed_at = None
    while time.monotonic() - t0 < 20:
        try:
            sock.sendall(body[sent:sent + 500])
            sent += 500
            if sock.recv(65536) == b"":
                closed_at = time.monotonic() - t0
                break
        except socket.timeout:
            continue
        except OSError:
            closed_at = time.monotonic() - t0
            break
    sock.close()
    assert closed_at is not None and 10 <= closed_at < 10 + SLACK_S + 1, closed_at
    assert wait_for(lambda: not srv.staged_files(), 2.0)
