"""Uploads of an asset with several sensors: every configured channel measured and trended; an
upload's vibration_channel picks one."""

from __future__ import annotations

import gzip

import pytest

from tests.service.helpers import h, upload
from tests.service.test_partial_assets import SQ, TEETH_ONLY, _asset

CHANNELS = [{"channel": "a1", "position": "driven_y"}, {"channel": "a2", "position": "driven_z"},
            {"channel": "a3", "position": "driver_y"}, {"channel": "a4", "position": "driver_z"}]


@pytest.mark.skipif(not SQ.is_dir(), reason=f"shared recordings not found at {SQ}")
def test_tooth_count_asset_with_four_sensors_trends_all_four(client, keys) -> None:
    asset = _asset(client, keys, "four", TEETH_ONLY, sensor={"channels": CHANNELS})
    aid = asset["id"]
    for i, name in enumerate(("h30hz0.csv.gz", "b30hz0.csv.gz")):
        r = upload(client, keys["write"], aid, (SQ / name).read_bytes(), name, fs=12800,
                   recorded_at=f"2026-03-0{i + 1}T08:00:00Z")
        assert r.status_code == 201, r.text
        sensors = r.json()["analysis"]["sensors"]
        assert [s["channel"] for s in sensors] == ["a1", "a2", "a3", "a4"]
        assert [s["position"] for s in sensors] == [c["position"] for c in CHANNELS]
        for s in sensors:  # every channel's mesh and speed found (the 32-tooth mesh at ~29.75 Hz)
            assert s["mesh_found"] and s["defect"] is None, s
            assert s["shaft_hz"] == pytest.approx(29.75, abs=0.1), s
    for c in CHANNELS:
        t = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": f"{c['channel']}.h1"}, headers=h(keys["read"]))
        assert t.status_code == 200, t.text
        assert len(t.json()["points"]) == 2
    # a broken tooth: harmonic 1 dominates on every channel (the README's known answer, per sensor)
    last = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": "a3.h2"}, headers=h(keys["read"])).json()
    first = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": "a3.h1"}, headers=h(keys["read"])).json()
    assert first["points"][1]["value"] > last["points"][1]["value"]
    # another file (the same record uncompressed): the sensors' channels, one picked
    one = upload(client, keys["write"], aid, gzip.decompress((SQ / "h30hz0.csv.gz").read_bytes()), "again.csv", fs=12800,
                 vibration_channel="a3", recorded_at="2026-03-03T08:00:00Z")
    assert one.status_code == 201, one.text
    assert one.json()["analysis"]["channel"] == "a3" and "sensors" not in one.json()["analysis"]
    bad = upload(client, keys["write"], aid, gzip.decompress((SQ / "b30hz0.csv.gz").read_bytes()), "bad.csv", fs=12800,
                 vibration_channel="a9", recorded_at="2026-03-04T08:00:00Z")
    assert bad.status_code == 422 and "a9" in bad.json()["detail"], bad.text


POSITIONS = ("driven_y", "driver_y", "driven_z")


def _three_channel_npz(tmp_path, depth_um: float, seed: int) -> bytes:
    from service.analysis.synthetic_files import write_record
    from service.analysis.twin_views import resolve, simulate_record
    from twin.sensors import sensor_of
    from twin.synthesis import SynthesisSpec

    ctx = resolve("paper-gb2-stage1")
    spec = SynthesisSpec(duration_s=10.0, fs_hz=25600.0, snr_db=25.0, path_seed=11, seed=seed,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(ctx.stage_index))
    sim = simulate_record(ctx, hours=None, depth_um=depth_um, synthesis=spec, sensors=[sensor_of(p) for p in POSITIONS])
    return write_record(sim.record, tmp_path / f"r{seed}.npz", POSITIONS).read_bytes()


@pytest.mark.slow
def test_twin_asset_with_three_sensors_estimates_from_all(client, keys, tmp_path) -> None:
    import time

    channels = [{"channel": p, "position": p} for p in POSITIONS]
    r = client.post("/api/v1/assets", json={"name": "three", "preset": "paper-gb2-stage1",
                                            "sensor": {"channels": channels}}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    aid = r.json()["id"]
    deadline = time.monotonic() + 1800  # the three positions' curve is built in the background
    while client.get(f"/api/v1/assets/{aid}", headers=h(keys["read"])).json()["twin"]["status"] != "ready":
        assert time.monotonic() < deadline, "the asset's curve was not built"
        time.sleep(5)
    base = upload(client, keys["write"], aid, _three_channel_npz(tmp_path, 0.0, 1), "base.npz", baseline_depth_um=0,
                  recorded_at="2026-05-01T08:00:00Z")
    assert base.status_code == 201, base.text
    worn = upload(client, keys["write"], aid, _three_channel_npz(tmp_path, 7.0, 2), "worn.npz",
                  recorded_at="2026-05-02T08:00:00Z")
    assert worn.status_code == 201, worn.text
    wear = worn.json()["analysis"]["wear"]
    assert wear["channels"] == list(POSITIONS) and wear["calibrated"], wear
    assert wear["ci95_um"][0] <= 7.0 <= wear["ci95_um"][1]
    alone = wear["per_channel"][0]
    assert alone["channel"] == "driven_y" and alone["ci95_um"][1] - alone["ci95_um"][0] >= wear["ci95_um"][1] - wear["ci95_um"][0]
    from tests.security.test_sessions_dashboard import sign_in

    sign_in(client, keys["read"])
    page = client.get(f"/assets/{aid}/records/{worn.json()['id']}")
    assert page.status_code == 200 and 'id="record-sensors"' in page.text and "driver_y (driver_y)" in page.text
