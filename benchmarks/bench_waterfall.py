"""Benchmark: the waterfall of an asset's order spectra over 200 records.

One real analysed record (a 30 s, 25.6 kHz WAV of the paper's gearbox, uploaded in-process), then
199 more records of the asset with that record's stored view data, each order spectrum scaled by
its own factor (other bytes, the same size and shape: the stored spectra a waterfall reads are
what is timed, not the analyses). In-process through the ASGI app with the key check, the p50 and
p95 of repeated requests of

- ``GET /api/v1/assets/{id}/spectra?kind=order&limit=200`` (the spectra as JSON),
- ``GET /assets/{id}/waterfall?records=200`` (the figure, SVG),
- and as the baseline, in the same run: the same 200 spectra fetched as a client had to before,
  one ``GET /api/v1/records/{id}/plot`` per record.

Target: the waterfall over 200 records p95 < 200 ms.

    .venv/bin/python benchmarks/bench_waterfall.py [--records 200] [--requests 30]
"""

from __future__ import annotations

import argparse
import io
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
from db.models import Analysis, Record  # noqa: E402
from service.records.documents import service_sessions  # noqa: E402
from service.records.rows import analysis_row  # noqa: E402
from sqlalchemy import select  # noqa: E402
from service.access.keys import create_key  # noqa: E402
from service.app import create_app  # noqa: E402
from service.fleet import assets as asset_logic  # noqa: E402
from service.monitor import Monitor  # noqa: E402
from service.records.meta import UploadMeta  # noqa: E402
from service.settings import Settings  # noqa: E402
from tests.service.helpers import synthetic_wav  # noqa: E402


def _scaled(data: bytes, factor: float) -> bytes:
    """Stored view data with the order spectrum scaled by ``factor``."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["order_amplitude"] = (arrays["order_amplitude"] * factor).astype(np.float32)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def seed(records: int) -> tuple[Settings, int, str]:
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-waterfall-"))
    settings = Settings(data_dir=tmp, cache_dir=ROOT / "build" / "bench-cache", analysis_workers=0)
    upgrade(settings.database)
    sessions = service_sessions(settings)
    with sessions() as s:
        key = create_key(s, "bench-waterfall", "read")
        asset_id = asset_logic.create_asset(s, name="bench", preset="paper-gb2-stage1").id
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    monitor = Monitor(settings, sessions)
    first = monitor.upload(asset_id, synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0),
                           UploadMeta(baseline_depth_um=0, recorded_at=t0, operating_hours=0.0))
    monitor.close()
    with sessions() as s:
        original = s.get(Record, first.record.id)
        analysis = s.scalar(select(Analysis).where(Analysis.record_id == original.id))
        columns = {c.key: getattr(original, c.key) for c in Record.__table__.columns if c.key != "id"}
        for i in range(1, records):
            rec = Record(**{**columns, "recorded_at": t0 + timedelta(days=i), "operating_hours": 24.0 * i,
                            "content_hash": f"{i:064x}"})
            s.add(rec)
            s.flush()
            s.add(analysis_row(rec, analysis.payload, analysis.full_measured, analysis.curve_hash,
                               _scaled(analysis.views, 1.0 + i / records)))
        s.commit()
    return settings, asset_id, key


def _timed(fn, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(wall, process CPU) ms of ``n`` calls after a warm one."""
    fn()
    wall, cpu = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - t0) * 1000)
        cpu.append((time.process_time() - c0) * 1000)
    return np.asarray(wall), np.asarray(cpu)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--records", type=int, default=200)
    ap.add_argument("--requests", type=int, default=30)
    args = ap.parse_args()
    from fastapi.testclient import TestClient

    t_start = time.perf_counter()
    settings, asset_id, key = seed(args.records)
    headers = {"X-API-Key": key}
    n = args.records
    with TestClient(create_app(settings), base_url="http://localhost") as c:  # a Host the service answers
        ids = [d["record_id"] for d in c.get(f"/api/v1/assets/{asset_id}/spectra", params={"limit": n},
                                             headers=headers).json()["data"]]
        assert len(ids) == n, len(ids)

        def spectra() -> None:
            r = c.get(f"/api/v1/assets/{asset_id}/spectra", params={"kind": "order", "limit": n}, headers=headers)
            assert r.status_code == 200 and r.json()["count"] == n

        svg_kb = [0.0]

        def figure() -> None:
            r = c.get(f"/assets/{asset_id}/waterfall", params={"records": n}, headers=headers)
            assert r.status_code == 200 and r.text.count('class="trace"') == n
            svg_kb[0] = len(r.content) / 1024

        def per_record() -> None:
            for rid in ids:
                assert c.get(f"/api/v1/records/{rid}/plot", headers=headers).status_code == 200

        runs = [("`GET /api/v1/assets/{id}/spectra?kind=order&limit=%d`" % n, _timed(spectra, args.requests)),
                ("`GET /assets/{id}/waterfall?records=%d` (SVG, KB kB)" % n, _timed(figure, args.requests)),
                ("baseline: %d x `GET /api/v1/records/{id}/plot`" % n, _timed(per_record, max(3, args.requests // 6)))]
    lines = [f"| {label.replace('KB', f'{svg_kb[0]:.0f}')} | {len(w)} | {np.percentile(w, 50):.1f} | "
             f"{np.percentile(w, 95):.1f} | {np.percentile(c, 50):.1f} | {np.percentile(c, 95):.1f} |"
             for label, (w, c) in runs]
    p95 = max(np.percentile(runs[0][1][0], 95), np.percentile(runs[1][1][0], 95))
    cpu95 = max(np.percentile(runs[0][1][1], 95), np.percentile(runs[1][1][1], 95))
    body = (f"The order spectra of {n} records of one asset (stored view data of a real 30 s, 25.6 kHz analysis, "
            "each copy scaled), in-process through the ASGI app with the key check:\n\n"
            "| request | requests | p50 ms | p95 ms | CPU p50 ms | CPU p95 ms |\n|---|---|---|---|---|---|\n"
            + "\n".join(lines) +
            f"\n\n**Waterfall over {n} records p95 {p95:.0f} ms wall, {cpu95:.0f} ms CPU** (the slower of the JSON "
            f"and the figure; target < 200 ms); the baseline takes "
            f"{np.percentile(runs[2][1][0], 50) / np.percentile(runs[0][1][0], 50):.0f}x the JSON's median. CPU is the "
            "process's CPU time per request, the figure the machine's other processes disturb least; load average "
            f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; run time "
            f"{time.perf_counter() - t_start:.0f} s.\n")
    write_section("Service: waterfall (bench_waterfall.py)",
                  "Command: `.venv/bin/python benchmarks/bench_waterfall.py`\n\n" + body)
    print(body)


if __name__ == "__main__":
    main()
