"""Asset and record page p95 of one code tree (run by ``bench_scale.py --storage`` once with this
checkout and once with the previous release's, its package first on the path), the blob store a
directory or (``s3``) moto's S3 server: ``RECORDS`` real uploads, then ``ROUNDS`` GETs of each page.
Times are the process's CPU milliseconds (server and client in one process: on this shared machine
wall time is mostly waiting for a core). ``uncached`` turns the per-process document cache off (every page reads its documents from the
store), where the tree has one. ``fresh``: one more upload before each round, outside the timing, so
that every asset page has a new latest analysis and a new record in its waterfall (as under
uploads: the page's first read of the newest analysis). Prints one JSON line.

    PYTHONPATH=<tree> python benchmarks/_storage_pages.py dir|s3 cached|uncached|fresh
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

RECORDS = 8
ROUNDS = 60
#: rounds with an upload before each (``fresh``): each upload costs more than its page
FRESH_ROUNDS = 40


def p95(values: list[float]) -> float:
    return statistics.quantiles(values, n=20)[-1]


def main(store: str, cache: str) -> None:
    from fastapi.testclient import TestClient

    from db.session import make_engine, session_factory
    from service.access.keys import create_key
    from service.app import create_app
    from service.settings import Settings
    from tests.conftest import _curve_cache_dir
    from tests.service.conftest import WEAR_TABLE
    from tests.service.helpers import PRESET, synthetic_wav

    if cache == "uncached":
        try:
            from service.records import documents
        except ImportError:  # the previous release: its bulk is in the database
            pass
        else:
            documents.BlobDocuments.__init__.__defaults__ = (0,)
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-pages-"))
    server = None
    blob_url = None
    if store == "s3":
        import os

        from tests.service.s3 import S3Server

        server = S3Server.start(tmp / "moto.log")
        os.environ.update(server.env)
        blob_url = server.url()
    try:
        settings = Settings(data_dir=tmp / "data", cache_dir=_curve_cache_dir(), analysis_workers=0, blob_url=blob_url,
                            allowed_hosts=["testserver"], **WEAR_TABLE)
        with TestClient(create_app(settings)) as c:
            with session_factory(make_engine(settings.database))() as s:
                key = create_key(s, "bench-pages", "admin")
            hk = {"X-API-Key": key}
            asset = c.post("/api/v1/assets", json={"name": "pages", "preset": PRESET}, headers=hk).json()
            ids = []
            for i in range(RECORDS):
                r = c.post(f"/api/v1/assets/{asset['id']}/records", headers=hk,
                           data={"operating_hours": str(10.0 * i), "recorded_at": f"2026-02-01T{i:02d}:00:00Z"},
                           files={"file": (f"r{i}.wav", synthetic_wav(1.0 * i, 200 + i, duration_s=2.0))})
                assert r.status_code == 201, r.text
                ids.append(r.json()["id"])
            times: dict[str, list[float]] = {"asset": [], "record": []}
            for i in range((FRESH_ROUNDS if cache == "fresh" else ROUNDS) + 1):
                if cache == "fresh":
                    r = c.post(f"/api/v1/assets/{asset['id']}/records", headers=hk,
                               data={"operating_hours": str(10.0 * (RECORDS + i)),
                                     "recorded_at": f"2026-02-02T{i // 60:02d}:{i % 60:02d}:00Z"},
                               files={"file": (f"f{i}.wav", synthetic_wav(1.0, 500 + i, duration_s=2.0))})
                    assert r.status_code == 201, r.text
                for name, url in (("asset", f"/assets/{asset['id']}"), ("record", f"/assets/{asset['id']}/records/{ids[i % RECORDS]}")):
                    t0 = time.process_time()  # the process's CPU: wall time here is mostly waiting for a core
                    r = c.get(url, headers=hk)
                    took = (time.process_time() - t0) * 1000
                    assert r.status_code == 200, (url, r.status_code)
                    if i:
                        times[name].append(took)
        print(json.dumps({"asset_p95_ms": p95(times["asset"]), "record_p95_ms": p95(times["record"]),
                          "asset_p50_ms": statistics.median(times["asset"])}))
    finally:
        if server is not None:
            server.stop()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
