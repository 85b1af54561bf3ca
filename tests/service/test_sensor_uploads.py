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
