"""Dashboard queries: trends (raw and bucketed, every metric kind), fleet health, wear rate; the
rollups against a direct computation from the analyses."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone

import numpy as np
import pytest

from tests.service.helpers import PRESET, h, synthetic_wav, upload


@pytest.fixture
def run(client, keys, asset):
    """Baseline plus five worn records, two per day at 06:00 and 18:00 UTC, 100 operating hours apart."""
    aid, w = asset["id"], keys["write"]
    t0 = datetime(2026, 5, 4, 6, tzinfo=timezone.utc)  # a Monday
    truth = [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
    out = []
    for i, depth in enumerate(truth):
        form = {"recorded_at": (t0 + timedelta(hours=12 * i)).isoformat(), "operating_hours": 100 * i}
        if i == 0:
            form["baseline_depth_um"] = 0
        r = upload(client, w, aid, synthetic_wav(depth, 20 + i), f"r{i}.wav", **form)
        assert r.status_code == 201, r.text
        out.append(r.json())
    return aid, truth, out


@pytest.mark.contract
def test_trend_contract_raw_and_buckets(client, keys, run) -> None:
    aid, truth, recs = run
    rd = h(keys["read"])
    raw = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": "wear_depth_um"}, headers=rd).json()
    assert raw["metric"] == "wear_depth_um" and len(raw["points"]) == 6
    for p, rec in zip(raw["points"], recs):
        assert set(p) >= {"t", "value", "lo", "hi"} and p["lo"] <= p["value"] <= p["hi"]
        assert p["value"] == rec["analysis"]["wear"]["depth_um"]
    est = np.array([p["value"] for p in raw["points"]])
    assert np.all(np.abs(est - truth) < 1.5), est
    day = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "day"}, headers=rd).json()
    assert [p["t"][:10] for p in day["points"]] == ["2026-05-04", "2026-05-05", "2026-05-06"]
    for k, p in enumerate(day["points"]):
        pair = raw["points"][2 * k: 2 * k + 2]
        assert p["n"] == 2 and p["value"] == pytest.approx(np.mean([q["value"] for q in pair]))
        assert p["lo"] == min(q["lo"] for q in pair) and p["hi"] == max(q["hi"] for q in pair)
    mx = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "day", "agg": "max"}, headers=rd).json()
    assert [p["value"] for p in mx["points"]] == [max(raw["points"][2 * k]["value"], raw["points"][2 * k + 1]["value"]) for k in range(3)]
    week = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "week"}, headers=rd).json()
    assert len(week["points"]) == 1 and week["points"][0]["t"].startswith("2026-05-04T00:00:00") and week["points"][0]["n"] == 6
    hour = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "hour", "from": "2026-05-05T00:00:00Z",
                                                             "to": "2026-05-05T23:00:00Z"}, headers=rd).json()
    assert [p["t"] for p in hour["points"]] == ["2026-05-05T06:00:00+00:00", "2026-05-05T18:00:00+00:00"]
    for metric in ("h1", "h4", "rms", "fm4", "kurtosis"):
        t = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": metric}, headers=rd).json()
        assert len(t["points"]) == 6 and all(p["lo"] == p["value"] == p["hi"] for p in t["points"]), metric
    h1 = client.get(f"/api/v1/assets/{aid}/trend", params={"metric": "h1"}, headers=rd).json()["points"]
    assert [p["value"] for p in h1] == [r["analysis"]["harmonics"][0]["amplitude"] for r in recs]
    metrics = client.get(f"/api/v1/assets/{aid}/metrics", headers=rd).json()["data"]
    assert {"wear_depth_um", "h1", "h2", "h3", "h4", "fm4"} <= set(metrics)


def test_trend_errors(client, keys, run) -> None:
    aid = run[0]
    rd = h(keys["read"])
    for params, status, words in [({"metric": "nonsense"}, 400, "nonsense"), ({"bucket": "month"}, 422, "bucket"),
                                  ({"agg": "median"}, 422, "agg"), ({"from": "soon"}, 422, "ISO 8601"),
                                  ({"from": "2026-06-01T00:00:00Z", "to": "2026-05-01T00:00:00Z"}, 400, "after")]:
        r = client.get(f"/api/v1/assets/{aid}/trend", params=params, headers=rd)
        assert r.status_code == status and words in r.json()["detail"], (params, r.text)
    assert client.get("/api/v1/assets/999/trend", headers=rd).status_code == 404


@pytest.mark.contract
def test_fleet_health_contract(client, keys, run) -> None:
    aid, truth, recs = run
    empty = client.post("/api/v1/assets", json={"name": "idle", "preset": PRESET}, headers=h(keys["write"])).json()
    fleet = client.get("/api/v1/fleet/health", headers=h(keys["read"])).json()
    assert [a["id"] for a in fleet["assets"]] == [aid, empty["id"]]  # worst first
    worn = fleet["assets"][0]
    assert set(worn) >= {"id", "name", "state", "wear_depth_um", "last_record_at"}
    assert worn["wear_depth_um"] == recs[-1]["analysis"]["wear"]["depth_um"]
    assert worn["state"] == recs[-1]["analysis"]["wear"]["state"] and worn["last_record_at"].startswith("2026-05-06T18")
    assert fleet["assets"][1]["state"] == "no data" and fleet["assets"][1]["wear_depth_um"] is None
    assert fleet["counts"][worn["state"]] == 1 and fleet["counts"]["no data"] == 1
    assert sum(fleet["counts"].values()) == 2
    by_state = client.get("/api/v1/assets", params={"state": "no data"}, headers=h(keys["read"])).json()
    assert [a["name"] for a in by_state["data"]] == ["idle"]


def test_wear_rate_and_projection(client, keys, run) -> None:
    aid, truth, recs = run
    r = client.get(f"/api/v1/assets/{aid}/wear-rate", headers=h(keys["read"])).json()
    assert r["basis"] == "operating_hours" and r["points"] == 6
    # truth: 2 um per 100 h
    assert r["rate_um_per_hour"] == pytest.approx(0.02, rel=0.25)
    lo, hi = r["rate_ci95"]
    assert lo < r["rate_um_per_hour"] < hi
    expected = (20.0 - r["current_depth_um"]) / r["rate_um_per_hour"]
    assert r["hours_to_limit"] == pytest.approx(expected)
    assert r["hours_to_limit_ci95"][0] < r["hours_to_limit"] < r["hours_to_limit_ci95"][1]
    tight = client.get(f"/api/v1/assets/{aid}/wear-rate", params={"limit_um": 5}, headers=h(keys["read"])).json()
    assert tight["hours_to_limit"] == 0.0
    # the schema's bound (over 0 to 1000 um), refused like every other bounded field
    assert client.get(f"/api/v1/assets/{aid}/wear-rate", params={"limit_um": -1},
                      headers=h(keys["read"])).status_code == 422


def test_rollups_match_the_analyses_after_changes(client, keys, run, settings) -> None:
    """The hourly rollups are derived data: as built upload by upload they equal a recomputation from
    the analyses, and after a delete and a recalibration the day buckets still match the records."""
    from sqlalchemy import select

    from db.models import MetricRollup
    from service.records.documents import service_sessions
    from db.session import make_engine
    from service.records.derived import rebuild_derived

    aid, truth, recs = run
    engine = make_engine(settings.database)
    sessions = service_sessions(settings, engine)

    def snapshot():
        with sessions() as s:
            return sorted((r.metric, r.hour, r.n, round(r.total, 9), r.vmin, r.vmax, r.lo, r.hi)
                          for r in s.scalars(select(MetricRollup).where(MetricRollup.asset_id == aid)))

    incremental = snapshot()
    with sessions() as s:
        rebuild_derived(s, aid)
        s.commit()
    # records 12 h apart: no hour holds two analyses, so no hourly rollup copies one
    assert snapshot() == incremental == []
    engine.dispose()
    rd = h(keys["read"])
    raw = client.get(f"/api/v1/assets/{aid}/trend", headers=rd).json()["points"]
    hour = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "hour"}, headers=rd).json()["points"]
    assert [(p["value"], p["lo"], p["hi"], p["n"]) for p in hour] == [(q["value"], q["lo"], q["hi"], 1) for q in raw]
    assert client.delete(f"/api/v1/records/{recs[3]['id']}", headers=h(keys["admin"])).status_code == 204
    client.put(f"/api/v1/records/{recs[1]['id']}/baseline", json={"depth_um": 0.0}, headers=h(keys["write"]))
    raw = client.get(f"/api/v1/assets/{aid}/trend", headers=rd).json()["points"]
    day = client.get(f"/api/v1/assets/{aid}/trend", params={"bucket": "day"}, headers=rd).json()["points"]
    assert len(raw) == 5 and [p["n"] for p in day] == [2, 1, 2]
    groups = [raw[0:2], raw[2:3], raw[3:5]]
    for p, g in zip(day, groups):
        assert p["value"] == pytest.approx(np.mean([q["value"] for q in g]))
        assert p["hi"] == max(q["hi"] for q in g)
