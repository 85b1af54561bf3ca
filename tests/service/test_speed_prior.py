"""The speed prior of an upload and one answer for the CLI and the service:
the asset's operating range is the speed window; a record outside it gets
speed_mismatch and no depth, in the upload, the trends and the fleet view."""

from __future__ import annotations

import pytest

from tests.conftest import SHARED
from tests.service.helpers import PRESET, h, synthetic_wav, upload

SQ = SHARED / "data" / "spectraquest-gearbox" / "h30hz0.csv.gz"


def test_operating_range_is_the_speed_window(client, keys) -> None:
    r = client.post("/api/v1/assets", json={"name": "fast", "preset": PRESET,
                                             "operating_range": {"speed_rpm": [300.0, 400.0]}}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    aid = r.json()["id"]
    r = upload(client, keys["write"], aid, synthetic_wav(3.0, 5), "slow.wav", recorded_at="2026-03-01T08:00:00Z")
    assert r.status_code == 201, r.text
    a = r.json()["analysis"]
    assert a["speed"]["source"] == "tacho" and a["speed"]["range_hz"] == pytest.approx([5.0, 400 / 60])
    assert [e["code"] for e in a["quality"]["errors"]] == ["speed_mismatch"]
    # the asset's nominal point lies outside its own range too, so no curve is built for the upload
    # (a curve is built only for a nominal point inside the range); the measured speed's finding
    # stands in quality.errors
    assert a["wear"] == a["wear"] | {"depth_um": None, "state": "no_model", "reason_code": "no_curve"}
    trend = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": "wear_depth_um"}, headers=h(keys["read"]))
    assert trend.status_code == 400 and "not recorded" in trend.text  # no depth, no point: not even the metric
    fleet = client.get("/api/v1/fleet/health", headers=h(keys["read"])).json()
    assert list(fleet["counts"]) == ["severe", "moderate", "unexplained", "mild", "uninformative", "healthy",
                                     "no_model", "no data"]
    assert fleet["counts"]["no_model"] == 1 and fleet["assets"][0]["state"] == "no_model"


@pytest.mark.skipif(not SQ.is_file(), reason=f"shared recordings not found at {SQ}")
def test_cli_and_upload_give_the_same_answer(client, keys, asset, cli_json, settings, monkeypatch) -> None:
    """A machine the preset does not describe (SpectraQuest under the paper's gearbox), no tacho:
    the same speed, mesh verdict, wear state and errors from both."""
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(settings.cache_dir))
    r = upload(client, keys["write"], asset["id"], SQ.read_bytes(), "h30hz0.csv.gz", fs="12800")
    assert r.status_code == 201, r.text
    service = r.json()["analysis"]
    cli = cli_json("analyze", str(SQ), "--preset", PRESET, "--fs", "12800")
    for key in ("speed", "mesh", "wear", "quality", "channel", "indicators"):
        assert service[key] == cli[key], key
    assert service["wear"]["depth_um"] is None
