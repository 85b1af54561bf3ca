"""A read key cannot make the service build twin curves (CPU and a database row each); operating
points must lie inside the asset's operating range; builds are bounded. An asset's nominal curve is
built in the background when the asset is created (here from the shared cache, at once)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from db.models import TwinCurveRow
from service.records.documents import service_sessions
from db.session import make_engine
from service.app import create_app
from service.slots import Slots
from service.analysis.twin_views import resolve
from tests.service.helpers import PRESET, h, synthetic_wav, upload

NOMINAL_RPM = resolve(PRESET).op.speed_rpm
NOMINAL_NM = resolve(PRESET).op.torque_nm


@pytest.fixture
def client(settings, keys):
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def aid(client, keys) -> int:
    r = client.post("/api/v1/assets", json={"name": "gb", "preset": PRESET}, headers=h(keys["write"]))
    aid = r.json()["id"]
    deadline = time.monotonic() + 120
    while client.get(f"/api/v1/assets/{aid}", headers=h(keys["read"])).json()["twin"]["status"] != "ready":
        assert time.monotonic() < deadline, "the nominal curve was not ready in 120 s"
        time.sleep(0.1)
    return aid


def curve_rows(settings) -> int:
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        n = s.scalar(select(func.count(TwinCurveRow.id)))
    engine.dispose()
    return int(n or 0)


def test_read_key_gets_cached_curves_only(client, keys, aid, settings) -> None:
    url = f"/api/v1/assets/{aid}/twin/curve"
    stored = curve_rows(settings)
    assert stored == 1  # the nominal curve, built when the asset was created
    cached = client.get(url, headers=h(keys["read"]))
    assert cached.status_code == 200
    # a point on the same 1 % grid step is the same curve: cached too
    near = client.get(url, params={"speed_rpm": NOMINAL_RPM * 1.002}, headers=h(keys["read"]))
    assert near.status_code == 200 and near.json()["input_hash"] == cached.json()["input_hash"]
    # another point in range is not built yet: a read key is refused, nothing is built or stored
    other = client.get(url, params={"speed_rpm": NOMINAL_RPM * 1.2}, headers=h(keys["read"]))
    assert other.status_code == 403 and other.headers["content-type"].startswith("application/problem+json")
    assert "'write'" in other.json()["detail"] and "not built" in other.json()["detail"]
    assert curve_rows(settings) == stored


def test_write_key_builds_a_curve_the_database_lost(settings, keys, aid) -> None:
    """A curve the database no longer holds (its row deleted) is built again for a write key, from the
    disk cache here, stored, and answered: the request's own build path, not the background one."""
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        s.query(TwinCurveRow).delete()
        s.commit()
    engine.dispose()
    with TestClient(create_app(settings)) as fresh:  # a new process's memory: nothing held
        url = f"/api/v1/assets/{aid}/twin/curve"
        assert fresh.get(url, headers=h(keys["read"])).status_code == 403
        built = fresh.get(url, headers=h(keys["write"]))
        assert built.status_code == 200, built.text
        assert curve_rows(settings) == 1
        again = fresh.get(url, headers=h(keys["read"]))
        assert again.status_code == 200 and again.json()["input_hash"] == built.json()["input_hash"]


@pytest.mark.parametrize("params, words", [
    ({"speed_rpm": NOMINAL_RPM * 0.49}, "speed_rpm="),
    ({"speed_rpm": NOMINAL_RPM * 1.51}, "speed_rpm="),
    ({"torque_nm": NOMINAL_NM * 1.6}, "torque_nm="),
    ({"torque_nm": NOMINAL_NM * 0.2, "speed_rpm": NOMINAL_RPM}, "torque_nm="),
])
def test_curve_outside_the_operating_range_is_422(client, keys, aid, settings, params, words) -> None:
    for scope in ("read", "write", "admin"):
        r = client.get(f"/api/v1/assets/{aid}/twin/curve", params=params, headers=h(keys[scope]))
        assert r.status_code == 422, (scope, r.text)
        detail = r.json()["detail"]
        assert words in detail and "operating range" in detail
    assert curve_rows(settings) == 1  # the nominal only


def test_the_asset_range_decides(client, keys, aid, settings) -> None:
    """A range set on the asset excluding the nominal point: the default curve request is 422 too."""
    w = h(keys["write"])
    r = client.patch(f"/api/v1/assets/{aid}", json={"operating_range": {"speed_rpm": [NOMINAL_RPM * 1.1,
                                                                                       NOMINAL_RPM * 1.3]}}, headers=w)
    assert r.status_code == 200, r.text
    refused = client.get(f"/api/v1/assets/{aid}/twin/curve", headers=w)
    assert refused.status_code == 422 and f"[{NOMINAL_RPM * 1.1:g}, {NOMINAL_RPM * 1.3:g}]" in refused.json()["detail"]
    assert curve_rows(settings) == 1  # the nominal, from before the change


def test_upload_outside_the_range_is_stored_without_a_curve(client, keys, aid, settings) -> None:
    w = keys["write"]
    r = upload(client, w, aid, synthetic_wav(2.0, 3), speed_rpm=NOMINAL_RPM * 1.8)
    assert r.status_code == 201, r.text
    body = r.json()
    wear = body["analysis"]["wear"]
    assert set(wear) == {"depth_um", "state", "reason_code", "reason"}
    assert wear["depth_um"] is None and wear["state"] == "no_model" and wear["reason_code"] == "no_curve"
    assert "speed_rpm=" in wear["reason"] and "operating range" in wear["reason"]
    assert body["analysis"]["mesh"]["found"] is not None and body["analysis"]["harmonics"]  # measured all the same
    assert body["analysis_meta"]["curve_hash"] is None and body["wear_depth_um"] is None
    assert curve_rows(settings) == 1  # no build beyond the nominal
    # stored: listed, and in the trend without a depth
    assert client.get(f"/api/v1/records/{body['id']}", headers=h(keys["read"])).json()["analysis"]["wear"] == wear
    listed = client.get(f"/api/v1/assets/{aid}/records", headers=h(keys["read"])).json()
    assert listed["count"] == 1 and listed["data"][0]["state"] == "no_model"
    metrics = client.get(f"/api/v1/assets/{aid}/metrics", headers=h(keys["read"])).json()["data"]
    assert "rms" in metrics and "wear_depth_um" not in metrics
    # a baseline needs a curve: refused, nothing stored
    base = upload(client, w, aid, synthetic_wav(0.0, 4), speed_rpm=NOMINAL_RPM * 1.8, baseline_depth_um=0)
    assert base.status_code == 422 and "baseline" in base.json()["detail"] and "operating range" in base.json()["detail"]
    assert client.get(f"/api/v1/assets/{aid}/records", headers=h(keys["read"])).json()["count"] == 1
    assert not list((settings.data_dir / "blobs" / ".staging").glob("*"))


def test_estimates_follow_the_current_range(client, keys, aid) -> None:
    """A range narrowed after the uploads: a re-estimate turns their estimates into no_curve, and
    such a record cannot be made a baseline."""
    w, rd = h(keys["write"]), h(keys["read"])
    ids = [upload(client, keys["write"], aid, synthetic_wav(d, 6 + i)).json()["id"] for i, d in enumerate((0.0, 4.0))]
    assert client.get(f"/api/v1/records/{ids[1]}", headers=rd).json()["analysis"]["wear"]["depth_um"] is not None
    narrowed = {"operating_range": {"speed_rpm": [NOMINAL_RPM * 1.1, NOMINAL_RPM * 1.4]}}
    assert client.patch(f"/api/v1/assets/{aid}", json=narrowed, headers=w).status_code == 200
    refused = client.put(f"/api/v1/records/{ids[0]}/baseline", json={"depth_um": 0}, headers=w)
    assert refused.status_code == 422 and "operating range" in refused.json()["detail"]
    assert client.delete(f"/api/v1/assets/{aid}/baselines", headers=w).json()["reestimated"] == 2
    for rid in ids:
        wear = client.get(f"/api/v1/records/{rid}", headers=rd).json()["analysis"]["wear"]
        assert wear["state"] == "no_model" and wear["reason_code"] == "no_curve" and wear["depth_um"] is None
    assert client.get(f"/api/v1/assets/{aid}/baselines", headers=rd).json()["count"] == 0


def test_builds_are_bounded(client, keys, aid, settings) -> None:
    """With every build slot taken (here by this process; another API process takes the same lock
    files), a request that needs a build is 503 with Retry-After, an upload too, and nothing stays."""
    slots = Slots(settings.data_dir / "locks" / "curve-builds", settings.max_curve_builds)
    assert settings.max_curve_builds == 2
    with slots.hold() as first, slots.hold() as second:
        assert (first, second) == (0, 1)
        other = {"speed_rpm": NOMINAL_RPM * 1.2}  # in range, its curve not built
        busy = client.get(f"/api/v1/assets/{aid}/twin/curve", params=other, headers=h(keys["write"]))
        assert busy.status_code == 503 and busy.headers["retry-after"] == "15", busy.text
        assert "GEARWATCH_MAX_CURVE_BUILDS" in busy.json()["detail"]
        # an upload never waits for a build: stored without a depth while its curve waits for a slot
        up = upload(client, keys["write"], aid, synthetic_wav(0.0, 5), **other)
        assert up.status_code == 201, up.text
        assert up.json()["analysis"]["wear"]["reason_code"] == "curve_building"
        assert curve_rows(settings) == 1
        assert not list((settings.data_dir / "blobs" / ".staging").glob("*"))
