"""The fleet-page measurement of bench_alarms.py: seed 1,000 assets in a 3-level tree and time
``GET /`` against ``GET /api/v1/fleet/health``, in-process. Imports only what every revision since
the fleet page has, so the same code also times an older revision's page (``--tree DIR``: a source
tree of that revision, extracted by bench_alarms.py; prints the figures as JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np

ASSETS = 1000
ALARMS = 100


def seed(settings: Any) -> str:
    """1,000 assets in 10 x 10 x 10, each with one record, its analysis, 30 days of daily rollups and
    the latest-analysis pointer; where the schema has them, the paths and 100 standing alarms with
    their raised events. Returns a read key."""
    import sqlalchemy as sa

    from db import models
    from db.migrate import upgrade
    from db.session import make_engine
    from service.access.keys import create_key

    from _storage_sessions import sessions_of

    upgrade(settings.database)
    engine = make_engine(settings.database)
    hierarchy = hasattr(models, "Alarm")
    # a compact row names its document (none here: the fleet views read the row's columns); before,
    # the analysis object was a column of the row
    bulk_in_row = not hasattr(models.Analysis, "doc")
    now = datetime.now(timezone.utc)
    rng = np.random.default_rng(3)
    states = ("healthy", "mild", "moderate", "severe", "local fault suspected")
    rows: dict[Any, list[dict[str, Any]]] = {t: [] for t in (models.Asset, models.Record, models.Analysis,
                                                              models.AssetLatest, models.DailyRollup)}
    if hierarchy:
        rows[models.Alarm], rows[models.AlarmEvent] = [], []
    for i in range(ASSETS):
        aid = i + 1
        asset = {"id": aid, "name": f"gb-{i:04d}", "preset": "paper-gb2-stage1", "thresholds_um": [5, 10, 20],
                 "wear_limit_um": 20.0, "tags": [], "sensor": {}, "created_at": now, "updated_at": now}
        if hierarchy:
            asset["path"] = f"site-{i // 100}/area-{i // 10 % 10}/gb-{i % 10}"
        rows[models.Asset].append(asset)
        t = now - timedelta(hours=float(rng.uniform(1, 100)))
        d = float(rng.uniform(0, 15))
        rows[models.Record].append({"id": aid, "asset_id": aid, "recorded_at": t, "content_hash": f"{aid:064x}",
                                    "blob": f"x/{aid}", "filename": "r.wav", "size_bytes": 1, "fs_hz": 25600.0,
                                    "samples": 1, "channels": [], "read_options": {}, "created_at": t})
        rows[models.Analysis].append({"id": aid, "record_id": aid, "asset_id": aid, "recorded_at": t,
                                      "state": states[i % 5], "wear_depth_um": d, "wear_lo_um": d - 0.5,
                                      "wear_hi_um": d + 0.5, "calibrated": True,
                                      "metrics": {"wear_depth_um": [d, d - 0.5, d + 0.5]}, "code_version": "bench",
                                      "created_at": t} | ({"payload": {}} if bulk_in_row else {}))
        hour = int(t.timestamp() // 3600)
        rows[models.AssetLatest].append({"asset_id": aid, "analysis_id": aid, "recorded_at": t, "hour": hour})
        for k in range(30):
            v = d * (1 - k / 60)
            rows[models.DailyRollup].append({"asset_id": aid, "metric": "wear_depth_um", "day": hour // 24 - k, "n": 1,
                                             "total": v, "vmin": v, "vmax": v, "lo": v - 0.5, "hi": v + 0.5})
        if hierarchy and i % (ASSETS // ALARMS) == 3:
            level = "danger" if i % 20 == 3 else "alert"
            n = len(rows[models.Alarm]) + 1
            rows[models.Alarm].append({"id": n, "asset_id": aid, "rule": "wear", "rule_path": "",
                                       "metric": "wear_depth_um", "level": level, "state": "active", "value": d,
                                       "raised_at": t, "raised_record_id": aid})
            rows[models.AlarmEvent].append({"alarm_id": n, "asset_id": aid, "kind": "raised", "key": "raised", "at": t,
                                            "level": level, "value": d, "record_id": aid, "created_at": t})
    with engine.begin() as c:
        for table, batch in rows.items():
            c.execute(sa.insert(table), batch)
    refresh = None
    if hasattr(models.AssetLatest, "wear_spark_um"):  # kept beside the latest pointer when an analysis is stored
        from service.fleet.sparklines import refresh
    with sessions_of(settings, engine)() as s:
        key = create_key(s, "bench", "read")
        for aid in range(1, ASSETS + 1) if refresh is not None else ():
            refresh(s, aid)
        s.commit()
    engine.dispose()
    return key


def measure(requests: int) -> dict[str, Any]:
    """Seed a fresh database and time both requests, interleaved: wall and process CPU per request,
    milliseconds; the page's size and rows."""
    from fastapi.testclient import TestClient
    from sqlalchemy import event

    import service.app
    from service.settings import Settings

    # the app as `gearwatch serve` makes it, where the revision has that function
    create_app = getattr(service.app, "create_served_app", service.app.create_app)

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-fleet-"))
    settings = Settings(data_dir=tmp, cache_dir=tmp / "cache", analysis_workers=0)
    headers = {"X-API-Key": seed(settings)}
    urls = ("/", "/api/v1/fleet/health")
    wall: dict[str, list[float]] = {u: [] for u in urls}
    cpu: dict[str, list[float]] = {u: [] for u in urls}
    queries: dict[str, list[int]] = {u: [] for u in urls}
    app = create_app(settings)
    with TestClient(app, base_url="http://localhost") as c:  # a Host the service answers
        count = [0]
        event.listen(app.state.sessions.kw["bind"], "before_cursor_execute",
                     lambda *a, **k: count.__setitem__(0, count[0] + 1))
        page = c.get("/", headers=headers)
        assert page.status_code == 200 and page.text.count("data-asset=") == ASSETS, page.status_code
        for _ in range(requests):  # interleaved against machine noise
            for url in urls:
                count[0] = 0
                t0, c0 = time.perf_counter(), time.process_time()
                assert c.get(url, headers=headers).status_code == 200
                wall[url].append((time.perf_counter() - t0) * 1000)
                cpu[url].append((time.process_time() - c0) * 1000)
                queries[url].append(count[0])
    return {"wall": wall, "cpu": cpu, "queries": queries, "page_kb": len(page.content) / 1024,
            "alarms": page.text.count('data-alarm="'), "nodes": page.text.count("data-node=")}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--tree", required=True, help="the source tree whose page to time")
    ap.add_argument("--requests", type=int, default=40)
    args = ap.parse_args()
    sys.path.insert(0, args.tree)
    print(json.dumps(measure(args.requests)))
