"""Benchmark: health reports and the dashboard.

1. Report generation for an asset with 10,000 records over the period (seeded: one analysis an
   hour, the latest record a real 30 s, 25.6 kHz WAV analysed by the service, so the spectrum and TSA
   figures are real): build the report (JSON summary, HTML with three SVG figures, PDF with a summary
   page and three figure pages) and store it; best of 3. Target: under 3 s. Baseline, in the same
   run: rendering the three figures to PNG alone (the least any report with those figures costs).
2. Fleet page ``GET /`` for 1,000 assets (each with 30 days of hourly analyses, 720,000 in all):
   server time measured in-process, p95 over 30 requests. Target: under 200 ms. Baseline, in the same
   run: ``GET /api/v1/fleet/health`` (the same fleet query as JSON, no sparklines, no HTML).

    .venv/bin/python benchmarks/bench_reports.py
"""

from __future__ import annotations

import io
import sys
import tempfile
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _results import best_of, write_section  # noqa: E402

from db.migrate import upgrade  # noqa: E402
from db.session import make_engine, session_factory  # noqa: E402
from service.fleet import assets as asset_logic  # noqa: E402
from service.access.keys import create_key  # noqa: E402
from service.curves.keys import asset_context  # noqa: E402
from service.monitor import Monitor  # noqa: E402
from service.records.derived import rebuild_derived  # noqa: E402
from service.records.documents import service_sessions  # noqa: E402
from service.records.meta import UploadMeta  # noqa: E402
from service.records.rows import row_columns  # noqa: E402
from service.settings import Settings  # noqa: E402
from tests.service.helpers import synthetic_wav  # noqa: E402


def seed(engine, asset_ids: list[int], per_asset: int, start: datetime, first_id: int = 1) -> None:
    """Records and analyses in bulk (one an hour per asset) and their rollups."""
    import sqlalchemy as sa

    from db.models import Analysis, Record

    rid = first_id
    rng = np.random.default_rng(3)
    for aid in asset_ids:
        recs, ans = [], []
        slope = rng.uniform(0.0005, 0.02)
        for i in range(per_asset):
            t = start + timedelta(hours=i)
            d = slope * i + 0.2 * rng.standard_normal()
            recs.append({"id": rid, "asset_id": aid, "recorded_at": t, "operating_hours": float(i),
                         "content_hash": f"{aid:08x}{i:056x}", "blob": "none", "filename": "seed.wav", "size_bytes": 1,
                         "fs_hz": 25600.0, "samples": 1, "channels": [], "read_options": {}, "created_at": t})
            state = "healthy" if d < 5 else ("mild" if d < 10 else "moderate")
            payload = {"wear": {"depth_um": d, "ci95_um": [d - 0.4, d + 0.4], "state": state, "calibrated": True},
                       "indicators": {"rms": 7.0 + 0.01 * i}}
            # the columns the service's row has; no document (the report and the fleet read the
            # seeded rows' columns only, and a document each would be 10,000 to 720,000 files)
            ans.append({**row_columns(payload, None, None), "record_id": rid, "asset_id": aid, "recorded_at": t,
                        "created_at": t})
            rid += 1
        with engine.begin() as c:
            c.execute(sa.insert(Record), recs)
            c.execute(sa.insert(Analysis), ans)
        with session_factory(engine)() as s:
            rebuild_derived(s, aid)
            s.commit()


def bench_report(n: int = 10_000) -> str:
    from service.reports import figures
    from service.reports.health import build_report

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-report-"))
    settings = Settings(data_dir=tmp, cache_dir=Path(__import__("os").environ.get("GEARWATCH_CACHE_DIR", tmp / "cache")))
    upgrade(settings.database)
    engine = make_engine(settings.database)
    sessions = service_sessions(settings, engine)
    with sessions() as s:
        asset = asset_logic.create_asset(s, name="big", preset="paper-gb2-stage1")
    start = datetime(2025, 1, 1, tzinfo=timezone.utc)
    seed(engine, [asset.id], n - 2, start)
    monitor = Monitor(settings, sessions)
    monitor.curve(asset_context(asset))
    end_seed = start + timedelta(hours=n - 2)
    monitor.upload(asset.id, synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0),
                   UploadMeta(baseline_depth_um=0, recorded_at=end_seed))
    monitor.upload(asset.id, synthetic_wav(6.0, 1, duration_s=30.0, fs=25600.0),
                   UploadMeta(recorded_at=end_seed + timedelta(hours=1)))
    period_end = end_seed + timedelta(hours=2)

    def build():
        with sessions() as s:
            report = build_report(s, asset.id, start, period_end)
            s.commit()
            return report

    seconds, report = best_of(3, build)
    assert report.summary["records_in_period"] == n and len(report.summary["figures"]) == 3

    # baseline: the same three figures to PNG, nothing else
    from service.analysis import views
    from service.reports.health import expected_at_sensor
    from db.models import Analysis, Record
    from sqlalchemy import select

    with sessions() as s:
        latest = s.scalar(select(Analysis).where(Analysis.asset_id == asset.id).order_by(Analysis.recorded_at.desc()))
        plot = views.plot_of(s, s.get(Record, latest.record_id))
        points = report.summary["wear_trend"]

    def png_only():
        for fig in (figures.wear_trend(points, [5, 10, 20], 20, None, "t"),
                    figures.order_spectrum(plot, expected_at_sensor(latest), "s"), figures.tsa_waveform(plot, "w")):
            fig.savefig(io.BytesIO(), format="png")

    base, _ = best_of(3, png_only)
    engine.dispose()
    return (f"Report for one asset with {n:,} records in the period (wear trend in day buckets: "
            f"{len(points)} points; spectrum and TSA from the latest record's 30 s, 25.6 kHz WAV), JSON + HTML with "
            f"3 SVG figures + a 4-page PDF ({len(report.pdf) / 1e3:.0f} kB), stored; best of 3:\n\n"
            "| step | seconds |\n|---|---|\n"
            f"| gearwatch report, all of it | {seconds:.2f} |\n| baseline: the 3 figures to PNG only | {base:.2f} |\n\n"
            f"**{seconds:.2f} s** (target < 3 s), {seconds / base:.1f}x the figures alone.\n")


def bench_fleet(n_assets: int = 1000, per_asset: int = 720) -> str:
    from fastapi.testclient import TestClient

    from service.app import create_app

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-fleet-"))
    settings = Settings(data_dir=tmp, cache_dir=tmp / "cache")
    upgrade(settings.database)
    engine = make_engine(settings.database)
    sessions = service_sessions(settings, engine)
    ids = []
    with sessions() as s:
        key = create_key(s, "bench", "read")
        for i in range(n_assets):
            ids.append(asset_logic.create_asset(s, name=f"asset-{i:04d}", preset="paper-gb2-stage1").id)
    t0 = time.perf_counter()
    seed(engine, ids, per_asset, datetime(2026, 10, 1, tzinfo=timezone.utc))
    seeded = time.perf_counter() - t0
    engine.dispose()
    page, api = [], []
    with TestClient(create_app(settings), base_url="http://localhost") as c:  # a Host the service answers
        c.cookies.set("gearwatch_key", key)
        first = c.get("/")
        assert first.status_code == 200 and first.text.count('data-asset="') == n_assets
        for _ in range(30):
            t = time.perf_counter()
            assert c.get("/").status_code == 200
            page.append(time.perf_counter() - t)
            t = time.perf_counter()
            assert c.get("/api/v1/fleet/health", headers={"X-API-Key": key}).status_code == 200
            api.append(time.perf_counter() - t)
    p95, b95 = np.percentile(page, 95) * 1e3, np.percentile(api, 95) * 1e3
    return (f"Fleet page `GET /` for {n_assets:,} assets ({n_assets * per_asset:,} analyses, one an hour for 30 days "
            f"each; seeded in {seeded:.0f} s), in-process through the ASGI app with the key check, 30 requests:\n\n"
            "| request | p50 ms | p95 ms |\n|---|---|---|\n"
            f"| gearwatch fleet page (HTML, sparklines) | {np.percentile(page, 50) * 1e3:.0f} | {p95:.0f} |\n"
            f"| baseline: `GET /api/v1/fleet/health` (JSON) | {np.percentile(api, 50) * 1e3:.0f} | {b95:.0f} |\n\n"
            f"**p95 {p95:.0f} ms** (target < 200 ms), {p95 / b95:.2f}x the JSON query.\n")


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=("report", "fleet"), help="run one part (RESULTS.md is written only for both)")
    args = ap.parse_args()
    report = bench_report() if args.only != "fleet" else ""
    print(report)
    fleet = bench_fleet() if args.only != "report" else ""
    print(fleet)
    if args.only:
        return
    write_section("Reports and dashboard (bench_reports.py)",
                  "Command: `.venv/bin/python benchmarks/bench_reports.py`\n\n" + report + "\n" + fleet)


if __name__ == "__main__":
    main()
