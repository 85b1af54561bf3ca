"""Benchmark: queued mode's upload, acknowledged at the speed of storage.

One uvicorn process (one worker, loopback) per endpoint, the same 8 concurrent clients (threads of
this process, httpx) and the same rounds, interleaved between the endpoints against machine noise
(in alternating order); each upload a distinct 30 s, 25.6 kHz float32 WAV (vibration + tacho, 6.1 MB) of the paper's
gearbox.

- **bare**: an endpoint that only streams the upload to disk and hashes it
  (benchmarks/_bare_store_app.py, gearwatch's own streaming form reader and nothing else);
- **queued**: gearwatch in queued mode (``GEARWATCH_QUEUE_URL`` on a Redis the benchmark starts,
  PostgreSQL on 127.0.0.1): the key, the form's checks, the record's checks, the blob committed,
  the ``queued`` record inserted and its job enqueued, answered 202. No worker runs, so no
  analysis competes for the cores (the jobs stay on the queue);
- **main** (``--main-src DIR``, a ``git archive`` of another tree): the same queued mode on that
  tree's code, the before of this tree's change in the same run.

Throughput (uploads/s, median of the rounds), latency percentiles (all rounds pooled); target:
queued >= 0.6 x the bare endpoint's throughput, its p99 <= 1.5 x the bare endpoint's.

Before the rounds, the split of the acknowledgement's work, in this process, one upload at a time
(medians over ``--split`` records): staging and hashing the body (what the bare endpoint does), the
record's check as it was (``read_file``: every sample decoded, the roles found from them) and as it
is (``probe_file``: the headers), committing the blob (fsync, rename, fsync of the folder) and the
whole of ``accept_upload`` after the staging (the check, the commit, the database and the enqueue).

    nice -n 10 .venv/bin/python benchmarks/bench_queued_upload.py --rounds 3 --uploads-per-client 3 [--main-src DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _results import write_section  # noqa: E402
from bench_service import CLIENTS, load, start_uvicorn  # noqa: E402

from db.migrate import upgrade  # noqa: E402
from db.session import make_engine, session_factory  # noqa: E402
from service.access.keys import create_key  # noqa: E402
from service.fleet import assets as asset_logic  # noqa: E402
from tests.service.helpers import PRESET, synthetic_wav, variant  # noqa: E402
from tests.service.queue_cluster import RedisServer, shared_postgres_database  # noqa: E402

PG_ADMIN = os.environ.get("GEARWATCH_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres")


def queued_endpoint(tmp: Path, redis_url: str, label: str) -> tuple[dict[str, str], str, str]:
    """A fresh PostgreSQL database and data directory with one asset and a write key, for queued
    mode on ``redis_url``; (environment, upload path, key). The database is dropped by :func:`drop`."""
    made = shared_postgres_database(PG_ADMIN)
    if made is None:
        raise SystemExit(f"no PostgreSQL at {PG_ADMIN}")
    db_url, _ = made
    upgrade(db_url)
    engine = make_engine(db_url)
    with session_factory(engine)() as s:
        key = create_key(s, "bench", "write")
        asset = asset_logic.create_asset(s, name="bench", preset=PRESET)
    engine.dispose()
    env = {"GEARWATCH_DATA_DIR": str(tmp / label), "GEARWATCH_DATABASE_URL": db_url,
           "GEARWATCH_QUEUE_URL": redis_url, "GEARWATCH_QUEUE_NAMESPACE": f"bench-{uuid.uuid4().hex[:6]}",
           "GEARWATCH_ANALYSIS_WORKERS": "0", "GEARWATCH_MAX_UPLOADS_PER_KEY": "64"}
    return env, f"/api/v1/assets/{asset.id}/records", key


def split(env: dict[str, str], asset_id: int, records: list[bytes]) -> dict[str, float]:
    """Median ms of each step of the acknowledgement (module docstring), on the endpoint's database,
    blob store and queue."""
    import io
    import statistics

    from service.ingest.readers import probe_file, read_file
    from service.jobs.queued import accept_upload
    from service.jobs.queue import Queue
    from service.monitor import Monitor
    from service.settings import Settings
    from service.uploads import UploadForm

    settings = Settings(**{k.removeprefix("GEARWATCH_").lower(): v for k, v in env.items()})
    engine = make_engine(settings.database)
    monitor = Monitor(settings, session_factory(engine))
    queue = Queue.of(settings)
    steps: dict[str, list[float]] = {}

    def timed(name: str, fn):
        t0 = time.perf_counter()
        out = fn()
        steps.setdefault(name, []).append((time.perf_counter() - t0) * 1000)
        return out

    try:
        for body in records:
            staged = timed("stage and hash the body", lambda: monitor.blobs.stage_bytes(body, settings.max_upload_bytes))
            timed("check: read_file (every sample, as before)", lambda: read_file(io.BytesIO(body), "r.wav"))
            timed("check: probe_file (the headers, now)", lambda: probe_file(io.BytesIO(body), "r.wav"))
            timed("accept_upload after the staging (check, blob, database, enqueue)",
                  lambda: accept_upload(monitor, queue, asset_id, UploadForm(staged, "r.wav", {})))
            again = monitor.blobs.stage_bytes(body[:-8] + b"\x00" * 8, settings.max_upload_bytes)
            timed("commit of a staged file not written through before (fsync, rename, fsync the folder)",
                  lambda: monitor.blobs.commit(again))
    finally:
        queue.close()
        monitor.close()
        engine.dispose()
    return {k: statistics.median(v) for k, v in steps.items()}


def drop(db_url: str) -> None:
    import sqlalchemy as sa

    admin = sa.create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(sa.text(f'DROP DATABASE IF EXISTS "{db_url.rsplit("/", 1)[1]}" WITH (FORCE)'))
    admin.dispose()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--uploads-per-client", type=int, default=3)
    ap.add_argument("--main-src", type=Path, default=None, help="another tree (git archive), its queued mode beside")
    ap.add_argument("--split", type=int, default=8, help="records for the split of the acknowledgement's work")
    args = ap.parse_args()
    n = CLIENTS * args.uploads_per_client
    base = synthetic_wav(4.0, 1, duration_s=30.0, fs=25600.0)
    # distinct bytes for every upload (a repeat would be answered as a duplicate); every endpoint
    # gets the same bodies in the same round
    bodies = [variant(base, 10_000 + i) for i in range((args.rounds + 1) * n)]
    load0 = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-queued-"))
    redis = RedisServer.start(tmp)
    envs = []
    servers: dict[str, tuple] = {}
    try:
        queued_env, path, key = queued_endpoint(tmp, redis.url, "queued")
        envs.append(queued_env)
        steps = split(queued_env, int(path.split("/")[-2]), [variant(base, 90_000 + i) for i in range(args.split)])
        endpoints = [("bare", "_bare_store_app:app", Path(__file__).parent, False, "/upload", {},
                      {"GEARWATCH_DATA_DIR": str(tmp / "bare")}, 201),
                     ("queued", "service.app:create_app", ROOT, True, path, {"X-API-Key": key}, queued_env, 202)]
        if args.main_src is not None:
            main_env, main_path, main_key = queued_endpoint(tmp, redis.url, "main")
            envs.append(main_env)
            endpoints.append(("main", "service.app:create_app", args.main_src, True, main_path, {"X-API-Key": main_key},
                              {**main_env, "PYTHONPATH": str(args.main_src)}, 202))
        walls: dict[str, list[float]] = {e[0]: [] for e in endpoints}
        lats: dict[str, list[float]] = {e[0]: [] for e in endpoints}
        fails = {e[0]: 0 for e in endpoints}
        for name, target, app_dir, factory, upath, headers, env, ok in endpoints:
            servers[name] = start_uvicorn(target, env, app_dir, factory, 1)
            load(servers[name][1], upath, bodies[:n], headers, (ok,))  # warm-up round
        for r in range(args.rounds):
            chunk = bodies[(r + 1) * n:(r + 2) * n]
            # the order alternates, so that no endpoint always follows the same one
            for name, _, _, _, upath, headers, _, ok in (endpoints if r % 2 == 0 else endpoints[::-1]):
                wall, lat, fail = load(servers[name][1], upath, chunk, headers, (ok,))
                walls[name].append(wall)
                lats[name].extend(lat.tolist())
                fails[name] += fail
                print(name, r, f"{n / wall:.2f} uploads/s", flush=True)
    finally:
        for proc, _ in servers.values():
            proc.terminate()
            proc.wait(timeout=30)
        redis.stop()
        for env in envs:
            drop(env["GEARWATCH_DATABASE_URL"])
    load1 = os.getloadavg()
    labels = {"bare": "bare endpoint (stream to disk + SHA-256)", "queued": "gearwatch queued upload (this tree)",
              "main": "gearwatch queued upload (--main-src: before)"}
    rows = []
    p99 = {}
    for name in walls:
        lat = np.array(lats[name]) * 1000
        p99[name] = float(np.percentile(lat, 99))
        tp = float(np.median([n / w for w in walls[name]]))
        rows.append(f"| {labels[name]} | {tp:.2f} | {np.percentile(lat, 50):.0f} | {np.percentile(lat, 95):.0f} | "
                    f"{p99[name]:.0f} | {fails[name]} |")
    ratios = {name: [bw / w for bw, w in zip(walls["bare"], walls[name])] for name in walls if name != "bare"}
    summary = [f"**{labels[name]}: throughput {np.median(rs):.2f} x the bare endpoint's** (rounds "
               f"{', '.join(f'{x:.2f}' for x in rs)}; target >= 0.6), p99 {p99[name] / p99['bare']:.2f} x the bare "
               "endpoint's (target <= 1.5)." for name, rs in ratios.items()]
    cmd = (f"`nice -n 10 .venv/bin/python benchmarks/bench_queued_upload.py --rounds {args.rounds} "
           f"--uploads-per-client {args.uploads_per_client}{' --main-src DIR' if args.main_src else ''}`")
    body = (f"Command: {cmd}. Distinct 30 s, 25.6 kHz float32 WAV records ({len(base) / 1e6:.1f} MB, vibration + "
            f"tacho), {args.rounds} interleaved rounds (in alternating order) of {n} uploads per endpoint after a "
            f"warm-up round, {CLIENTS} "
            "concurrent clients (threads of the benchmark, on the same machine), one uvicorn worker per endpoint on "
            "loopback; queued mode on PostgreSQL (127.0.0.1) and a Redis of its own, no queue worker running. "
            f"Machine load average {load0[0]:.1f} before, {load1[0]:.1f} after (2 cores shared with other "
            "agents' work). Throughput: median of the rounds; latency: all rounds pooled.\n\n"
            "| endpoint | uploads/s | p50 ms | p95 ms | p99 ms | failures |\n|---|---|---|---|---|---|\n"
            + "\n".join(rows) + "\n\n" + "\n".join(summary) + "\n\n"
            f"Where the acknowledgement's time goes (in-process, one upload at a time, median of {args.split} records, "
            "the same database, blob store and queue; ms):\n\n| step | ms |\n|---|---|\n"
            + "\n".join(f"| {k} | {v:.1f} |" for k, v in steps.items()) + "\n\n"
            "The check was the one step of the acknowledgement that did CPU work beyond the bare endpoint's: it now "
            "reads the headers alone (format, declared sizes, budget, rate, channels, unit); the samples are read by "
            "the worker's job, which reads them anyway. The database work is one session (one connection, one "
            "transaction) per upload instead of three. The staged file is written through to the disk (its fsync) "
            "in a thread while that session answers the checks, so the blob's commit waits only for what is left; "
            "the commit still fsyncs it, renames it and fsyncs the folder, and a rejected upload stores nothing.\n")
    write_section("Service: queued upload at the speed of storage (bench_queued_upload.py)", body)
    print(body)


if __name__ == "__main__":
    main()
