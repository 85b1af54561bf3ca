"""The asset's wear limit in the service: a run of the paper's gearbox that crosses it raises danger
through the implicit rules and reaches a subscribed webhook (a real HTTP receiver on loopback); a
record past the limit is severe with P(over limit) as a record metric; raising the limit past the
curve's reach builds a longer curve and re-estimates the asset. One test, so the run's records and
analyses serve both halves."""

from __future__ import annotations

import json
import time
from datetime import datetime, timedelta, timezone

import pytest

from service.notify.channels import senders
from service.notify.outbox import Outbox
from tests.service.helpers import PRESET, h, synthetic_wav, upload
from tests.service.test_notifications import SECRET, HookReceiver, _free_port


@pytest.fixture(autouse=True)
def loopback_allowed(monkeypatch) -> None:
    """The webhook receiver listens on loopback, which the outbound policy refuses by default; the
    longer curve's build gets the time a loaded test machine needs (the default stops it at 300 s)."""
    monkeypatch.setenv("GEARWATCH_OUTBOUND_ALLOW", "127.0.0.1/32")
    monkeypatch.setenv("GEARWATCH_CURVE_BUILD_TIMEOUT_S", "1800")


@pytest.mark.slow
def test_a_run_past_the_limit_reaches_danger_and_a_webhook_then_a_longer_limit(client, keys, settings, sessions) -> None:
    w, rd = h(keys["write"]), h(keys["read"])
    hook = HookReceiver(_free_port())
    hook.start()
    try:
        sub = client.post("/api/v1/subscriptions", json={"path": "", "min_level": "danger", "channel": "webhook",
                                                         "target": hook.url, "secret": SECRET}, headers=h(keys["admin"]))
        assert sub.status_code == 201, sub.text
        asset = client.post("/api/v1/assets", json={"name": "worn", "preset": PRESET}, headers=w).json()
        # a baseline at 0 um, then moderate wear (12 um), then 5 um past the 20 um limit
        t0 = datetime(2026, 7, 1, tzinfo=timezone.utc)
        for day, depth in enumerate((0.0, 12.0, 25.0)):
            form = {"recorded_at": (t0 + timedelta(days=day)).isoformat(), "operating_hours": 500 * day}
            if day == 0:
                form["baseline_depth_um"] = 0
            r = upload(client, keys["write"], asset["id"], synthetic_wav(depth, 70 + day), f"d{day}.wav", **form)
            assert r.status_code == 201, r.text
        wear = r.json()["analysis"]["wear"]
        assert wear["depth_um"] > 20.0 and wear["state"] == "severe" and wear["p_over_limit"] >= 0.5, wear
        assert abs(sum(wear["band_probabilities"].values()) - 1) < 1e-3 and wear["loglik"]["depth_um"][-1] == 30.0
        events = client.get("/api/v1/events", params={"asset_id": asset["id"]}, headers=rd).json()["data"]
        wear_events = [(e["rule"], e["kind"], e["level"]) for e in events if e["rule"] in ("wear", "wear_limit")]
        # the depth rule alerts past the moderate threshold, then escalates past the limit; the limit rule raises
        assert sorted(wear_events) == [("wear", "escalated", "danger"), ("wear", "raised", "alert"),
                                       ("wear_limit", "raised", "danger")], events
        danger = sorted(e["id"] for e in events if e["level"] == "danger")
        Outbox(sessions, backoff_s=0.1, senders=senders(settings)).drain()
    finally:
        hook.stop()
    assert hook.seen and all(ok for _, _, ok in hook.seen), hook.seen
    bodies = [json.loads(b) for _, b, _ in hook.seen]
    assert sorted(b["event"]["id"] for b in bodies) == danger
    assert all(b["event"]["level"] == "danger" and b["asset"]["id"] == asset["id"] for b in bodies)
    assert {b["alarm"]["rule"] for b in bodies} >= {"wear", "wear_limit"}

    record_id = r.json()["id"]
    curve = client.get(f"/api/v1/assets/{asset['id']}/twin/curve", headers=rd).json()
    assert curve["depth_end_um"] == 30.0 and curve["end_reason"] == "1.5 x wear limit"
    # a limit of 30 um needs states to 45 um: the curve is rebuilt in the background and the record re-estimated
    assert client.patch(f"/api/v1/assets/{asset['id']}", json={"wear_limit_um": 30.0}, headers=w).status_code == 200
    deadline = time.monotonic() + 1800  # a curve of 20 states, on a loaded machine
    while True:
        again = client.get(f"/api/v1/records/{record_id}", headers=rd).json()["analysis"]["wear"]
        if (again.get("loglik") or {}).get("depth_um", [0.0])[-1] >= 45.0:
            break
        twin = client.get(f"/api/v1/assets/{asset['id']}", headers=rd).json()["twin"]
        assert twin["status"] != "failed" and time.monotonic() < deadline, (twin, again)
        time.sleep(0.5)
    curve = client.get(f"/api/v1/assets/{asset['id']}/twin/curve", headers=rd).json()
    assert curve["depth_end_um"] >= 45.0
    assert again["loglik"]["depth_um"][-1] == curve["depth_end_um"] and again["p_over_limit"] < 0.5
