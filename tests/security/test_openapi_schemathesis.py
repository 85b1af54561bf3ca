"""Schemathesis over the whole OpenAPI document, in-process (ASGI), once with an admin key and once
with none: no server error, no answer outside the documented statuses, content types, headers
and schemas, and no answer holding a traceback or a Python repr; cases that break the schema
(negative mode) are all refused with a 4xx, and methods no route declares are 405 with Allow.

A seeded asset with a record, a report and a schedule makes the cases reach past the 404s: half
of the generated ids of a path are replaced by the seeded ones (the DELETEs run last, so the data
is there for the rest, the deepest paths first, so a record's baseline goes before the record).
The twin curve of the seeded asset is asked at its operating point only (a curve at another point
is a build of ~12 s: its cost rules are tested on their own).

Each operation gets a bounded number of generated cases (``EXAMPLES``, fewer where noted;
derandomized: the same cases every run), without shrinking, so the run stays within its budget; every failure of every operation is collected and
reported together. (Schemathesis' pytest integration is not used: its lazy-fixture loader does not
run under the pytest this project installs; the strategies are driven by hypothesis directly.)"""

from __future__ import annotations

import time

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, given
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from hypothesis import settings as hypothesis_settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (content_type_conformance, negative_data_rejection,
                                               response_headers_conformance, response_schema_conformance,
                                               status_code_conformance, unsupported_method)

from service.app import create_app
from tests.service.helpers import PRESET, h, synthetic_wav, upload

#: ``positive_data_acceptance`` is left out: a multipart upload is refused by design for what its
#: schema cannot say (a file that is no record, a rate that contradicts the file's own), a keyless
#: run is refused by design (401), and bodies have rules across their fields that a JSON schema
#: cannot state (duration_s x fs, alert below danger, cron or interval_s): those 422s name the rule.
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance,
          response_schema_conformance, negative_data_rejection, unsupported_method]
#: what no route declares: answered 405 with Allow, before the key check
UNDECLARED = ("TRACE", "CONNECT", "PROPFIND")
#: cases per operation with the admin key; a report build (figures and a PDF) costs seconds, so
#: its operation gets fewer; without a key every case stops at the key check, so few show it
EXAMPLES = 15
FEWER = {("POST", "/api/v1/assets/{asset_id}/reports"): 5, ("POST", "/api/v1/fleet/reports"): 5}
ANONYMOUS_EXAMPLES = 5
KEY_HEADERS = ("x-api-key", "authorization")
#: what no answer may hold: a traceback, a Python repr of an object
LEAKS = (b"Traceback", b"object at 0x")
#: the whole run (both keys) must stay inside a budget a CI job can afford
BUDGET_S = 180.0


def seed(client: TestClient, key: str) -> dict[str, int]:
    """An asset with a record, a report and a report schedule: their ids by path parameter."""
    a = client.post("/api/v1/assets", json={"name": "seeded", "preset": PRESET}, headers=h(key)).json()
    r = upload(client, key, a["id"], synthetic_wav(2.0, 7), "seeded.wav", recorded_at="2026-11-01T06:00:00Z")
    assert r.status_code == 201, r.text
    report = client.post(f"/api/v1/assets/{a['id']}/reports", headers=h(key)).json()
    schedule = client.post("/api/v1/report-schedules", json={"name": "seeded", "asset_id": a["id"], "interval_s": 3600},
                           headers=h(key)).json()
    return {"asset_id": a["id"], "record_id": r.json()["id"], "report_id": report["id"], "schedule_id": schedule["id"]}


def _aim(case, ids: dict[str, int]) -> None:
    """Half of the generated ids (the even ones) replaced by the seeded ones."""
    params = case.path_parameters or {}
    for name, value in params.items():
        if name in ids and isinstance(value, int) and value % 2 == 0:
            params[name] = ids[name]
    if case.path.endswith("/twin/curve") and params.get("asset_id") == ids["asset_id"] and case.query:
        case.query = {k: v for k, v in case.query.items() if k not in ("speed_rpm", "torque_nm")}


def fuzz(app, key: str | None, ids: dict[str, int],
         mode: GenerationMode = GenerationMode.POSITIVE) -> tuple[list[str], dict[tuple[str, str], set[int]]]:
    """Failures (one line each) and the statuses seen per operation, of cases in ``mode`` (the
    negative ones break the schema: each must be refused with a 4xx)."""
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    failures: list[str] = []
    seen: dict[tuple[str, str], set[int]] = {}
    operations = sorted((result.ok() for result in schema.get_all_operations()),
                        key=lambda op: (op.method == "delete", -len(op.path) if op.method == "delete" else 0))
    for operation in operations:
        label = (operation.method.upper(), operation.path)
        seen[label] = set()

        examples = ANONYMOUS_EXAMPLES if key is None else FEWER.get(label, EXAMPLES)

        @given(case=operation.as_strategy(generation_mode=mode))
        @hypothesis_settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                             phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
        def run(case) -> None:
            # the key travels as the documented header parameters: drop what was generated for them
            headers = {k: v for k, v in (case.headers or {}).items() if k.lower() not in KEY_HEADERS}
            if key is not None:
                headers["X-API-Key"] = key
            case.headers = headers
            _aim(case, ids)
            try:
                response = case.call()
            except Exception as exc:  # the app raised: a 500 the in-process transport re-raises
                failures.append(f"{label[0]} {label[1]} -> server error {type(exc).__name__}: {exc}"[:600])
                return
            seen[label].add(response.status_code)
            if any(leak in response.content for leak in LEAKS):
                failures.append(f"{label[0]} {label[1]} -> {response.status_code} leaks: {response.content[:300]!r}")
            try:
                case.validate_response(response, checks=CHECKS)
            except (Exception, BaseExceptionGroup) as exc:  # collected: every operation is tried
                failures.append(f"{label[0]} {label[1]} -> {response.status_code}: {str(exc).strip()[:600]}")

        try:
            run()
        except Unsatisfiable:  # negative mode, an operation without an input to break (GET /healthz)
            if mode is not GenerationMode.NEGATIVE:
                raise
    return failures, seen


def undeclared_methods(client: TestClient, app, key: str) -> list[str]:
    """Every path of the document with methods no route declares: 405 with Allow."""
    failures = []
    for path in app.openapi()["paths"]:
        url = path.replace("{", "").replace("}", "")  # a made-up id: the method is refused first
        for method in UNDECLARED:
            r = client.request(method, url, headers={"X-API-Key": key})
            if r.status_code != 405 or not r.headers.get("allow"):
                failures.append(f"{method} {path} -> {r.status_code} (Allow: {r.headers.get('allow')!r})")
    return failures


@pytest.mark.contract
def test_schemathesis_with_an_admin_key_and_without_a_key(settings, keys) -> None:
    # a heavy request (a synthetic record of 10^6 h of wear) stops at its budget, inside a case's 10 s
    app = create_app(settings.model_copy(update={"heavy_budget_s": 4.0}))
    with TestClient(app) as client:  # runs the lifespan: the database, the monitor
        ids = seed(client, keys["admin"])
        t0 = time.perf_counter()
        anonymous_failures, anonymous = fuzz(app, None, ids)
        failures, seen = fuzz(app, keys["admin"], ids)
        negative_failures, negative = fuzz(app, keys["admin"], ids, GenerationMode.NEGATIVE)
        failures += negative_failures + fuzz(app, None, ids, GenerationMode.NEGATIVE)[0]
        failures += undeclared_methods(client, app, keys["admin"])
        elapsed = time.perf_counter() - t0
    assert failures + anonymous_failures == [], "\n".join(failures + anonymous_failures)
    assert len(seen) >= 30
    # without a key every /api operation is refused, whatever else is wrong with the request
    assert all(statuses == {401} for (_, path), statuses in anonymous.items() if path.startswith("/api/")), anonymous
    # with the admin key the run gets past the key check everywhere (/metrics has its own guard: a
    # token, or loopback clients only, and the test client is neither)
    assert all(401 not in statuses and 403 not in statuses
               for op, statuses in seen.items() if op != ("GET", "/metrics")), seen
    # the negative cases reached the validation (not only the key check)
    assert sum(422 in statuses for statuses in negative.values()) >= 20, negative
    assert elapsed < BUDGET_S, f"the run took {elapsed:.0f} s"
