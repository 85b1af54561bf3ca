"""The error answers and their documentation: every operation documents the
problem+json answers it can give with the Problem schema, 405 names every allowed method in
``Allow``, each status has one title (every 422 "Unprocessable content"), and no detail carries a
Python repr or a traceback."""

from __future__ import annotations

import pytest

from service.app import create_app
from service.errors import TITLES, public_text
from tests.service.helpers import ORIGIN, csrf, h, upload

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def spec() -> dict:
    return create_app().openapi()


def operations(spec: dict):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield path, method, op


def test_every_error_answer_is_documented_as_a_problem(spec) -> None:
    problem = spec["components"]["schemas"]["Problem"]
    assert set(problem["required"]) == {"type", "title", "status", "detail"}
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    for path, method, op in operations(spec):
        for status, response in op["responses"].items():
            if int(status) >= 400:
                assert response["content"] == {PROBLEM: {"schema": {"$ref": "#/components/schemas/Problem"}}}, \
                    (method, path, status)
                assert response["description"] not in ("", "Validation Error"), (method, path, status)


@pytest.mark.parametrize("method, path, statuses", [
    ("post", "/api/v1/assets/{asset_id}/records", {400, 401, 403, 404, 413, 415, 422, 429}),
    ("post", "/api/v1/assets", {400, 401, 403, 409, 413, 415, 422}),
    ("patch", "/api/v1/assets/{asset_id}", {400, 401, 403, 404, 409, 413, 415, 422}),
    ("get", "/api/v1/assets", {400, 401, 403, 422}),
    ("get", "/api/v1/records/{record_id}", {400, 401, 403, 404, 422}),
    ("post", "/api/v1/report-schedules", {400, 401, 403, 404, 409, 413, 415, 422}),
    ("get", "/api/v1/reports/{report_id}", {400, 401, 403, 404, 406, 422}),
])
def test_the_statuses_each_operation_can_answer(spec, method, path, statuses) -> None:
    documented = {int(s) for s in spec["paths"][path][method]["responses"] if int(s) >= 400}
    assert documented == statuses


def test_every_api_operation_documents_the_key_answers(spec) -> None:
    for path, method, op in operations(spec):
        if path.startswith("/api/") or path == "/metrics":  # /metrics: its token, or loopback only
            assert {"401", "403"} <= set(op["responses"]), (method, path)
        else:
            assert "401" not in op["responses"], (method, path)


@pytest.mark.parametrize("method, path, allow", [
    ("put", "/api/v1/assets", "GET, POST"),
    ("post", "/api/v1/assets/1", "GET, PATCH, DELETE"),
    ("get", "/api/v1/fleet/reports", "POST"),
    ("delete", "/api/v1/fleet/health", "GET"),
])
def test_405_names_every_allowed_method(client, keys, method, path, allow) -> None:
    r = client.request(method.upper(), path, headers=h(keys["admin"]))
    assert r.status_code == 405 and r.headers["allow"] == allow, (r.headers, r.text)
    assert r.headers["content-type"].startswith(PROBLEM) and r.json()["title"] == "Method not allowed"


def test_405_of_a_mount_keeps_its_allow(client) -> None:
    """A form post (Origin and token in order, so the dashboard's guard lets it through) to a static file."""
    token = csrf(client.get("/login").text)
    r = client.post("/static/gearwatch.css", data={"csrf_token": token}, headers=ORIGIN)
    assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD" and r.json()["title"] == "Method not allowed"


def test_one_title_per_status_whatever_raised_it(client, keys, asset) -> None:
    """422 from request validation, from a bad value in the route, from an unreadable record, from
    the twin; 415, 413 and 404 likewise titled by their status."""
    w = keys["write"]
    answers = [
        client.get("/api/v1/assets?limit=0", headers=h(w)),                                   # validation
        client.patch(f"/api/v1/assets/{asset['id']}", json={"name": None}, headers=h(w)),     # route's InvalidInput
        upload(client, w, asset["id"], b"RIFF\x10\x00\x00\x00WAVEjunk" * 4, "r.wav"),          # ingest
        client.patch(f"/api/v1/assets/{asset['id']}", json={"operating_range": {"speed_rpm": [5, 1]}}, headers=h(w)),
        upload(client, w, asset["id"], b"fLaC" + bytes(100), "r.flac"),                        # 415
        client.get("/api/v1/records/424242", headers=h(w)),                                   # 404
    ]
    for r in answers:
        assert r.headers["content-type"].startswith(PROBLEM), r.text
        body = r.json()
        assert body["title"] == TITLES[r.status_code] and body["status"] == r.status_code, body
        assert body["type"] == "about:blank" and body["detail"]
    assert [r.status_code for r in answers] == [422, 422, 422, 422, 415, 404]
    assert {TITLES[422]} == {"Unprocessable content"}


def test_no_detail_carries_a_python_repr(client, keys, asset) -> None:
    """A WAV that libsndfile cannot open: its message names the file object it was given."""
    r = upload(client, keys["write"], asset["id"], b"RIFF\x10\x00\x00\x00WAVEjunk" * 4, "r.wav")
    assert r.status_code == 422 and "object at 0x" not in r.text and "Traceback" not in r.text
    assert "the input" in r.json()["detail"]
    assert public_text("Error opening <_io.BytesIO object at 0x7f3a2b1c0d90>: bad") == "Error opening the input: bad"
    assert public_text("<function f at 0xdeadbeef> and <Foo object at 0x1>") == "the input and the input"
    assert public_text("a < b and c > d at 0x10") == "a < b and c > d at 0x10"
