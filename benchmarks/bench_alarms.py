"""Benchmark: alarms (issue "Alarms and events on a site / area / machine hierarchy").

1. Rule evaluation in the upload: ``Monitor.upload`` in-process (analysis in the calling thread, so
   the whole server-side time of an upload is measured, no network), distinct 30 s, 25.6 kHz WAV
   records of the paper's gearbox (6.1 MB each), alternating between two assets: one at
   ``plant/hall-1/gb-1`` under 50 rules on its path (on the site, the area and the machine;
   record metrics of every kind, five of them past their levels so their alarms are raised and their
   states written on every upload), the baseline one at ``bare/gb`` with no rule at all (the root's
   default switched off there). The time inside ``alarm_store.on_analysis`` is measured directly
   as well. Target: the evaluation adds at most 5 % to the upload's server time.
2. The fleet page ``GET /`` with 1,000 assets in a 3-level tree (10 sites x 10 areas x 10
   machines), each with a latest analysis and 30 days of daily rollups (the sparklines), 100
   standing alarms; in-process through the ASGI app with the key check, p95 of repeated requests.
   Baseline, in the same run: ``GET /api/v1/fleet/health`` (the same assets as JSON, no tree, no
   HTML). Target: p95 < 200 ms.

    .venv/bin/python benchmarks/bench_alarms.py [--uploads 12] [--requests 40]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _results import write_section  # noqa: E402

from db.migrate import upgrade  # noqa: E402
from db.session import make_engine, session_factory  # noqa: E402
from service import alarm_store  # noqa: E402
from service import assets as asset_logic  # noqa: E402
from service.keys import create_key  # noqa: E402
from service.monitor import Monitor, UploadMeta  # noqa: E402
from service.settings import Settings  # noqa: E402
from tests.service.helpers import synthetic_wav, variant  # noqa: E402

PATH = "plant/hall-1/gb-1"
RECORD_METRICS = ("wear_depth_um", "velocity_rms_mm_s", "h1", "h2", "h3", "h4", "rms", "kurtosis", "fm0", "fm4",
                  "na4", "crest_factor")


def fifty_rules(s) -> None:
    """50 rules on PATH's nodes below the root (the first one named "wear", overriding the root's
    default); every tenth one is past its level on every record (a "<" rule with an alert level above
    any value): its alarm raised, its state moving each upload."""
    nodes = ["plant", "plant/hall-1", PATH]
    for i in range(50):
        hot = i % 10 == 0
        fields = {"name": "wear" if i == 0 else f"r{i:02d}", "path": nodes[i % 3], "metric": RECORD_METRICS[i % len(RECORD_METRICS)],
                  "deadband": 0.1, "delay_records": i % 3, "speed_rpm_range": [1.0, 1e5] if i % 5 == 0 else None}
        fields |= {"comparison": "<", "alert": 1e9} if hot else {"comparison": ">", "alert": 1e9, "danger": 2e9}
        alarm_store.create_rule(s, fields)
    alarm_store.create_rule(s, {"name": "wear", "path": "bare", "metric": "wear_depth_um", "alert": 8.0,
                                "enabled": False})


def bench_uploads(n: int) -> str:
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-alarms-"))
    settings = Settings(data_dir=tmp, cache_dir=ROOT / "build" / "bench-cache", analysis_workers=0)
    upgrade(settings.database)
    engine = make_engine(settings.database)
    sessions = session_factory(engine)
    with sessions() as s:
        ruled = asset_logic.create_asset(s, name="ruled", preset="paper-gb2-stage1", path=PATH).id
        bare = asset_logic.create_asset(s, name="bare", preset="paper-gb2-stage1", path="bare/gb").id
        fifty_rules(s)
        n_rules = {a: len(alarm_store.rules_for(s, p)) for a, p in ((ruled, PATH), (bare, "bare/gb"))}
    assert n_rules == {ruled: 50, bare: 0}, n_rules
    monitor = Monitor(settings, sessions)
    base = synthetic_wav(6.0, 7, duration_s=30.0, fs=25600.0)
    spent: list[tuple[float, float]] = []
    inner = alarm_store.on_analysis

    def timed(*args, **kwargs):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return inner(*args, **kwargs)
        finally:
            spent.append((time.perf_counter() - t0, time.thread_time() - c0))

    alarm_store.on_analysis = timed
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    # (wall, CPU of this thread): the analysis runs in this thread, so its CPU time is the upload's
    # work with the least disturbance from the other processes of the machine
    times: dict[int, list[tuple[float, float]]] = {ruled: [], bare: []}
    evals: dict[int, list[tuple[float, float]]] = {ruled: [], bare: []}
    try:
        for i in range(n + 1):  # the first round warms the curve and the code paths, not counted
            for asset_id in ((ruled, bare) if i % 2 else (bare, ruled)):
                data = variant(base, 1000 * asset_id + i)
                meta = UploadMeta(recorded_at=t0 + timedelta(hours=i), operating_hours=float(i), filename="r.wav")
                start, cpu = time.perf_counter(), time.thread_time()
                monitor.upload(asset_id, data, meta)
                if i:
                    times[asset_id].append((time.perf_counter() - start, time.thread_time() - cpu))
                    evals[asset_id].append(spent[-1])
    finally:
        alarm_store.on_analysis = inner
        monitor.close()
    with sessions() as s:
        alarms, _ = alarm_store.list_alarms(s, asset_id=ruled)
    engine.dispose()
    assert len(alarms) == 5 and all(a["state"] == "active" for a in alarms), alarms
    med = {a: np.median(np.array(v), axis=0) * 1000 for a, v in times.items()}  # (wall, CPU)
    ev = {a: np.median(np.array(v), axis=0) * 1000 for a, v in evals.items()}
    added = ev[ruled] - ev[bare]  # what the 50 rules cost beyond the evaluation's fixed queries
    share_wall, share_cpu = ev[ruled][0] / med[ruled][0] * 100, ev[ruled][1] / med[ruled][1] * 100
    rows = "\n".join(
        f"| {label} | {nr} | {med[a][0]:.1f} | {med[a][1]:.1f} | {ev[a][0]:.2f} | {ev[a][1]:.2f} |"
        for label, nr, a in ((f"`{PATH}`", "50 (5 raised, their states written each upload)", ruled),
                             ("baseline `bare/gb`", "0", bare)))
    return ("Uploads in-process (`Monitor.upload`, analysis in the calling thread: the whole server-side time, "
            f"no network), {n} distinct 30 s, 25.6 kHz WAV records (6.1 MB) per asset, alternating; medians, wall "
            "time and this thread's CPU time:\n\n"
            "| asset | rules on its path | upload ms | upload CPU ms | `on_analysis` ms | `on_analysis` CPU ms |\n"
            f"|---|---|---|---|---|---|\n{rows}\n\n"
            f"**Rule evaluation with 50 rules: {ev[ruled][0]:.2f} ms wall = {share_wall:.1f} % of the upload's server "
            f"time ({ev[ruled][1]:.2f} ms CPU = {share_cpu:.1f} % of its CPU time)** (target <= 5 %), timed inside the "
            f"upload's transaction; {added[1]:.2f} ms CPU of it is the 50 rules, the rest the evaluation's fixed "
            "queries (asset lock, newest record, rule version), as with no rule. The two assets' upload medians differ "
            "by more than that from upload to upload, which is why the evaluation is timed directly.\n")


def seed_fleet(settings: Settings) -> str:
    """1,000 assets in 10 x 10 x 10, each with one record, its analysis, 30 days of daily rollups and
    the latest-analysis pointer; 100 standing alarms with their raised events. Returns a read key."""
    import sqlalchemy as sa

    from db.models import Alarm, AlarmEvent, Analysis, Asset, AssetLatest, DailyRollup, Record

    upgrade(settings.database)
    engine = make_engine(settings.database)
    now = datetime.now(timezone.utc)
    rng = np.random.default_rng(3)
    states = ("healthy", "mild", "moderate", "severe", "local fault suspected")
    assets, recs, ans, latest, daily, alarms, events = [], [], [], [], [], [], []
    for i in range(1000):
        aid = i + 1
        path = f"site-{i // 100}/area-{i // 10 % 10}/gb-{i % 10}"
        assets.append({"id": aid, "name": f"gb-{i:04d}", "preset": "paper-gb2-stage1", "thresholds_um": [5, 10, 20],
                       "wear_limit_um": 20.0, "tags": [], "sensor": {}, "path": path, "created_at": now, "updated_at": now})
        t = now - timedelta(hours=float(rng.uniform(1, 100)))
        d = float(rng.uniform(0, 15))
        recs.append({"id": aid, "asset_id": aid, "recorded_at": t, "content_hash": f"{aid:064x}", "blob": f"x/{aid}",
                     "filename": "r.wav", "size_bytes": 1, "fs_hz": 25600.0, "samples": 1, "channels": [],
                     "read_options": {}, "created_at": t})
        ans.append({"id": aid, "record_id": aid, "asset_id": aid, "recorded_at": t, "state": states[i % 5],
                    "wear_depth_um": d, "wear_lo_um": d - 0.5, "wear_hi_um": d + 0.5, "calibrated": True, "payload": {},
                    "metrics": {"wear_depth_um": [d, d - 0.5, d + 0.5]}, "code_version": "bench", "created_at": t})
        hour = int(t.timestamp() // 3600)
        latest.append({"asset_id": aid, "analysis_id": aid, "recorded_at": t, "hour": hour})
        for k in range(30):
            v = d * (1 - k / 60)
            daily.append({"asset_id": aid, "metric": "wear_depth_um", "day": hour // 24 - k, "n": 1, "total": v,
                          "vmin": v, "vmax": v, "lo": v - 0.5, "hi": v + 0.5})
        if i % 10 == 3:
            level = "danger" if i % 20 == 3 else "alert"
            alarms.append({"id": len(alarms) + 1, "asset_id": aid, "rule": "wear", "rule_path": "", "metric": "wear_depth_um",
                           "level": level, "state": "active", "value": d, "raised_at": t, "raised_record_id": aid})
            events.append({"alarm_id": len(alarms), "asset_id": aid, "kind": "raised", "key": "raised", "at": t,
                           "level": level, "value": d, "record_id": aid, "created_at": t})
    with engine.begin() as c:
        for table, rows in ((Asset, assets), (Record, recs), (Analysis, ans), (AssetLatest, latest),
                            (DailyRollup, daily), (Alarm, alarms), (AlarmEvent, events)):
            c.execute(sa.insert(table), rows)
    with session_factory(engine)() as s:
        key = create_key(s, "bench", "read")
    engine.dispose()
    return key


def bench_fleet_page(requests: int) -> str:
    from fastapi.testclient import TestClient

    from service.app import create_app

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-fleet-"))
    settings = Settings(data_dir=tmp, cache_dir=tmp / "cache", analysis_workers=0)
    key = seed_fleet(settings)
    headers = {"X-API-Key": key}
    lat: dict[str, list[float]] = {"/": [], "/api/v1/fleet/health": []}
    cpu: dict[str, list[float]] = {u: [] for u in lat}
    with TestClient(create_app(settings)) as c:
        page = c.get("/", headers=headers)
        assert page.status_code == 200 and page.text.count("data-asset=") == 1000, page.status_code
        # the page lists the first 25 of the 100 alarms; the 1,000 machines are their assets' rows
        assert page.text.count('data-alarm="') == 25 and page.text.count("data-node=") == 110
        for _ in range(requests):  # interleaved against machine noise
            for url in lat:
                t0, c0 = time.perf_counter(), time.process_time()
                r = c.get(url, headers=headers)
                lat[url].append(time.perf_counter() - t0)
                cpu[url].append(time.process_time() - c0)
                assert r.status_code == 200
    size_kb = len(page.content) / 1024
    rows = "\n".join(f"| `GET {u}` | {np.percentile(v, 50) * 1000:.1f} | {np.percentile(v, 95) * 1000:.1f} | "
                     f"{np.percentile(cpu[u], 50) * 1000:.1f} | {np.percentile(cpu[u], 95) * 1000:.1f} |"
                     for u, v in lat.items())
    p95 = np.percentile(lat["/"], 95) * 1000
    load = os.getloadavg()[0]
    return (f"The fleet page with 1,000 assets in a 3-level tree (10 sites x 10 areas x 10 machines: 1,110 tree "
            f"nodes), 100 standing alarms (the first 25 listed with their forms), sparklines from 30 days of daily rollups; {requests} requests each, "
            f"in-process through the ASGI app with the key check (page {size_kb:.0f} kB):\n\n"
            f"| request | p50 ms | p95 ms | CPU p50 ms | CPU p95 ms |\n|---|---|---|---|---|\n{rows}\n\n"
            f"**Fleet page p95 {p95:.0f} ms** (target < 200 ms); the baseline is the same fleet as JSON. CPU is this "
            "process's CPU time per request (the server runs in its threads): the figure other processes on the "
            f"machine disturb least; the load average was {load:.1f} on {os.cpu_count()} cores during the run.\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--uploads", type=int, default=12)
    ap.add_argument("--requests", type=int, default=40)
    args = ap.parse_args()
    t0 = time.perf_counter()
    body = bench_uploads(args.uploads) + "\n" + bench_fleet_page(args.requests)
    body += f"\nRun time {time.perf_counter() - t0:.0f} s.\n"
    write_section("Service: alarms (bench_alarms.py)",
                  "Command: `.venv/bin/python benchmarks/bench_alarms.py`\n\n" + body)
    print(body)


if __name__ == "__main__":
    main()
