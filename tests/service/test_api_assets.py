"""The REST API's first slice: health, problem+json errors, API-key scopes, assets."""

from __future__ import annotations

import pytest

from tests.service.helpers import h


def test_health(client) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json()["status"] == "ready"


@pytest.mark.contract
def test_create_asset_contract_and_409(client, keys) -> None:
    r = client.post("/api/v1/assets", json={"name": "wind-1", "preset": "paper-gb2-stage1"}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["name"] == "wind-1" and isinstance(body["id"], int)
    assert body["thresholds_um"] == [5.0, 10.0, 20.0]
    dup = client.post("/api/v1/assets", json={"name": "wind-1", "preset": "paper-gb2-stage1"}, headers=h(keys["write"]))
    assert dup.status_code == 409
    assert dup.headers["content-type"].startswith("application/problem+json")
    assert dup.json()["status"] == 409 and "exists" in dup.json()["detail"]
    gear = {"driver": {"teeth": 28}, "driven": {"teeth": 47}, "normal_module_mm": 3, "helix_angle_deg": 0,
            "face_width_mm": 20, "operating_point": {"speed_rpm": 1500, "torque_nm": 150}}
    r = client.post("/api/v1/assets", json={"name": "spur", "gearbox": gear, "tags": ["lab", "spur"]},
                    headers={"Authorization": f"Bearer {keys['admin']}"})
    assert r.status_code == 201 and r.json()["gearbox"]["driver"]["teeth"] == 28


@pytest.mark.parametrize("method, path, body, needed", [
    ("get", "/api/v1/assets", None, "read"),
    ("get", "/api/v1/assets/1", None, "read"),
    ("post", "/api/v1/assets", {"name": "x", "preset": "paper-gb2-stage1"}, "write"),
    ("patch", "/api/v1/assets/1", {"tags": ["a"]}, "write"),
    ("delete", "/api/v1/assets/1", None, "admin"),
])
def test_scopes(client, keys, method, path, body, needed) -> None:
    client.post("/api/v1/assets", json={"name": "seed", "preset": "paper-gb2-stage1"}, headers=h(keys["admin"]))
    kwargs = {"json": body} if body is not None else {}
    none = getattr(client, method)(path, **kwargs)
    assert none.status_code == 401 and none.headers["content-type"].startswith("application/problem+json")
    bad = getattr(client, method)(path, headers=h("gw_not-a-key"), **kwargs)
    assert bad.status_code == 401
    for lower in ("read", "write")[:("read", "write", "admin").index(needed)]:
        low = getattr(client, method)(path, headers=h(keys[lower]), **kwargs)
        assert low.status_code == 403 and "scope" in low.json()["detail"]
    ok = getattr(client, method)(path, headers=h(keys[needed]), **kwargs)
    assert ok.status_code in (200, 201, 204), ok.text


def test_list_paging_filter_update_delete_and_errors(client, keys) -> None:
    w = h(keys["write"])
    for i in range(5):
        client.post("/api/v1/assets", json={"name": f"a{i}", "preset": "paper-gb2-stage1",
                                            "tags": ["even"] if i % 2 == 0 else []}, headers=w)
    page = client.get("/api/v1/assets?limit=2&offset=1", headers=w).json()
    assert page["count"] == 5 and [a["name"] for a in page["data"]] == ["a1", "a2"]
    assert client.get("/api/v1/assets?tag=even", headers=w).json()["count"] == 3
    aid = page["data"][0]["id"]
    upd = client.patch(f"/api/v1/assets/{aid}", json={"wear_limit_um": 15, "tags": ["x", "x"]}, headers=w)
    assert upd.status_code == 200 and upd.json()["wear_limit_um"] == 15 and upd.json()["tags"] == ["x"]
    for bad, needle in [({"thresholds_um": [10, 5, 20]}, "increasing"), ({"stage": 2}, "stage")]:
        r = client.patch(f"/api/v1/assets/{aid}", json=bad, headers=w)
        assert r.status_code in (400, 422) and needle in r.json()["detail"]
    assert client.delete(f"/api/v1/assets/{aid}", headers=w).status_code == 403  # deleting needs admin
    assert client.delete(f"/api/v1/assets/{aid}", headers=h(keys["admin"])).status_code == 204
    missing = client.get(f"/api/v1/assets/{aid}", headers=w)
    assert missing.status_code == 404 and missing.json()["title"] == "Not found"
    for body, needle in [({"name": "p", "preset": "nope"}, "preset"),
                         ({"name": "p"}, "either preset"),
                         ({"name": "p", "preset": "paper-gb2", "stage": 3}, "stage"),
                         ({"name": "", "preset": "paper-gb2"}, "name"),
                         ({"name": "p", "preset": "paper-gb2", "colour": 1}, "colour")]:
        r = client.post("/api/v1/assets", json=body, headers=w)
        assert r.status_code in (400, 422), body
        assert r.headers["content-type"].startswith("application/problem+json") and needle in r.json()["detail"]
    assert client.get("/no/such/route").headers["content-type"].startswith("application/problem+json")


@pytest.mark.contract
def test_keys_and_db_cli(cli, tmp_path, monkeypatch) -> None:
    import json

    monkeypatch.setenv("GEARWATCH_DATA_DIR", str(tmp_path))
    code, out, err = cli("db", "upgrade")
    assert code == 0 and (tmp_path / "gearwatch.db").exists()
    code, out, err = cli("keys", "create", "--name", "ci", "--scope", "write", "--json")
    created = json.loads(out)
    assert code == 0 and created["name"] == "ci" and created["scope"] == "write" and created["key"].startswith("gw_")
    code, out, err = cli("keys", "create", "--name", "ci", "--scope", "write")
    assert code == 2 and "exists" in err
    code, out, err = cli("keys", "create", "--name", "x", "--scope", "root")
    assert code == 2 and "scope" in err
    code, out, _ = cli("keys", "list", "--json")
    assert json.loads(out)["count"] == 1
    assert cli("keys", "revoke", "ci")[0] == 0
    assert json.loads(cli("keys", "list", "--json")[1])["data"][0]["revoked_at"] is not None
    assert cli("keys", "revoke", "nope")[0] == 2


def test_backend_is_the_selected_one(client, settings) -> None:
    """GEARWATCH_TEST_DATABASE=postgresql runs these tests on PostgreSQL: check they really do."""
    from tests.service.conftest import postgres_wanted

    assert client.app.state.engine.dialect.name == ("postgresql" if postgres_wanted() else "sqlite")


def test_operating_range_defaults_to_nominal_and_is_settable(client, keys) -> None:
    write_headers = h(keys["write"])
    a = client.post("/api/v1/assets", json={"name": "rng", "preset": "paper-gb2-stage1"}, headers=write_headers).json()
    speed, torque = a["operating_range"]["speed_rpm"], a["operating_range"]["torque_nm"]
    assert speed[1] / speed[0] == pytest.approx(3.0) and torque[1] / torque[0] == pytest.approx(3.0)
    r = client.patch(f"/api/v1/assets/{a['id']}", json={"operating_range": {"torque_nm": [100, 900]}},
                     headers=write_headers)
    assert r.status_code == 200, r.text
    assert r.json()["operating_range"] == {"speed_rpm": speed, "torque_nm": [100.0, 900.0]}
    bad = client.patch(f"/api/v1/assets/{a['id']}", json={"operating_range": {"speed_rpm": [300, 100]}},
                       headers=write_headers)
    assert bad.status_code == 422 and "operating_range.speed_rpm" in bad.json()["detail"]
