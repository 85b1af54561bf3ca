"""The agents' heartbeat and list, the agents page, and the record's ``context`` field."""

from __future__ import annotations

import json

from tests.service.helpers import PRESET, h, synthetic_wav, upload


def test_heartbeat_then_listed_and_on_the_page(client, keys) -> None:
    body = {"version": "0.1.0", "backlog": 3,
            "sources": [{"kind": "folder", "name": "/data/daq", "pending": 3, "sent": 7, "rejected": 1,
                         "last_error": None}]}
    r = client.post("/api/v1/agents/daq-1/heartbeat", json=body, headers=h(keys["read"]))
    assert r.status_code == 403, r.text
    r = client.post("/api/v1/agents/daq-1/heartbeat", json=body, headers=h(keys["write"]))
    assert r.status_code == 200, r.text
    r = client.post("/api/v1/agents/daq-1/heartbeat", json={**body, "backlog": 0}, headers=h(keys["write"]))
    listed = client.get("/api/v1/agents", headers=h(keys["read"])).json()
    assert [(a["name"], a["backlog"], a["version"]) for a in listed] == [("daq-1", 0, "0.1.0")]
    assert listed[0]["last_seen"]
    r = client.post("/api/v1/agents/daq-1/heartbeat", json={"version": "x", "backlog": -1}, headers=h(keys["write"]))
    assert r.status_code == 422 and "backlog" in r.text
    page = client.get("/agents", headers=h(keys["read"]))
    assert page.status_code == 200 and "daq-1" in page.text and "/data/daq" in page.text
    assert 'href="/agents"' in client.get("/", headers=h(keys["read"])).text  # found from the fleet page


def test_context_is_stored_and_returned(client, keys) -> None:
    # no twin curve for this asset (its nominal point is outside its range): a quick analysis
    asset = client.post("/api/v1/assets", headers=h(keys["write"]), json={
        "name": "a", "preset": PRESET, "operating_range": {"speed_rpm": [300.0, 400.0]}}).json()
    context = {"speed_rpm": {"value": 1480.0, "node": "ns=2;s=GB07.Speed", "at": "2026-12-01T08:00:00+00:00"}}
    r = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 3, duration_s=2.0), context=json.dumps(context))
    assert r.status_code == 201, r.text
    assert r.json()["context"] == context
    got = client.get(f"/api/v1/records/{r.json()['id']}", headers=h(keys["read"])).json()
    assert got["context"] == context
    bad = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 4, duration_s=2.0),
                 context=json.dumps({"speed_rpm": {"value": "fast"}}))
    assert bad.status_code == 422 and "'fast'" in bad.json()["detail"]
