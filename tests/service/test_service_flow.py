"""The service end to end: the full user flow, concurrent uploads over a real server, the demo and
re-analysis commands."""

from __future__ import annotations

import json
import re
import threading
from datetime import datetime, timedelta, timezone

import httpx
import numpy as np
import pytest
from sqlalchemy import func, select

from db.models import Analysis, Record
from service.records.documents import service_sessions
from db.session import make_engine, session_factory
from service.access.keys import list_keys
from service.demo import ServerThread, port_free
from service.jobs.scheduler import ReportRunner
from service.settings import Settings
from tests.service.helpers import PRESET, h, synthetic_wav, upload, variant


@pytest.mark.contract
def test_full_flow(client, keys, settings) -> None:
    """Create an asset, upload a baseline and worn records synthesised by the twin, get estimates
    near the truth, query the trend and the fleet health, run a report schedule."""
    w, rd = h(keys["write"]), h(keys["read"])
    asset = client.post("/api/v1/assets", json={"name": "rig-7", "preset": PRESET, "tags": ["lab"]}, headers=w).json()
    t0 = datetime(2026, 7, 1, tzinfo=timezone.utc)
    truth = {0: 0.0, 1: 3.0, 2: 6.0, 3: 9.0}
    for day, depth in truth.items():
        form = {"recorded_at": (t0 + timedelta(days=day)).isoformat(), "operating_hours": 150 * day}
        if day == 0:
            form["baseline_depth_um"] = 0
        r = upload(client, keys["write"], asset["id"], synthetic_wav(depth, 40 + day), f"d{day}.wav", **form)
        assert r.status_code == 201, r.text
        wear = r.json()["analysis"]["wear"]
        assert wear["calibrated"] and abs(wear["depth_um"] - depth) <= max(1.0, 0.2 * depth), (depth, wear)
        assert wear["ci95_um"][0] - 0.5 <= depth <= wear["ci95_um"][1] + 0.5
    trend = client.get(f"/api/v1/assets/{asset['id']}/trend", params={"bucket": "day"}, headers=rd).json()
    assert len(trend["points"]) == 4 and np.all(np.diff([p["value"] for p in trend["points"]]) > 0)
    # the load-robust estimate's contract: the fitted load, the goodness of fit, the stored profile,
    # the tracked estimate
    assert wear["operating_point"]["source"] == "fitted" and wear["operating_point"]["torque_nm"] > 0
    lo_t, hi_t = wear["operating_point"]["torque_ci95_nm"]
    assert lo_t <= wear["operating_point"]["torque_nm"] <= hi_t
    assert 0 < wear["gof"]["p_value"] <= 1 and wear["gof"]["statistic"] > 0
    assert len(wear["loglik"]["depth_um"]) == len(wear["loglik"]["value"]) and max(wear["loglik"]["value"]) == 0
    assert wear["tracked"] is not None and wear["tracked"]["ci95_um"][0] - 0.5 <= 9.0 <= wear["tracked"]["ci95_um"][1] + 0.5
    tracked = client.get(f"/api/v1/assets/{asset['id']}/trend", params={"metric": "wear_depth_tracked_um"},
                         headers=rd).json()
    assert len(tracked["points"]) == 2  # from the third record with a depth on (the baseline's is the first)
    fleet = client.get("/api/v1/fleet/health", headers=rd).json()
    assert fleet["assets"][0]["name"] == "rig-7" and fleet["assets"][0]["wear_depth_um"] > 7
    sched = client.post("/api/v1/report-schedules", headers=w, json={
        "name": "rig-7-daily", "asset_id": asset["id"], "cron": "0 0 * * *",
        # an hour before the last midnight: one period due at any time of day (now - 25 h held two
        # midnights between 00:00 and 01:00 UTC)
        "anchor": (_last_midnight() - timedelta(hours=1)).isoformat()}).json()
    engine = make_engine(settings.database)
    made = ReportRunner(service_sessions(settings, engine)).run_due()
    engine.dispose()
    assert len(made) == 1
    reports = client.get("/api/v1/reports", params={"schedule_id": sched["id"]}, headers=rd).json()
    assert reports["count"] == 1
    html = client.get(f"/api/v1/reports/{reports['data'][0]['id']}", headers={**rd, "Accept": "text/html"}).text
    assert "rig-7" in html


def _last_midnight() -> datetime:
    return datetime.now(timezone.utc).replace(hour=0, minute=0, second=0, microsecond=0)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_concurrent_uploads_over_a_real_server(settings, keys) -> None:
    """8 threads x 50 uploads: 400 records stored and analysed, no 'database is locked', no lost row."""
    from service.app import create_app

    port = _free_port()
    assert port_free("127.0.0.1", port)
    server = ServerThread(create_app(settings.model_copy(update={"analysis_workers": 2})), "127.0.0.1", port)
    server.start()
    base = synthetic_wav(4.0, 7, duration_s=2.0)
    errors: list[str] = []
    ids: list[int] = []
    lock = threading.Lock()
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=h(keys["write"]), timeout=120) as c:
            aid = c.post("/api/v1/assets", json={"name": "busy", "preset": PRESET}).json()["id"]
            c.post(f"/api/v1/assets/{aid}/records", files={"file": ("b.wav", synthetic_wav(0.0, 0, duration_s=2.0))},
                   data={"baseline_depth_um": "0"})

        def worker(n: int) -> None:
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=h(keys["write"]), timeout=120) as c:
                for i in range(50):
                    r = c.post(f"/api/v1/assets/{aid}/records", files={"file": (f"t{n}-{i}.wav", variant(base, 1000 * n + i))},
                               data={"recorded_at": (datetime(2026, 8, 1, tzinfo=timezone.utc) + timedelta(minutes=50 * n + i)).isoformat()})
                    with lock:
                        if r.status_code != 201:
                            errors.append(f"{r.status_code} {r.text[:200]}")
                        else:
                            ids.append(r.json()["id"])

        threads = [threading.Thread(target=worker, args=(n,)) for n in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        # errors raised in a worker process come back as the same problems
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=h(keys["write"]), timeout=120) as c:
            junk = c.post(f"/api/v1/assets/{aid}/records", files={"file": ("x.bin", b"\x00\x01junk" * 99)})
            nofs = c.post(f"/api/v1/assets/{aid}/records", files={"file": ("x.csv", b"1\n2\n3\n" * 99)})
            nomesh = c.post(f"/api/v1/assets/{aid}/records", data={"baseline_depth_um": "0"},
                            files={"file": ("noise.wav", variant(base, 5, level=1e4))})
        assert junk.status_code == 415 and junk.headers["content-type"].startswith("application/problem+json")
        assert nofs.status_code == 422 and "fs" in nofs.json()["detail"]
        assert nomesh.status_code == 422 and "no gear mesh" in nomesh.json()["detail"], nomesh.text
    finally:
        server.stop()
    assert errors == []
    assert len(set(ids)) == 400
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        assert s.scalar(select(func.count(Record.id))) == 401
        assert s.scalar(select(func.count(Analysis.id)).where(Analysis.wear_depth_um.is_not(None))) == 401
    engine.dispose()


@pytest.mark.contract
@pytest.mark.slow
def test_demo_no_serve(cli, tmp_path, monkeypatch, curve_cache) -> None:
    monkeypatch.setenv("GEARWATCH_DATA_DIR", str(tmp_path / "demo"))
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(curve_cache))
    monkeypatch.delenv("GEARWATCH_DATABASE_URL", raising=False)
    port = str(_free_port())
    code, out, err = cli("demo", "--no-serve", "--port", port)
    assert code == 0, err
    # the twin summary and wear table of the paper's gearbox come first
    assert "200.56" in out and "59/13" in out and "47/58" in out and "root" in out
    assert re.search(r"true wear (µm|um)", out)
    # it has stopped serving: no address or key to use, and the run's admin key is revoked
    assert f"http://127.0.0.1:{port}" not in out and "gw_" not in out and "gearwatch serve" in out
    rows = []
    for line in out.splitlines():
        cells = [c.strip() for c in line.strip().strip("│").split("│")]
        if len(cells) == 6 and cells[0].replace(".", "").isdigit():
            rows.append(cells)
    assert len(rows) == 9
    for hours, _, true, est, interval, state in rows:  # estimates near the truth, row by row
        assert abs(float(est) - float(true)) <= max(0.5, 0.2 * float(true)), (hours, true, est)
    # a second run finds the same records
    code, out2, _ = cli("demo", "--no-serve", "--port", port)
    assert code == 0 and "(again)" in out2
    engine = make_engine(Settings().database)
    with session_factory(engine)() as s:
        keys = list_keys(s)
    engine.dispose()
    assert len(keys) == 2 and all(k.revoked_at is not None for k in keys)


def test_reanalyze_command(settings, keys, client, cli, monkeypatch) -> None:
    w = h(keys["write"])
    aid = client.post("/api/v1/assets", json={"name": "re", "preset": PRESET}, headers=w).json()["id"]
    base = upload(client, keys["write"], aid, synthetic_wav(0.0, 0), baseline_depth_um=0).json()
    worn = upload(client, keys["write"], aid, synthetic_wav(5.0, 1)).json()
    monkeypatch.setenv("GEARWATCH_DATABASE_URL", settings.database)
    monkeypatch.setenv("GEARWATCH_DATA_DIR", str(settings.data_dir))
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(settings.cache_dir))
    code, out, err = cli("reanalyze", "--json")
    assert code == 0, err
    assert json.loads(out) == {"reanalyzed": 2, "raw_missing": 0}
    again = client.get(f"/api/v1/records/{worn['id']}", headers=h(keys["read"])).json()
    assert again["analysis"]["wear"] == worn["analysis"]["wear"]
    assert again["analysis_meta"]["analysed_at"] > worn["analysis_meta"]["analysed_at"]
    assert client.get(f"/api/v1/records/{base['id']}", headers=h(keys["read"])).json()["analysis"]["wear"]["calibrated"]
    code, _, err = cli("reanalyze", "--asset", "999")
    assert code == 2 and "no asset" in err
