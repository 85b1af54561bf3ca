"""Queued mode against embedded mode, and the S3 blob store beside the directory store, on this
machine, in one run.

For each mode, ``--uploads`` distinct records (2 s synthetic WAVs of the paper's stage 1) are
uploaded by ``--clients`` clients to one ``gearwatch serve``; measured: uploads/s (records
analysed over the time from the first upload to the last analysis) and the p95 latency from an
upload's start to its analysis being stored (embedded: the 201; queued: the analysis row's time).
Modes: embedded (the API's own process pool, GEARWATCH_ANALYSIS_WORKERS=2), queued with 1 worker
and with 2 workers (``gearwatch worker --processes 1 --threads 1`` each, Redis). Then the queue's
overhead per job: enqueue to start on an empty queue, from no-op jobs (a record already analysed):
the job's start is the worker's log line, its enqueue the benchmark's clock.

    .venv/bin/python benchmarks/bench_scale.py --uploads 24 --clients 4

The blob stores (``--stores``): queued with 1 worker on the directory store and on an
S3 store (moto's standalone server, the tests' local S3 server, started on a free port;
``GEARWATCH_BLOB_URL=s3://...``), uploads/s of both in the same run, and per record: the CPU
seconds of the API's and of the worker's processes (their process trees, from /proc), the
database's growth (PostgreSQL's table and index sizes) and the blob bytes. ``--record-s`` and
``--fs`` give the records' length and rate (the capacity model of docs/scaling.md uses a fleet's
30 s records at 25.6 kHz). ``--quick`` runs only the store modes, with 6 uploads by 2 clients:

    .venv/bin/python benchmarks/bench_scale.py --stores --quick --record-s 30 --fs 25600

Analysed records per second per worker core (``--per-core``, the figure docs/scaling.md sizes the
workers by): distinct 30 s, 25.6 kHz records (``--record-s``, ``--fs``) of the paper's gearbox, with
a tacho (vibration + tacho WAV) and without (the same vibration alone), accepted as queued mode
accepts them and analysed by the queue worker's job (``service.jobs.queued.analyse_record``: the raw
file read from the blob store, the analysis against the built twin curve, the analysis, views and
rollups stored in PostgreSQL) in this process, the analysis in the job's own thread
(``GEARWATCH_ANALYSIS_WORKERS=0``): one core's work, measured as the process's CPU seconds per job
(PostgreSQL's own CPU, a few ms per record, is not in it). Baseline in the same run, interleaved:
the least a worker does per record, the file read and one rfft of its vibration. ``--records`` of
each kind; the kinds alternate against machine noise:

    nice -n 10 .venv/bin/python benchmarks/bench_scale.py --per-core --records 8 --record-s 30 --fs 25600

The storage layouts' API answers (``--storage-answers``, ``benchmarks/_storage.py`` and
``_storage_answers.py``): ``--uploads`` uploads one record-hour apart with the same analyses on the
previous layout's checkout (``--previous``) and on this one, then every ``GET /api/v1`` route of
the asset and of ``--sample`` of its records, compared:

    .venv/bin/python benchmarks/bench_scale.py --storage-answers --uploads 1000 --record-s 30 --fs 25600 --previous DIR

The database is one created for the run on the machine's PostgreSQL (127.0.0.1:5432), the Redis one
the benchmark starts on a free port. Writes its section(s) of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import sys
import tempfile
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx  # noqa: E402
from sqlalchemy import select  # noqa: E402

from benchmarks._results import write_section  # noqa: E402
from db.migrate import upgrade  # noqa: E402
from db.models import Analysis  # noqa: E402
from db.session import make_engine, session_factory  # noqa: E402
from service.access.keys import create_key  # noqa: E402
from service.jobs.queue import ANALYSE, Queue  # noqa: E402
from service.settings import Settings  # noqa: E402
from tests.service.helpers import PRESET, synthetic_wav, variant  # noqa: E402
from tests.service.queue_cluster import Cluster, RedisServer, shared_postgres_database  # noqa: E402
from tests.service.s3 import S3Server  # noqa: E402

PG_ADMIN = os.environ.get("GEARWATCH_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")


def p95(values: list[float]) -> float:
    return statistics.quantiles(values, n=20)[-1] if len(values) > 1 else values[0]


def session_cpu_s(sid: int) -> float:
    """CPU seconds (user + system, with reaped children) of the processes of session ``sid`` (a
    process the Cluster started, with its workers' forks)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # gone meanwhile
            continue
        if int(fields[3]) == sid:  # field 6 of stat, the session id
            total += sum(int(v) for v in fields[11:15])  # utime, stime, cutime, cstime
    return total / tick


def database_bytes(sessions) -> int:
    from sqlalchemy import text

    with sessions() as s:
        return int(s.scalar(text("SELECT sum(pg_total_relation_size(c.oid)) FROM pg_class c "
                                 "WHERE c.relkind = 'r' AND c.relnamespace = 'public'::regnamespace")))


def run_mode(folder: Path, db_url: str, cache: Path, queue_url: str | None, workers: int, uploads: int,
             clients: int, seed0: int, extra_env: dict[str, str] | None = None, record_s: float = 2.0,
             fs: float = 12800.0) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEARWATCH_")}
    env.update(extra_env or {})
    env.update({"GEARWATCH_DATA_DIR": str(folder / "data"), "GEARWATCH_CACHE_DIR": str(cache),
                "GEARWATCH_DATABASE_URL": db_url, "GEARWATCH_MAX_UPLOADS_PER_KEY": "64",
                "GEARWATCH_ANALYSIS_WORKERS": "2" if queue_url is None else "0"})
    if queue_url:
        env.update({"GEARWATCH_QUEUE_URL": queue_url, "GEARWATCH_QUEUE_NAMESPACE": f"bench-{uuid.uuid4().hex[:6]}"})
    upgrade(db_url)
    engine = make_engine(db_url)
    sessions = session_factory(engine)
    with sessions() as s:
        key = create_key(s, f"bench-{uuid.uuid4().hex[:6]}", "admin")
    folder.mkdir(parents=True, exist_ok=True)
    cluster = Cluster(folder, env)
    try:
        base = cluster.start_api()
        for i in range(workers):
            cluster.start_worker(i)
        hdr = {"X-API-Key": key}
        aid = httpx.post(base + "/api/v1/assets", json={"name": f"bench-{uuid.uuid4().hex[:6]}", "preset": PRESET},
                         headers=hdr, timeout=60).json()["id"]
        # warm: the curve (cached on disk after the first mode) and each worker's first job
        for k in range(max(workers, 1)):
            r = httpx.post(f"{base}/api/v1/assets/{aid}/records", params={"wait": 60} if queue_url else None,
                           files={"file": ("w.wav", variant(synthetic_wav(0.0, 7, duration_s=record_s, fs=fs),
                                                            seed0 - 1 - k))},
                           headers=hdr, timeout=600)
            assert r.status_code == 201, r.text
        wav = synthetic_wav(0.0, 7, duration_s=record_s, fs=fs)
        data = [variant(wav, seed0 + i) for i in range(uploads)]
        db0 = database_bytes(sessions)
        cpu0 = {"api": session_cpu_s(cluster.apis[0].pid),
                "worker": sum(session_cpu_s(p.pid) for p in cluster.workers.values())}
        starts: dict[int, float] = {}

        def send(blob: bytes) -> tuple[int, float, float]:
            t0 = time.time()
            r = httpx.post(f"{base}/api/v1/assets/{aid}/records", files={"file": ("r.wav", blob)}, headers=hdr,
                           timeout=600)
            assert r.status_code in (201, 202), r.text
            return r.json()["id"], t0, time.time()

        t_first = time.time()
        with ThreadPoolExecutor(clients) as pool:
            sent = list(pool.map(send, data))
        ids = [i for i, _, _ in sent]
        starts = {i: t0 for i, t0, _ in sent}
        while True:
            with sessions() as s:
                done = dict(s.execute(select(Analysis.record_id, Analysis.created_at)
                                      .where(Analysis.record_id.in_(ids))).all())
            if len(done) == len(ids):
                break
            time.sleep(0.2)
        if queue_url is None:  # the 201 is the analysis stored
            latency = [t1 - t0 for _, t0, t1 in sent]
            t_last = max(t1 for _, _, t1 in sent)
        else:
            latency = [done[i].timestamp() - starts[i] for i in ids]
            t_last = max(v.timestamp() for v in done.values())
        out = {"uploads_per_s": len(ids) / (t_last - t_first), "p95_s": p95(latency),
               "median_s": statistics.median(latency),
               "api_cpu_s": (session_cpu_s(cluster.apis[0].pid) - cpu0["api"]) / len(ids),
               "worker_cpu_s": (sum(session_cpu_s(p.pid) for p in cluster.workers.values()) - cpu0["worker"]) / len(ids),
               "db_bytes": (database_bytes(sessions) - db0) / len(ids), "blob_bytes": len(data[0])}
        if queue_url:
            out["overhead_ms"] = queue_overhead(cluster, Settings(**{k.removeprefix("GEARWATCH_").lower(): v
                                                                    for k, v in env.items()
                                                                    if k.startswith("GEARWATCH_")}), ids[0])
        return out
    finally:
        cluster.stop()
        engine.dispose()


def queue_overhead(cluster: Cluster, settings: Settings, record_id: int, n: int = 20) -> float:
    """Median ms from enqueueing a no-op job (an analysed record) to its start in the worker, read
    from the worker's log line of dramatiq's receipt (``Received message``, debug) or, here, the
    job's own ``record N: skipped`` line minus its duration."""
    queue = Queue.of(settings)
    logs = sorted(cluster.folder.glob("worker-*.log"))  # whichever worker takes the job
    samples = []
    try:
        for _ in range(n):
            marks = {log: log.stat().st_size for log in logs}
            t0 = time.time()
            queue.enqueue(ANALYSE, record_id)
            while True:
                tail = ""
                for log, mark in marks.items():
                    with open(log, "rb") as fh:
                        fh.seek(mark)
                        tail += fh.read().decode("utf-8", "replace")
                found = re.search(r"^\[([0-9-]+ [0-9:,]+)\].*record %d: skipped" % record_id, tail, re.M)
                if found:
                    at = datetime.strptime(found.group(1), "%Y-%m-%d %H:%M:%S,%f").astimezone(timezone.utc)
                    samples.append((at.timestamp() - t0) * 1000)
                    break
                time.sleep(0.005)
            time.sleep(0.2)
    finally:
        queue.close()
    return statistics.median(samples)


def per_core(db_url: str, redis_url: str, folder: Path, records: int, record_s: float, fs: float) -> dict:
    """CPU seconds per worker job with and without a tacho, and of the read-plus-rfft baseline,
    per record (module docstring); their medians and all samples."""
    import io

    import numpy as np
    from scipy.io import wavfile

    from service.curves.keys import asset_context
    from service.fleet import assets as asset_logic
    from service.ingest.readers import read_file
    from service.jobs import queued as jobs
    from service.monitor import Monitor
    from service.records.documents import service_sessions
    from service.uploads import UploadForm

    cache = Path(os.environ.get("GEARWATCH_CACHE_DIR", Path(__file__).resolve().parents[1] / "build" / "bench-cache"))
    settings = Settings(data_dir=folder / "data", cache_dir=cache, database_url=db_url, queue_url=redis_url,
                        queue_namespace=f"bench-{uuid.uuid4().hex[:6]}", analysis_workers=0)
    upgrade(db_url)
    sessions = service_sessions(settings)  # analyses keep their documents in the blob store
    with sessions() as s:
        asset = asset_logic.create_asset(s, name="per-core", preset=PRESET)
    monitor = Monitor(settings, sessions)
    queue = Queue.of(settings)
    monitor.curve(asset_context(asset))  # built (or read from the cache) before the timing

    def without_tacho(wav: bytes) -> bytes:
        rate, data = wavfile.read(io.BytesIO(wav))
        buf = io.BytesIO()
        wavfile.write(buf, rate, np.ascontiguousarray(data[:, 0]))
        return buf.getvalue()

    base = synthetic_wav(4.0, 1, duration_s=record_s, fs=fs)
    cpu: dict[str, list[float]] = {"with tacho": [], "without tacho": [], "read + one rfft": []}
    try:
        for i in range(records + 1):  # the first of each kind warms up (imports, caches)
            wav = variant(base, 30_000 + i)
            for kind, blob in (("with tacho", wav), ("without tacho", without_tacho(wav))):
                form = UploadForm(monitor.blobs.stage_bytes(blob, settings.max_upload_bytes), "r.wav", {})
                record_id = jobs.accept_upload(monitor, queue, asset.id, form).record.id
                t0 = time.process_time()
                outcome = jobs.analyse_record(monitor, record_id)
                if i:
                    cpu[kind].append(time.process_time() - t0)
                assert outcome == "analysed", outcome
                with sessions() as s:  # against the twin curve, as a worker's job at the asset's operating point
                    depth = s.scalar(select(Analysis.wear_depth_um).where(Analysis.record_id == record_id))
                assert depth is not None, f"record {record_id} was analysed without its twin curve"
            t0 = time.process_time()
            rec = read_file(io.BytesIO(wav), "r.wav")
            np.fft.rfft(rec.vibration_signal)
            if i:
                cpu["read + one rfft"].append(time.process_time() - t0)
    finally:
        queue.close()
        monitor.close()
        sessions.kw["bind"].dispose()
    return {k: {"median_s": statistics.median(v), "samples_s": v} for k, v in cpu.items()}


def write_per_core(result: dict, command: str, records: int, record_s: float, fs: float, load: tuple) -> None:
    base = result["read + one rfft"]["median_s"]
    rows = [f"| {kind} | {1 / r['median_s']:.2f} | {r['median_s'] * 1000:.0f} | {r['median_s'] / base:.0f} | "
            f"{min(r['samples_s']) * 1000:.0f}-{max(r['samples_s']) * 1000:.0f} |" for kind, r in result.items()]
    body = "\n".join([
        f"Command: {command}", "",
        f"{records} distinct {record_s:g} s records at {fs:g} Hz of each kind (the paper's stage 1, 4 um worn), "
        "each accepted as queued mode does and analysed by the queue worker's job in one thread "
        "(`service.jobs.queued.analyse_record`: blob read, analysis against the built twin curve, analysis, views "
        "and rollups stored in PostgreSQL); CPU seconds of the process per job (PostgreSQL's own CPU not "
        f"included). Machine load average {load[0]:.1f} before, {load[1]:.1f} after (2 cores shared).", "",
        "| per record | **records/s per worker core** | CPU ms (median) | x the baseline | CPU ms (range) |",
        "|---|---|---|---|---|", *rows, "",
        "The baseline (the least a worker does with a record: read it, one rfft of its vibration) in the same run, "
        "interleaved. docs/scaling.md sizes the workers from the two figures."])
    write_section("Scale-out: analysed records per worker core (bench_scale.py --per-core)", body)
    print(body)


def _with_database(fn):
    made = shared_postgres_database(PG_ADMIN)
    if made is None:
        raise SystemExit(f"no PostgreSQL at {PG_ADMIN}")
    db_url, admin = made
    try:
        return fn(db_url)
    finally:
        import sqlalchemy as sa

        with admin.connect() as c:
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{db_url.rsplit("/", 1)[1]}" WITH (FORCE)'))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uploads", type=int, default=24)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--stores", action="store_true", help="the blob stores too: directory and S3, queued, 1 worker")
    ap.add_argument("--quick", action="store_true", help="only the store modes, 6 uploads by 2 clients")
    ap.add_argument("--per-core", action="store_true", help="only the analysed records per second per worker core")
    ap.add_argument("--records", type=int, default=8, help="records of each kind for --per-core")
    ap.add_argument("--record-s", type=float, default=2.0, help="seconds per record")
    ap.add_argument("--fs", type=float, default=12800.0, help="sampling rate of the records, Hz")
    ap.add_argument("--storage", action="store_true", help="only the storage figures: database bytes per "
                    "record per table, blob bytes, trend and page CPU (benchmarks/_storage.py)")
    ap.add_argument("--previous", type=Path, help="with --storage: a checkout of the previous release, whose pages "
                    "are the baseline")
    ap.add_argument("--trend-assets", type=int, default=1000, help="with --storage: assets of the trend database")
    ap.add_argument("--storage-answers", action="store_true", help="only the API's answers for --uploads uploads on "
                    "the previous layout (--previous) and this one, compared (benchmarks/_storage_answers.py)")
    ap.add_argument("--sample", type=int, default=25, help="with --storage-answers: records whose answers are asked")
    ap.add_argument("--storage-pages", action="store_true", help="only the asset and record pages' CPU with a new "
                    "upload before each request, on the previous layout (--previous), --also checkouts and this one")
    ap.add_argument("--also", nargs=2, action="append", default=[], metavar=("LABEL", "DIR"),
                    help="with --storage-pages: another checkout measured beside")
    ap.add_argument("--page-rounds", type=int, default=2, help="with --storage-pages: rounds over the cases")
    args = ap.parse_args()
    if args.storage_pages:
        if args.previous is None:
            ap.error("--storage-pages needs --previous DIR")
        storage_pages(args)
        return
    if args.storage_answers:
        if args.previous is None:
            ap.error("--storage-answers needs --previous DIR")
        storage_answers(args)
        return
    if args.storage:
        storage_only(args)
        return
    if args.quick:
        args.stores, args.uploads, args.clients = True, 6, 2
    if args.per_core:
        load0 = os.getloadavg()
        with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
            redis = RedisServer.start(Path(tmp))
            try:
                result = _with_database(lambda db: per_core(db, redis.url, Path(tmp), args.records, args.record_s,
                                                            args.fs))
            finally:
                redis.stop()
        write_per_core(result, f"`nice -n 10 .venv/bin/python benchmarks/bench_scale.py --per-core --records "
                       f"{args.records} --record-s {args.record_s:g} --fs {args.fs:g}`", args.records, args.record_s,
                       args.fs, (load0[0], os.getloadavg()[0]))
        return
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        root = Path(tmp)
        redis = RedisServer.start(root)
        s3 = S3Server.start(root / "moto.log") if args.stores else None
        cache = root / "cache"
        results, stores = {}, {}
        modes = [] if args.quick else [("embedded", None, 0), ("queued, 1 worker", redis.url, 1),
                                       ("queued, 2 workers", redis.url, 2)]
        try:
            for label, queue_url, workers in modes:
                results[label] = _with_database(lambda db: run_mode(
                    root / label.replace(" ", "").replace(",", "-"), db, cache, queue_url, workers, args.uploads,
                    args.clients, 10_000, record_s=args.record_s, fs=args.fs))
                print(label, results[label], flush=True)
            if s3 is not None:
                for label, env in (("directory", {}),
                                   ("S3 (moto server)", {**s3.env, "GEARWATCH_BLOB_URL": s3.url()})):
                    stores[label] = _with_database(lambda db: run_mode(
                        root / ("store-" + label.split()[0]), db, cache, redis.url, 1, args.uploads, args.clients,
                        20_000, extra_env=env, record_s=args.record_s, fs=args.fs))
                    print(label, stores[label], flush=True)
        finally:
            redis.stop()
            if s3 is not None:
                s3.stop()
    cores = os.cpu_count()
    load = os.getloadavg()[0]
    command = (f"`.venv/bin/python benchmarks/bench_scale.py --uploads {args.uploads} --clients {args.clients}"
               f"{' --stores' if args.stores else ''}{' --quick' if args.quick else ''} --record-s {args.record_s:g} "
               f"--fs {args.fs:g}` ({cores} cores, load average {load:.1f} at the end: the machine is shared)")
    if results:
        lines = [f"Command: {command}", "",
                 "| mode | uploads/s | p95 upload-to-analysed, s | median, s |", "|---|---|---|---|"]
        for label, r in results.items():
            lines.append(f"| {label} | {r['uploads_per_s']:.2f} | {r['p95_s']:.2f} | {r['median_s']:.2f} |")
        overhead = [r["overhead_ms"] for r in results.values() if "overhead_ms" in r]
        lines += ["", f"Queue overhead per job (enqueue to start, empty queue, Redis, median of 20 no-op jobs): "
                  f"{statistics.median(overhead):.1f} ms."]
        write_section("Scale-out: job queue", "\n".join(lines))
        print("\n".join(lines))
    if stores:
        lines = [f"Command: {command}", "",
                 f"Queued mode, 1 worker (`--processes 1 --threads 1`), {args.uploads} uploads of "
                 f"{args.record_s:g} s records at {args.fs:g} Hz (vibration + tacho WAV) by {args.clients} clients; "
                 "per record: CPU of the API's and the worker's process trees, database growth (tables and indexes), "
                 "blob bytes.", "",
                 "| blob store | uploads/s | p95 upload-to-analysed, s | API CPU s/record | worker CPU s/record "
                 "| DB bytes/record | blob bytes/record |", "|---|---|---|---|---|---|---|"]
        for label, r in stores.items():
            lines.append(f"| {label} | {r['uploads_per_s']:.3f} | {r['p95_s']:.1f} | {r['api_cpu_s']:.2f} | "
                         f"{r['worker_cpu_s']:.2f} | {r['db_bytes']:.0f} | {r['blob_bytes']} |")
        write_section("Scale-out II: blob stores", "\n".join(lines))
        print("\n".join(lines))


def storage_only(args: argparse.Namespace) -> None:
    """The storage figures, their section of RESULTS.md."""
    from benchmarks import _storage

    storage = _storage.storage_figures(args.uploads, args.record_s, args.fs)
    trends = _storage.trend_figures(storage["metrics"], args.trend_assets, 1000)
    pages = _storage.page_figures(args.previous)
    command = (f"`.venv/bin/python benchmarks/bench_scale.py --storage --uploads {args.uploads} --record-s "
               f"{args.record_s:g} --fs {args.fs:g} --trend-assets {args.trend_assets}"
               f"{' --previous ' + str(args.previous) if args.previous else ''}` (load average "
               f"{os.getloadavg()[0]:.1f} at the end: the machine is shared)")
    body = _storage.section(command, storage, trends, pages)
    write_section("Storage: compact rows, documents in the blob store", body)
    print(body)


def storage_pages(args: argparse.Namespace) -> None:
    """The pages' CPU with a new upload before each request, their section of RESULTS.md."""
    from benchmarks import _storage

    load0 = os.getloadavg()[0]
    trees = [("previous layout", args.previous), *[(label, Path(d)) for label, d in args.also],
             ("this layout", Path(__file__).resolve().parents[1])]
    got = _storage.fresh_page_figures(trees, args.page_rounds)
    also = "".join(f" --also '{label}' {d}" for label, d in args.also)
    lines = [f"Command: `nice -n 10 .venv/bin/python benchmarks/bench_scale.py --storage-pages --page-rounds "
             f"{args.page_rounds} --previous {args.previous}{also}` (load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after: the machine is "
             "shared)", "",
             "Asset and record page in-process (ASGI), the blob store a directory or moto's S3 server, one asset with 8 "
             "analysed 2 s records, then 40 rounds each with one more upload (outside the timing) and a GET of each "
             "page: every asset page has a new latest analysis and a new record in its waterfall, as under uploads "
             "(benchmarks/_storage_pages.py fresh). Process CPU ms per page (the figure the machine's other jobs "
             f"disturb least), median of {args.page_rounds} round(s) per case, the cases interleaved:", "",
             "| code, blob store | asset p50 ms | asset p95 ms | record p95 ms |", "|---|---|---|---|"]
    for k, v in got.items():
        lines.append(f"| {k} | {v['asset_p50_ms']:.1f} | {v['asset_p95_ms']:.1f} | {v['record_p95_ms']:.1f} |")
    lines.append("")
    for store in ("dir", "s3"):
        before = got[f"previous layout, {store}"]["asset_p95_ms"]
        lines.append(f"- {store}: asset page CPU p95 against the previous layout's: " + ", ".join(
            f"{label} {got[f'{label}, {store}']['asset_p95_ms'] / before - 1:+.0%}" for label, _ in trees[1:]))
    body = "\n".join(lines)
    write_section("Storage: page CPU with a new upload before each request (bench_scale.py --storage-pages)", body)
    print(body)


def storage_answers(args: argparse.Namespace) -> None:
    """The API's answers on both layouts compared, their section of RESULTS.md."""
    from benchmarks import _storage

    got = _storage.answer_figures(args.previous, args.uploads, args.sample, args.record_s, args.fs)
    command = (f"`.venv/bin/python benchmarks/bench_scale.py --storage-answers --uploads {args.uploads} --sample "
               f"{args.sample} --record-s {args.record_s:g} --fs {args.fs:g} --previous {args.previous}`")
    lines = [f"Command: {command}", "",
             f"{got['uploads']} uploads one record-hour apart (the first a 0 um baseline) through each tree's own "
             f"upload path (``Monitor.upload``), the analysis step replaced by {_storage.SEEDS} real analyses of "
             f"{args.record_s:g} s, {args.fs:g} Hz records made once in this tree and scaled per upload as the storage "
             "figures do; then every `GET /api/v1/...` route of the tree's app that takes only the asset's and a "
             f"record's id, for the asset and for {got['records_sampled']} records spread over the run "
             "(benchmarks/_storage_answers.py). Clocks, the code version and the data directory are taken out as "
             "compare_answers.py does; the rest compared as JSON (a file answer by its type, length and first bytes).",
             "", f"**{got['same']} of {got['asked']} answers identical** ({got['routes']} routes; {got['ok']} of the "
             "identical ones are 200s, the rest the same refusal on both)."]
    if got["differences"]:
        lines += ["", "Differences (the first three of each request):", ""]
        for k, d in got["differences"].items():
            lines.append(f"- `{k}`: " + "; ".join(f"`{x}`" for x in d[:3]))
    body = "\n".join(lines)
    write_section("Storage: API answers, previous layout and this (bench_scale.py --storage-answers)", body)
    print(body)


if __name__ == "__main__":
    main()
