"""The load-insensitive measurement of the asset page for bench_pages.py: one asset with real
analysed records (30 s, 25.6 kHz WAV of the paper's gearbox, uploaded in-process), then ``GET
/assets/{id}`` in-process through the ASGI app with the key check: per request the wall time, the
process CPU time and the number of SQL statements. Imports only what every revision since the stored
view data has, so the same code also measures another revision's page (``--tree DIR``: a source
tree of it; prints the figures as JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def measure(requests: int, records: int, cache_dir: str, data_dir: str | None = None) -> dict[str, Any]:
    from datetime import datetime, timedelta, timezone

    from fastapi.testclient import TestClient
    from sqlalchemy import event

    from db.migrate import upgrade
    from service.fleet import assets as asset_logic
    from service.app import create_app
    from service.access.keys import create_key
    from service.monitor import Monitor
    from service.records.meta import UploadMeta
    from service.settings import Settings
    from tests.service.helpers import synthetic_wav, variant

    from _storage_sessions import sessions_of

    tmp = Path(data_dir or tempfile.mkdtemp(prefix="gearwatch-bench-asset-page-"))
    settings = Settings(data_dir=tmp, cache_dir=Path(cache_dir), analysis_workers=0)
    seeded = settings.database.startswith("sqlite") and (tmp / "gearwatch.db").exists()
    upgrade(settings.database)
    sessions = sessions_of(settings)
    with sessions() as s:
        key = create_key(s, f"bench-{time.time_ns()}", "read")
        asset_id = 1 if seeded else asset_logic.create_asset(s, name="bench", preset="paper-gb2-stage1").id
    if not seeded:  # a data directory of an earlier run is used as it is (for profiling)
        monitor = Monitor(settings, sessions)
        t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
        monitor.upload(asset_id, synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0),
                       UploadMeta(baseline_depth_um=0, recorded_at=t0, operating_hours=0.0))
        base = synthetic_wav(4.0, 1, duration_s=30.0, fs=25600.0)
        for i in range(1, records):
            monitor.upload(asset_id, variant(base, i), UploadMeta(recorded_at=t0 + timedelta(hours=i),
                                                                  operating_hours=float(i)))
        monitor.close()
    headers = {"X-API-Key": key}
    url = f"/assets/{asset_id}"
    wall, cpu, queries = [], [], []
    app = create_app(settings)
    with TestClient(app, base_url="http://localhost") as c:  # a Host the service answers
        engine = app.state.sessions.kw["bind"]
        count = [0]
        event.listen(engine, "before_cursor_execute", lambda *a, **k: count.__setitem__(0, count[0] + 1))
        page = c.get(url, headers=headers)
        assert page.status_code == 200 and "Order spectrum of the latest record" in page.text, page.text[:300]
        for _ in range(requests):
            count[0] = 0
            w0, c0 = time.perf_counter(), time.process_time()
            assert c.get(url, headers=headers).status_code == 200
            wall.append((time.perf_counter() - w0) * 1000)
            cpu.append((time.process_time() - c0) * 1000)
            queries.append(count[0])
    return {"wall": wall, "cpu": cpu, "queries": queries, "page_kb": len(page.content) / 1024, "records": records}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--tree", required=True, help="the source tree whose page to time")
    ap.add_argument("--requests", type=int, default=30)
    ap.add_argument("--records", type=int, default=40)
    ap.add_argument("--cache-dir", required=True)
    ap.add_argument("--data-dir", help="seed here, or use what an earlier run seeded here")
    args = ap.parse_args()
    sys.path.insert(0, args.tree)
    print(json.dumps(measure(args.requests, args.records, args.cache_dir, data_dir=args.data_dir)))
