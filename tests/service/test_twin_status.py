"""An accepted asset's twin curve builds in the background (``twin.status`` building -> ready,
failed with its reason and remembered), uploads never wait for it (a missing fs is a 422 at once;
a record analysed meanwhile is ``curve_building`` and gets its depth when the curve is ready), the
rebuild endpoint is for admin keys, and a gearbox the twin cannot model is refused at creation.

The builds here are stand-ins (``tests/service/twin_fakes.py``) in the real spawned build process:
the paper's curve from the shared cache once a gate file appears, or a build that never ends. The
asset is the paper's gearbox over a torque range of its own, so its curve key is not in the cache."""

from __future__ import annotations

import time

import pytest

from tests.service import twin_fakes
from tests.service.helpers import PRESET, h, synthetic_wav, upload

#: a torque range of its own: a curve key the shared cache does not hold
OWN_RANGE = {"torque_nm": [300.0, 650.0]}


def _asset(client, keys, name="own-range"):
    r = client.post("/api/v1/assets", json={"name": name, "preset": PRESET, "operating_range": OWN_RANGE},
                    headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    return r.json()


def _wait_twin(client, keys, asset_id, status, timeout_s=90.0):
    deadline = time.monotonic() + timeout_s
    while True:
        twin = client.get(f"/api/v1/assets/{asset_id}", headers=h(keys["read"])).json()["twin"]
        if twin["status"] == status:
            return twin
        assert time.monotonic() < deadline, f"twin.status stayed {twin}"
        time.sleep(0.1)


@pytest.fixture
def gated(client, tmp_path, monkeypatch):
    gate = tmp_path / "gate"
    monkeypatch.setenv(twin_fakes.GATE_ENV, str(gate))
    client.app.state.monitor.builds.build = twin_fakes.gated_paper_curve
    return gate


def test_upload_while_the_curve_builds_is_stored_then_gets_its_depth(client, keys, gated) -> None:
    asset = _asset(client, keys)
    assert asset["twin"]["status"] == "building" and asset["twin"]["at"]
    t0 = time.perf_counter()
    r = upload(client, keys["write"], asset["id"], b"1.0\n2.0\n3.0\n" * 100, name="nofs.csv")
    no_fs_s = time.perf_counter() - t0
    assert r.status_code == 422 and "give fs" in r.json()["detail"]
    assert no_fs_s < 2.0, f"the 422 for a missing fs took {no_fs_s:.2f} s while the curve builds"
    r = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, seed=3))
    assert r.status_code == 201, r.text
    wear = r.json()["analysis"]["wear"]
    assert wear["depth_um"] is None and wear["state"] == "no_model" and wear["reason_code"] == "curve_building"
    record_id = r.json()["id"]
    gated.write_text("go")
    twin = _wait_twin(client, keys, asset["id"], "ready")
    assert twin["reason"] is None
    deadline = time.monotonic() + 30
    while True:  # the re-estimate follows the build
        wear = client.get(f"/api/v1/records/{record_id}", headers=h(keys["read"])).json()["analysis"]["wear"]
        if wear["depth_um"] is not None or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert wear["depth_um"] is not None and wear["reason_code"] != "curve_building", wear


def test_a_build_past_the_timeout_fails_is_remembered_and_rebuilt_only_by_admin(client, keys, settings) -> None:
    monitor = client.app.state.monitor
    monitor.builds.build = twin_fakes.never_ends
    settings.curve_build_timeout_s = 1.0
    asset = _asset(client, keys, "timeout")
    twin = _wait_twin(client, keys, asset["id"], "failed", timeout_s=60)
    assert "GEARWATCH_CURVE_BUILD_TIMEOUT_S=1" in twin["reason"] and twin["at"]
    failed_at = twin["at"]
    # the next upload does not start the build again: stored without a depth, the failure quoted
    r = upload(client, keys["write"], asset["id"], synthetic_wav(5.0, seed=4))
    assert r.status_code == 201, r.text
    wear = r.json()["analysis"]["wear"]
    assert wear["depth_um"] is None and wear["reason_code"] == "no_curve" and "TIMEOUT" in wear["reason"]
    twin = client.get(f"/api/v1/assets/{asset['id']}", headers=h(keys["read"])).json()["twin"]
    assert twin["status"] == "failed" and twin["at"] == failed_at
    for scope in ("read", "write"):
        r = client.post(f"/api/v1/assets/{asset['id']}/twin/rebuild", headers=h(keys[scope]))
        assert r.status_code == 403, (scope, r.text)
    r = client.post(f"/api/v1/assets/{asset['id']}/twin/rebuild", headers=h(keys["admin"]))
    assert r.status_code == 202 and r.json()["twin"]["status"] == "building"
    _wait_twin(client, keys, asset["id"], "failed", timeout_s=60)


def test_the_paper_gearbox_is_ready_at_once_from_the_cache(client, keys) -> None:
    r = client.post("/api/v1/assets", json={"name": "gb2", "preset": PRESET}, headers=h(keys["write"]))
    assert r.status_code == 201 and r.json()["twin"]["status"] == "ready", r.text
    teeth = client.post("/api/v1/assets", json={"name": "teeth", "gearbox": {
        "stages": [{"driver": {"teeth": 32}, "driven": {"teeth": 80}}], "operating_point": {"speed_rpm": 1800}}},
        headers=h(keys["write"]))
    assert teeth.status_code == 201, teeth.text
    listed = {a["name"]: a["twin"] for a in client.get("/api/v1/assets", headers=h(keys["read"])).json()["data"]}
    assert listed["gb2"]["status"] == "ready" and listed["gb2"]["key"] == r.json()["twin"]["key"], listed
    assert listed["teeth"]["status"] == "none" and listed["teeth"]["reason"], listed


@pytest.mark.parametrize("gearbox, parameter", [
    # 12 teeth unshifted at 20 deg undercut (x_min = 0.30)
    ({"driver": {"teeth": 12, "profile_shift": 0.0}, "driven": {"teeth": 40}}, "stages[1].driver.profile_shift"),
    # a shift this large leaves a pointed 14-tooth tip
    ({"driver": {"teeth": 14, "profile_shift": 1.0}, "driven": {"teeth": 40}}, "stages[1].driver."),
])
def test_a_gearbox_the_twin_cannot_model_is_refused_at_creation(client, keys, gearbox, parameter) -> None:
    box = {"stages": [{**gearbox, "normal_module_mm": 2.0, "helix_angle_deg": 0.0, "face_width_mm": 20.0}],
           "operating_point": {"speed_rpm": 1500, "torque_nm": 20}}
    t0 = time.perf_counter()
    r = client.post("/api/v1/assets", json={"name": "bad", "gearbox": box}, headers=h(keys["write"]))
    took = time.perf_counter() - t0
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), r.text
    assert parameter in r.json()["detail"] and "must be" in r.json()["detail"]
    assert took < 2.0
    assert client.get("/api/v1/assets", headers=h(keys["read"])).json()["count"] == 0


def test_a_gearbox_whose_curve_would_build_past_the_bound_is_refused_at_creation(client, keys, settings) -> None:
    """The curve build's cost estimate runs at creation: over GEARWATCH_CURVE_BUILD_BOUND_S the asset
    is refused with a 422 that names the torque range and the estimate, at once, and nothing is
    stored; under it the same gearbox is accepted."""
    settings.curve_build_bound_s = 0.5  # the paper's curve costs seconds: over this bound
    t0 = time.perf_counter()
    r = client.post("/api/v1/assets", json={"name": "costly", "preset": PRESET}, headers=h(keys["write"]))
    took = time.perf_counter() - t0
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "operating_range.torque_nm must be <= 0.5 s CPU" in detail and "estimated at" in detail
    assert took < 10.0
    assert client.get("/api/v1/assets", headers=h(keys["read"])).json()["count"] == 0
    settings.curve_build_bound_s = 60.0
    r = client.post("/api/v1/assets", json={"name": "costly", "preset": PRESET}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
