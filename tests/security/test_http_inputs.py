"""Integers of paths, queries and bodies beyond the databases' integer columns:
each was a 500 from an overflow inside the driver (SQLite at 2^63:
``/api/v1/assets/9223372036854775808/records``, ``/api/v1/report-schedules?offset=18446744073709551616``;
PostgreSQL's INTEGER already at 2^31); now a 422 naming the parameter, on both databases. Every
integer parameter of every route is bounded, so a route added later without the bound fails here."""

from __future__ import annotations

import re

import pytest

from service.web import pages as web
from service.app import create_app
from service.params import DB_INT_MAX
from tests.service.helpers import h

TOO_BIG = DB_INT_MAX + 1
HUGE = 2**64


def integer_parameters() -> list[tuple[str, str, str, str]]:
    """(method, path, location, name) of every integer path and query parameter of the API."""
    spec = create_app().openapi()
    out = []
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            for p in op.get("parameters", []):
                schema = p["schema"]
                types = [schema] + schema.get("anyOf", [])
                if any(t.get("type") == "integer" for t in types):
                    out.append((method.upper(), path, p["in"], p["name"]))
    return out


def _url(path: str, value: int | None = None, target: str | None = None) -> str:
    return re.sub(r"\{([^}]+)\}", lambda m: str(value if m.group(1) == target else 1), path)


def test_every_integer_parameter_is_bounded_to_the_columns() -> None:
    spec = create_app().openapi()
    params = integer_parameters()
    assert len(params) >= 30
    for method, path, where, name in params:
        op = spec["paths"][path][method.lower()]
        schema = next(p["schema"] for p in op["parameters"] if p["name"] == name)
        bounded = [t for t in [schema] + schema.get("anyOf", []) if t.get("type") == "integer"]
        assert all(t.get("maximum", TOO_BIG) <= DB_INT_MAX and t.get("minimum", -TOO_BIG - 1) >= -TOO_BIG
                   for t in bounded), (method, path, name, schema)
    # the dashboard's routes, outside the document, take the same type
    for route in web.router.routes:
        for param in route.dependant.path_params + route.dependant.query_params:
            if param.field_info.annotation is int:
                assert {type(m).__name__ for m in param.field_info.metadata} >= {"Ge", "Le"}, (route.path, param.name)


@pytest.mark.parametrize("method, path, where, name", integer_parameters())
def test_a_too_large_integer_is_a_422_naming_it(client, keys, method, path, where, name) -> None:
    for value in (TOO_BIG, 2**63, HUGE, -TOO_BIG - 1):
        if where == "path":
            url, params = _url(path, value, name), {}
        else:
            url, params = _url(path), {name: str(value)}
        r = client.request(method, url, params=params, headers=h(keys["admin"]))
        assert r.status_code == 422, (method, url, params, r.status_code, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert f"{where}.{name}" in r.json()["detail"], r.json()


def test_the_largest_id_is_taken(client, keys) -> None:
    """The bound is the columns', not lower: 2^31 - 1 is a valid id that names nothing."""
    for url in (f"/api/v1/assets/{DB_INT_MAX}/records", f"/api/v1/records/{DB_INT_MAX}"):
        r = client.get(url, headers=h(keys["read"]))
        assert r.status_code == 404, r.text
    r = client.get("/api/v1/report-schedules", params={"offset": DB_INT_MAX}, headers=h(keys["read"]))
    assert r.status_code == 200 and r.json()["data"] == []


def test_the_issue_reproducers(client, keys) -> None:
    r = client.get("/api/v1/assets/9223372036854775808/records", headers=h(keys["read"]))
    assert r.status_code == 422 and "path.asset_id" in r.json()["detail"]
    r = client.get("/api/v1/report-schedules?offset=18446744073709551616", headers=h(keys["read"]))
    assert r.status_code == 422 and "query.offset" in r.json()["detail"]


def test_body_ids_and_counts_are_bounded(client, keys) -> None:
    for body, field in (({"name": "s", "asset_id": TOO_BIG, "interval_s": 3600}, "asset_id"),
                        ({"name": "s", "interval_s": TOO_BIG}, "interval_s")):
        r = client.post("/api/v1/report-schedules", json=body, headers=h(keys["write"]))
        assert r.status_code == 422 and f"body.{field}" in r.json()["detail"], r.text
    r = client.post("/api/v1/assets", json={"name": "a", "preset": "paper-gb2-stage1", "stage": TOO_BIG},
                    headers=h(keys["write"]))
    assert r.status_code == 422 and "body.stage" in r.json()["detail"]


@pytest.mark.parametrize("url, name", [(f"/assets/{TOO_BIG}", "path.asset_id"), (f"/assets/1?page={HUGE}", "query.page"),
                                       (f"/reports/{TOO_BIG}", "path.report_id"),
                                       (f"/reports/{TOO_BIG}/pdf", "path.report_id")])
def test_dashboard_pages_bound_their_integers(client, keys, url, name) -> None:
    r = client.get(url, headers=h(keys["read"]))
    assert r.status_code == 422 and name in r.json()["detail"], r.text
