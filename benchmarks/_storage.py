"""The storage figures of ``bench_scale.py --storage``: database bytes per record per table (indexes
included) and blob bytes per record for uploads one record-hour apart, on SQLite and PostgreSQL.

A full upload of a 30 s, 25.6 kHz record costs this shared machine over a second of analysis, so
1,000 of them would take most of an hour: the records are analysed for real a few times (``SEEDS``
distinct records), and the 1,000 uploads go through the upload's own code path
(``Monitor.upload``: staging, the claim, the record, ``store_analysis`` with its document, rollups,
alarms and latest pointer) with the analysis step replaced by one of those results, its numbers
scaled a little per upload (so no two documents or rows are byte-identical and compression sees
real-looking numbers). The raw files are a few bytes each: their size is not in the database.
"""

from __future__ import annotations

import sys
import os
import sqlite3
import tempfile
import time
import uuid
from dataclasses import replace
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from db.migrate import upgrade
from db.session import make_engine
from service.fleet import assets as asset_logic
from service.monitor import Monitor
from service.records.analyse import AnalysisDone
from service.records.documents import service_sessions
from service.records.meta import UploadMeta
from service.settings import Settings
from tests.conftest import _curve_cache_dir
from tests.service.helpers import synthetic_wav

from benchmarks._storage_answers import scaled, scaled_views

SEEDS = 3
PG_ADMIN = os.environ.get("GEARWATCH_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")


def sqlite_bytes(path: Path) -> dict[str, int]:
    """Bytes per table of a SQLite file, its indexes counted with their table (``dbstat``)."""
    con = sqlite3.connect(path)
    owner = dict(con.execute("SELECT name, tbl_name FROM sqlite_master WHERE type IN ('table', 'index')"))
    out: dict[str, int] = {}
    for name, size in con.execute("SELECT name, SUM(pgsize) FROM dbstat GROUP BY name"):
        table = owner.get(name, name)
        out[table] = out.get(table, 0) + int(size)
    con.close()
    return out


def pg_bytes(url: str) -> dict[str, int]:
    """Bytes per table of a PostgreSQL database: pg_total_relation_size (heap, TOAST and indexes)."""
    engine = make_engine(url)
    with engine.connect() as c:
        rows = c.execute(sa.text("SELECT relname, pg_total_relation_size(oid) FROM pg_class "
                                 "WHERE relkind = 'r' AND relnamespace = 'public'::regnamespace")).all()
    engine.dispose()
    return {name: int(size) for name, size in rows}


def _pg_database() -> str:
    admin = sa.create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT")
    name = f"gw_bench_storage_{uuid.uuid4().hex[:8]}"
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return PG_ADMIN.rsplit("/", 1)[0] + f"/{name}"


def _drop_pg(url: str) -> None:
    admin = sa.create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'DROP DATABASE IF EXISTS "{url.rsplit("/", 1)[1]}" WITH (FORCE)'))
    admin.dispose()


def analysed(record_s: float, fs: float) -> list[AnalysisDone]:
    """``SEEDS`` records analysed for real (their wear estimated against the twin curve)."""
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-storage-seed-"))
    settings = Settings(data_dir=tmp, cache_dir=_curve_cache_dir(), analysis_workers=0)
    upgrade(settings.database)
    sessions = service_sessions(settings)
    with sessions() as s:
        asset_id = asset_logic.create_asset(s, name="seed", preset="paper-gb2-stage1").id
    monitor = Monitor(settings, sessions)
    got: list[AnalysisDone] = []
    run = monitor.intake.run_analysis
    monitor.intake.run_analysis = lambda job: got.append(run(job)) or got[-1]
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    for i in range(SEEDS):
        monitor.upload(asset_id, synthetic_wav(2.0 * i, 100 + i, duration_s=record_s, fs=fs),
                       UploadMeta(recorded_at=t0 + timedelta(hours=i), operating_hours=float(i),
                                  baseline_depth_um=0.0 if i == 0 else None))
    monitor.close()
    return got


def fill(settings: Settings, done: list[AnalysisDone], n: int, measure: Any) -> tuple[dict[str, int], float]:
    """``n`` uploads one record-hour apart through ``Monitor.upload``, each analysis one of
    ``done`` scaled, after one more that stores what only the first upload adds (the asset's twin
    curve); ``measure()`` after that one, and the seconds the ``n`` took."""
    sessions = service_sessions(settings)
    with sessions() as s:
        asset_id = asset_logic.create_asset(s, name="bench", preset="paper-gb2-stage1").id
    monitor = Monitor(settings, sessions)
    counter = {"i": 0}

    def fake(job: Any) -> AnalysisDone:
        i = counter["i"]
        counter["i"] += 1
        base = done[i % len(done)]
        f = 1.0 + 1e-4 * (i + 1)
        return replace(base, payload=scaled(base.payload, f), measured=scaled(base.measured, f),
                       views=scaled_views(base.views, f))

    monitor.intake.run_analysis = fake
    t0 = datetime(2026, 3, 1, tzinfo=timezone.utc)
    before: dict[str, int] = {}
    start = time.perf_counter()
    for i in range(n + 1):
        monitor.upload(asset_id, b"RIFF" + i.to_bytes(8, "little"), UploadMeta(
            filename="r.wav", recorded_at=t0 + timedelta(hours=i), operating_hours=float(i)))
        if i == 0:
            before = measure()
            start = time.perf_counter()
    took = time.perf_counter() - start
    monitor.close()
    return before, took


def per_record(before: dict[str, int], after: dict[str, int], n: int) -> dict[str, float]:
    return {t: (after.get(t, 0) - before.get(t, 0)) / n for t in sorted(set(after) | set(before))
            if after.get(t, 0) != before.get(t, 0)}


def storage_figures(n: int, record_s: float, fs: float) -> dict[str, Any]:
    """Per database: bytes per record per table, total; blob bytes per record (documents)."""
    from service.records.rows import metrics_of

    done = analysed(record_s, fs)
    out: dict[str, Any] = {"uploads": n, "metrics": metrics_of(done[-1].payload)}
    for db in ("sqlite", "postgresql"):
        tmp = Path(tempfile.mkdtemp(prefix=f"gearwatch-bench-storage-{db}-"))
        url = f"sqlite:///{tmp / 'gearwatch.db'}" if db == "sqlite" else _pg_database()
        try:
            settings = Settings(data_dir=tmp, cache_dir=_curve_cache_dir(), database_url=url, analysis_workers=0)
            upgrade(settings.database)
            measure = (lambda: sqlite_bytes(tmp / "gearwatch.db")) if db == "sqlite" else (lambda: pg_bytes(url))
            before, took = fill(settings, done, n, measure)
            if db == "sqlite":
                con = sqlite3.connect(tmp / "gearwatch.db")
                con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                con.close()
            tables = per_record(before, measure(), n)
            docs = sum(p.stat().st_size for p in (tmp / "blobs" / "analyses").rglob("*") if p.is_file()) * n / (n + 1)
            out[db] = {"tables": tables, "total": sum(tables.values()), "blob_bytes_per_record": docs / n,
                       "upload_s": took / n}
        finally:
            if db == "postgresql":
                _drop_pg(url)
    return out


#: the previous layout's hour-bucket trend: hourly rollup rows, one per record at one record an hour
PREVIOUS_HOUR_TREND = ("SELECT hour, sum(n), sum(total), min(vmin), max(vmax), min(lo), max(hi) FROM previous_rollups "
                       "WHERE asset_id = :a AND metric = :m AND hour <= :last GROUP BY hour ORDER BY hour")


def trend_figures(metrics: dict[str, list[float]], assets: int = 1000, per_asset: int = 1000,
                  rounds: int = 100) -> dict[str, Any]:
    """Trend p95 (ms of the process's CPU time: on this shared machine wall time is mostly waiting
    for a core) at ``assets * per_asset`` analyses (SQLite) one record-hour apart, each with
    the compact metrics of a real analysis: every record (no bucket), hour and day buckets, over
    one asset's whole run; beside it the previous layout's hour query over per-record hourly
    rollup rows, in the same run."""
    from db.compact import encode_metrics
    from service.fleet.trends import hour_of, trend
    from service.records.derived import rebuild_derived

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-trend-"))
    settings = Settings(data_dir=tmp, cache_dir=_curve_cache_dir())
    upgrade(settings.database)
    sessions = service_sessions(settings)
    with sessions() as s:
        asset_id = asset_logic.create_asset(s, name="trend", preset="paper-gb2-stage1").id
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    con = sqlite3.connect(tmp / "gearwatch.db")  # foreign keys off: analyses of assets that are numbers only
    con.execute("CREATE TABLE previous_rollups AS SELECT * FROM metric_rollups WHERE 0")
    rng = np.random.default_rng(0)
    for a in range(assets):
        rows = []
        for i in range(per_asset):
            depth = 5.0 + 0.01 * i + rng.normal(0, 0.5)
            m = dict(metrics, wear_depth_um=[depth, depth - 2.0, depth + 2.0])
            t = t0 + timedelta(hours=i)
            rows.append((a * per_asset + i + 1, asset_id + a, t.strftime("%Y-%m-%d %H:%M:%S.%f"), "healthy", depth,
                         depth - 2.0, depth + 2.0, 0, encode_metrics(m), "bench", t.strftime("%Y-%m-%d %H:%M:%S.%f")))
            if a == 0:
                con.execute("INSERT INTO previous_rollups (asset_id, metric, n, total, vmin, vmax, lo, hi, hour) "
                            "VALUES (?, 'wear_depth_um', 1, ?, ?, ?, ?, ?, ?)",
                            (asset_id, depth, depth, depth, depth - 2.0, depth + 2.0, hour_of(t)))
        con.executemany("INSERT INTO analyses (record_id, asset_id, recorded_at, state, wear_depth_um, wear_lo_um, "
                        "wear_hi_um, calibrated, metrics, code_version, created_at) VALUES (?,?,?,?,?,?,?,?,?,?,?)", rows)
        con.commit()
    con.close()
    end = t0 + timedelta(hours=per_asset)
    out: dict[str, Any] = {"analyses": assets * per_asset}
    with sessions() as s:
        rebuild_derived(s, asset_id)
        s.commit()
        for name, bucket in (("every record", None), ("hour", "hour"), ("day", "day")):
            times = []
            for _ in range(rounds + 1):
                t = time.process_time()
                points = trend(s, asset_id, "wear_depth_um", t0, end, bucket)["points"]
                times.append((time.process_time() - t) * 1000)
            out[name] = {"p95_ms": float(np.percentile(times[1:], 95)), "points": len(points)}
        times = []
        for _ in range(rounds + 1):
            t = time.process_time()
            rows = s.execute(sa.text(PREVIOUS_HOUR_TREND), {"a": asset_id, "m": "wear_depth_um",
                                                             "last": hour_of(end)}).all()
            times.append((time.process_time() - t) * 1000)
        out["previous hour"] = {"p95_ms": float(np.percentile(times[1:], 95)), "points": len(rows)}
    return out


def page_figures(previous: Path | None, rounds: int = 2) -> dict[str, dict[str, float]]:
    """Asset and record page CPU p95 (ms) per code tree, blob store and document cache
    (``benchmarks/_storage_pages.py`` in a process of its own per run), the trees' runs interleaved
    ``rounds`` times; per case the median over rounds of each p95."""
    import json
    import subprocess

    root = Path(__file__).resolve().parents[1]
    cases = [("this layout", root, store, cache) for store in ("dir", "s3") for cache in ("cached", "uncached")]
    if previous is not None:
        cases += [("previous layout", previous, store, "cached") for store in ("dir", "s3")]
    got: dict[str, list[dict[str, float]]] = {}
    for _ in range(rounds):
        for label, tree, store, cache in cases:
            run = subprocess.run([sys.executable, str(root / "benchmarks" / "_storage_pages.py"), store, cache],
                                 cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True,
                                 check=True)
            name = f"{label}, {store}, {cache}" if tree == root else f"{label}, {store} (bulk in the database)"
            got.setdefault(name, []).append(json.loads(run.stdout.strip().splitlines()[-1]))
    return {k: {m: float(np.median([r[m] for r in v])) for m in v[0]} for k, v in got.items()}


def fresh_page_figures(trees: list[tuple[str, Path]], rounds: int = 2) -> dict[str, dict[str, float]]:
    """Asset and record page CPU (ms) per code tree (label, checkout) and blob store, a new upload
    before each request (``benchmarks/_storage_pages.py ... fresh``, a process of its own per run),
    the runs interleaved ``rounds`` times, the order reversed every other round; per case the
    median over rounds of each figure."""
    import json
    import subprocess

    root = Path(__file__).resolve().parents[1]
    cases = [(label, tree, store) for store in ("dir", "s3") for label, tree in trees]
    got: dict[str, list[dict[str, float]]] = {}
    for r in range(rounds):
        for label, tree, store in (cases if r % 2 == 0 else cases[::-1]):
            run = subprocess.run([sys.executable, str(root / "benchmarks" / "_storage_pages.py"), store, "fresh"],
                                 cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True, text=True)
            if run.returncode != 0:
                raise SystemExit(f"the pages on {tree} failed:\n{run.stderr[-4000:]}")
            got.setdefault(f"{label}, {store}", []).append(json.loads(run.stdout.strip().splitlines()[-1]))
            print(label, store, got[f"{label}, {store}"][-1], flush=True)
    return {k: {m: float(np.median([x[m] for x in v])) for m in v[0]} for k, v in got.items()}


def answer_figures(previous: Path, n: int, sample: int, record_s: float, fs: float) -> dict[str, Any]:
    """The API's answers for ``n`` uploads one record-hour apart (``benchmarks/_storage_answers.py``),
    the same analyses on the previous layout's tree and on this one, each in a process of its own:
    the requests asked, those answered identically (clocks, the code version and the data
    directory taken out as ``compare_answers.py`` does) and the first differences."""
    import json
    import pickle
    import subprocess
    from dataclasses import asdict

    from benchmarks.compare_answers import _differences, _normalised

    root = Path(__file__).resolve().parents[1]
    seeds = Path(tempfile.mkdtemp(prefix="gearwatch-bench-answers-seeds-")) / "seeds.pickle"
    seeds.write_bytes(pickle.dumps([asdict(d) for d in analysed(record_s, fs)]))
    got = {}
    for label, tree in (("previous", previous), ("this", root)):
        run = subprocess.run([sys.executable, str(root / "benchmarks" / "_storage_answers.py"), str(seeds), str(n),
                              str(sample)], cwd=tree, env={**os.environ, "PYTHONPATH": str(tree)}, capture_output=True,
                             text=True)
        if run.returncode != 0:
            raise SystemExit(f"the answers on {tree} failed:\n{run.stderr[-4000:]}")
        out = json.loads(run.stdout.strip().splitlines()[-1])
        got[label] = _normalised(out["answers"], [out["tmp"], str(tree)])
    before, after = got["previous"], got["this"]
    asked = sorted(set(before) | set(after))
    same = [k for k in asked if before.get(k) == after.get(k)]
    diffs = {k: (["only in this layout"] if k not in before else ["only in the previous layout"] if k not in after
                 else _differences(before[k], after[k]))
             for k in asked if k not in same}
    routes = {k.rsplit(" record ", 1)[0] for k in asked}
    return {"uploads": n, "records_sampled": sample, "routes": len(routes), "asked": len(asked), "same": len(same),
            "ok": sum(1 for k in same if after[k][0] == 200), "differences": diffs}


def capacity_rows(per_record_db: float, per_record_docs: float) -> list[str]:
    """docs/scaling.md's capacity rows of the database and the documents, at one record an hour."""
    out = []
    for label, per in (("database growth per year", per_record_db), ("analysis documents per year", per_record_docs)):
        cells = [f"{assets * 24 * 365 * per / 1e12:.2g} TB" for assets in (1_000, 10_000, 100_000)]
        out.append(f"| {label} ({per / 1000:.1f} kB/record) | " + " | ".join(cells) + " |")
    return out


def section(command: str, storage: dict[str, Any], trends: dict[str, Any], pages: dict[str, dict[str, float]]) -> str:
    n = storage["uploads"]
    lines = [f"Command: {command}", "",
             f"{n} uploads one record-hour apart through the upload's code path (``Monitor.upload``), the analysis "
             f"step replaced by {SEEDS} real analyses of 30 s, 25.6 kHz records scaled per upload "
             "(``benchmarks/_storage.py`` says why); database bytes per record per table, indexes included "
             "(SQLite: ``dbstat``; PostgreSQL: ``pg_total_relation_size``), after one upload that stores the "
             "asset's twin curve.", "", "| table | SQLite B/record | PostgreSQL B/record |", "|---|---|---|"]
    tables = sorted(set(storage["sqlite"]["tables"]) | set(storage["postgresql"]["tables"]))
    for t in tables:
        lines.append(f"| {t} | {storage['sqlite']['tables'].get(t, 0):.0f} | "
                     f"{storage['postgresql']['tables'].get(t, 0):.0f} |")
    lines.append(f"| **all** | **{storage['sqlite']['total']:.0f}** | **{storage['postgresql']['total']:.0f}** |")
    lines += ["", f"Blob bytes per record (the analysis document): {storage['sqlite']['blob_bytes_per_record']:.0f}; "
              f"upload wall time with the analysis replaced: SQLite {storage['sqlite']['upload_s'] * 1000:.0f} ms, "
              f"PostgreSQL {storage['postgresql']['upload_s'] * 1000:.0f} ms (shared machine).", "",
              f"Trends at {trends['analyses']:,} analyses (SQLite), one asset's {trends['every record']['points']} "
              "records, CPU ms p95:", "", "| trend | p95 ms | points |", "|---|---|---|"]
    for k in ("every record", "hour", "day", "previous hour"):
        label = "hour, previous layout's query (a rollup row per record)" if k == "previous hour" else k
        lines.append(f"| {label} | {trends[k]['p95_ms']:.1f} | {trends[k]['points']} |")
    lines += ["", "Asset and record page, process CPU ms p95 (median of the rounds; no upload load):", "",
              "| code, blob store, document cache | asset page | record page |", "|---|---|---|"]
    for k, v in pages.items():
        lines.append(f"| {k} | {v['asset_p95_ms']:.1f} | {v['record_p95_ms']:.1f} |")
    lines += ["", "Capacity at one record an hour per asset (1k / 10k / 100k assets), from the PostgreSQL figure:", "",
              "| | 1k | 10k | 100k |", "|---|---|---|---|",
              *capacity_rows(storage["postgresql"]["total"], storage["sqlite"]["blob_bytes_per_record"])]
    return "\n".join(lines)
