"""Benchmark: the service.

1. Uploads: uvicorn on loopback (one worker process, in a subprocess; gearwatch analyses in its
   default pool of analysis processes, one per core), 3 rounds interleaved between the endpoints
   against machine noise, 8 concurrent clients
   (threads of this process, httpx), each upload a distinct 30 s, 25.6 kHz float32 WAV (vibration +
   tacho, 6.1 MB) of the paper's gearbox, analysed against the cached twin curve and stored.
   Baseline, in the same run, with the same uvicorn settings and client load: a bare FastAPI
   endpoint that only reads the same upload and runs one rfft (benchmarks/_bare_app.py).
   Throughput (uploads/s) and latency percentiles of each; target: throughput >= 40 % of the bare
   endpoint's, p99 < 1 s.
2. Dashboard trend: ``GET /api/v1/assets/1/trend?metric=wear_depth_um&bucket=day`` over the full
   range of an asset with 1,000,000 stored analyses (SQLite, seeded: one analysis every 30 s for
   347 days); p95 over repeated queries, in-process (ASGI, no network). Baseline, in the same run:
   the same day buckets computed directly from the analyses table with SQL GROUP BY.
3. Asset page under upload load (``--only page``, with part 1 in the same run): ``GET /assets/{id}``
   one request at a time while 8 clients keep uploading distinct records of the same asset to the
   same uvicorn process (each a fresh 30 s, 25.6 kHz WAV as in part 1); p50/p95 of the page and the
   upload throughput beside it. Before: the page's plot read again from the latest record's raw
   file and measured (benchmarks/_rereading_app.py: the service as it was before view data were
   stored); after: the stored view data. Target: p95 < 300 ms.
4. Analysis CPU (``--only uploads``, with part 1): the CPU time of one upload's analysis inside an
   analysis process, on this tree and (``--main-src``) on main's, alternating
   (benchmarks/_analysis_cpu.py): the figure behind part 1's ratio that other jobs disturb least.

    .venv/bin/python benchmarks/bench_service.py [--uploads-per-client 6] [--analyses 1000000]
    .venv/bin/python benchmarks/bench_service.py --only uploads --rounds 3 --uploads-per-client 3 --main-src DIR
    .venv/bin/python benchmarks/bench_service.py --only page --rounds 2 --uploads-per-client 4
    nice -n 10 .venv/bin/python benchmarks/bench_service.py --only storage-page --rounds 3 --previous DIR

5. Storage layouts (``--only storage-page``): part 3's asset page under part 3's upload load on the
   previous storage layout (``--previous``: its checkout; the bulk of each analysis in the database)
   and on this one (the bulk in the blob store), with the directory store and with S3 (moto's
   server), each installation made by its own code through its CLI and API, in the same rounds.
   Target: this layout's p95 within 10 % of the previous one's, per store.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _results import write_section  # noqa: E402

from db.migrate import upgrade  # noqa: E402
from db.session import make_engine, session_factory  # noqa: E402
from service.records.documents import service_sessions  # noqa: E402
from service.fleet import assets as asset_logic  # noqa: E402
from service.access.keys import create_key  # noqa: E402
from service.curves.keys import asset_context  # noqa: E402
from service.monitor import Monitor  # noqa: E402
from service.records.meta import UploadMeta  # noqa: E402
from service.settings import Settings  # noqa: E402
from tests.service.helpers import synthetic_wav, variant  # noqa: E402

CLIENTS = 8


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_uvicorn(target: str, env: dict[str, str], app_dir: Path, factory: bool, workers: int) -> tuple[subprocess.Popen, str]:
    port = free_port()
    cmd = [sys.executable, "-m", "uvicorn", target, "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers),
           "--log-level", "warning", "--app-dir", str(app_dir)] + (["--factory"] if factory else [])
    proc = subprocess.Popen(cmd, env={**os.environ, **env}, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/docs", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError(f"uvicorn {target} did not start")


def load(url: str, path: str, bodies: list[bytes], headers: dict[str, str],
         ok: tuple[int, ...] = (200, 201)) -> tuple[float, np.ndarray, int]:
    """8 clients share the bodies round-robin; (wall s, latencies s, answers other than ``ok``, each
    printed)."""
    latencies: list[float] = []
    failures = 0
    lock = threading.Lock()

    def client(k: int) -> None:
        nonlocal failures
        with httpx.Client(base_url=url, headers=headers, timeout=300) as c:
            for body in bodies[k::CLIENTS]:
                t0 = time.perf_counter()
                r = c.post(path, files={"file": ("r.wav", body, "audio/wav")})
                dt = time.perf_counter() - t0
                with lock:
                    latencies.append(dt)
                    if r.status_code not in ok:
                        failures += 1
                        print(f"{path}: {r.status_code} {r.text[:300]}", flush=True)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(CLIENTS)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return time.perf_counter() - t0, np.array(latencies), failures


def _store(prefix: str) -> tuple[Settings, Path, Monitor, Any, str, str]:
    """A fresh data directory with one asset (its twin curve built, its 0 um baseline uploaded);
    (settings, curve cache, monitor, asset, write key, read key). Close the monitor and dispose of
    its engine after use."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    cache = Path(os.environ.get("GEARWATCH_CACHE_DIR", tmp / "cache"))
    settings = Settings(data_dir=tmp / "data", cache_dir=cache)
    upgrade(settings.database)
    sessions = service_sessions(settings)
    with sessions() as s:
        write, read = create_key(s, "bench", "write"), create_key(s, "page", "read")
        asset = asset_logic.create_asset(s, name="bench", preset="paper-gb2-stage1")
    monitor = Monitor(settings, sessions)
    monitor.curve(asset_context(asset))  # the twin curve is built once per asset, before the timing
    monitor.upload(asset.id, synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0), UploadMeta(baseline_depth_um=0))
    return settings, cache, monitor, asset, write, read


def _close(monitor: Monitor) -> None:
    monitor.close()
    monitor.sessions.kw["bind"].dispose()


def _tree_endpoint(tree: Path, cache: Path) -> tuple[dict[str, str], str]:
    """The service as on another source tree (a checkout or ``git archive main | tar -x -C DIR``), for
    the same run: its own data directory, and an admin key made by its CLI; (environment, key)."""
    data = Path(tempfile.mkdtemp(prefix="gearwatch-bench-tree-")) / "data"
    env = {"PYTHONPATH": str(tree), "GEARWATCH_DATA_DIR": str(data), "GEARWATCH_CACHE_DIR": str(cache)}
    made = subprocess.run([sys.executable, "-m", "service.cli", "keys", "create", "--name", "bench", "--scope", "admin",
                           "--json"], env={**os.environ, **env}, cwd=tree, capture_output=True, text=True, check=True)
    return env, json.loads(made.stdout)["key"]


def bench_uploads(per_client: int, workers: int, rounds: int, main_src: Path | None = None) -> str:
    settings, cache, monitor, asset, key, _ = _store("gearwatch-bench-svc-")
    _close(monitor)
    base = synthetic_wav(4.0, 1, duration_s=30.0, fs=25600.0)
    n = CLIENTS * per_client
    # distinct bytes for every gearwatch upload (a repeat would be recognised, not analysed)
    bodies = [variant(base, 10_000 + i) for i in range((rounds + 1) * n)]
    env = {"GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(cache),
           "GEARWATCH_ANALYSIS_WORKERS": str(max(1, (os.cpu_count() or 1) // workers))}
    servers = {}
    endpoints = [("bare", "_bare_app:app", Path(__file__).parent, False, "/upload", {}, env),
                 ("gearwatch", "service.app:create_app", ROOT, True, f"/api/v1/assets/{asset.id}/records",
                  {"X-API-Key": key}, env)]
    if main_src is not None:
        main_env, main_key = _tree_endpoint(main_src, cache)
        endpoints.append(("main", "service.app:create_app", main_src, True, "/api/v1/assets/1/records",
                          {"X-API-Key": main_key}, env | main_env))
    walls: dict[str, list[float]] = {e[0]: [] for e in endpoints}
    lats: dict[str, list[np.ndarray]] = {e[0]: [] for e in endpoints}
    fails = {e[0]: 0 for e in endpoints}
    try:
        for name, target, app_dir, factory, path, headers, server_env in endpoints:
            servers[name] = start_uvicorn(target, server_env, app_dir, factory, workers)
            if name == "main":  # its asset and baseline, through its own API
                with httpx.Client(base_url=servers[name][1], headers=headers, timeout=600) as c:
                    c.post("/api/v1/assets", json={"name": "bench", "preset": "paper-gb2-stage1"}).raise_for_status()
                    c.post(path, files={"file": ("b.wav", synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0))},
                           data={"baseline_depth_um": "0"}).raise_for_status()
            load(servers[name][1], path, bodies[:n], headers)  # warm-up round (spawns the analysis processes)
        # interleaved rounds, so that every endpoint sees the same machine noise
        for r in range(rounds):
            chunk = bodies[(r + 1) * n:(r + 2) * n]
            for name, _, _, _, path, headers, _ in endpoints:
                wall, lat, fail = load(servers[name][1], path, chunk, headers)
                walls[name].append(wall)
                lats[name].append(lat)
                fails[name] += fail
    finally:
        for proc, _ in servers.values():
            proc.terminate()
            proc.wait(timeout=30)
    ratios = [bw / gw for bw, gw in zip(walls["bare"], walls["gearwatch"])]
    ratio = float(np.median(ratios))
    rows = []
    labels = [("bare endpoint (read + one rfft)", "bare"), ("gearwatch upload + analysis + store", "gearwatch")]
    if main_src is not None:
        labels.append(("the same on main's code (before this branch)", "main"))
    for label, name in labels:
        lat = np.concatenate(lats[name])
        tp = np.median([n / w for w in walls[name]])
        rows.append(f"| {label} | {tp:.2f} | {np.percentile(lat, 50) * 1000:.0f} | {np.percentile(lat, 95) * 1000:.0f} | "
                    f"{np.percentile(lat, 99) * 1000:.0f} | {fails[name]} |")
    g99 = np.percentile(np.concatenate(lats["gearwatch"]), 99) * 1000
    size = len(base) / 1e6
    versus_main = ""
    if main_src is not None:
        main_ratios = [bw / mw for bw, mw in zip(walls["bare"], walls["main"])]
        same = [mw / gw for mw, gw in zip(walls["main"], walls["gearwatch"])]
        versus_main = (f" main's code in the same rounds: {np.median(main_ratios):.2f} of the bare endpoint; this branch "
                       f"{np.median(same):.2f} of main's throughput (rounds {', '.join(f'{x:.2f}' for x in same)}).")
    return (f"Uploads of distinct 30 s, 25.6 kHz float32 WAV records ({size:.1f} MB, vibration + tacho), {rounds} interleaved "
            f"rounds of {n} per endpoint after a warm-up round, {CLIENTS} concurrent clients, uvicorn with {workers} "
            f"worker(s) for both endpoints on loopback (gearwatch: {env['GEARWATCH_ANALYSIS_WORKERS']} analysis processes "
            "per worker), load generator in the same machine (2 cores shared). Throughput: median of the rounds; "
            "latency: all rounds pooled.\n\n"
            "| endpoint | uploads/s | p50 ms | p95 ms | p99 ms | failures |\n|---|---|---|---|---|---|\n" + "\n".join(rows) +
            f"\n\n**Throughput ratio gearwatch / bare: {ratio:.2f}** (median of the rounds' ratios "
            f"{', '.join(f'{x:.2f}' for x in ratios)}; target >= 0.40); gearwatch p99 {g99:.0f} ms (target < 1000 ms)."
            f"{versus_main} Latency with 8 clients in flight on 2 cores is mostly queueing: each request waits for the ones ahead of it.\n")


@dataclass(frozen=True)
class Site:
    """Where a page-under-load run uploads and reads: its server's environment (data directory,
    curve cache, and for another tree its PYTHONPATH and blob store), the asset, a write and a read key."""

    env: dict[str, str]
    asset_id: int
    write: str
    read: str


def _worn() -> bytes:
    """The worn record every upload of the page's load varies."""
    return synthetic_wav(4.0, 1, duration_s=30.0, fs=25600.0)


def _page_setup() -> Site:
    """A data directory with one asset, its baseline and a first record, made by this tree's code."""
    settings, cache, monitor, asset, write, read = _store("gearwatch-bench-page-")
    monitor.upload(asset.id, variant(_worn(), 1), UploadMeta())
    _close(monitor)
    return Site({"GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(cache)}, asset.id, write, read)


def _tree_site(tree: Path, cache: Path, extra_env: dict[str, str]) -> Site:
    """:func:`_page_setup` made by ``tree``'s own CLI and HTTP API (its schema, its storage layout:
    no code of this tree touches its data), its server run with ``extra_env`` (a blob store)."""
    env, key = _tree_endpoint(tree, cache)
    env |= extra_env
    # the curve's build on a loaded machine may take longer than a heavy request's budget and its timeout
    proc, url = start_uvicorn("service.app:create_app", env | {"GEARWATCH_HEAVY_BUDGET_S": "1800",
                                                             "GEARWATCH_CURVE_BUILD_TIMEOUT_S": "1800"}, tree, True, 1)
    try:
        with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=1200) as c:
            def ok(r: httpx.Response) -> httpx.Response:
                assert r.status_code in (200, 201), f"{tree}: {r.request.url} answered {r.status_code} {r.text[:500]}"
                return r

            aid = ok(c.post("/api/v1/assets", json={"name": "bench", "preset": "paper-gb2-stage1"})).json()["id"]
            ok(c.post(f"/api/v1/assets/{aid}/records", data={"baseline_depth_um": "0"},
                      files={"file": ("b.wav", synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0))}))
            # the twin curve (read from the cache, or built after the baseline's upload) before the timing
            deadline = time.monotonic() + 1800
            while (twin := ok(c.get(f"/api/v1/assets/{aid}")).json()["twin"])["status"] != "ready":
                assert twin["status"] == "building" and time.monotonic() < deadline, f"{tree}: the twin curve: {twin}"
                time.sleep(2)
            ok(c.post(f"/api/v1/assets/{aid}/records", files={"file": ("r.wav", variant(_worn(), 1))}))
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    return Site(env, aid, key, key)


def page_under_load(target: str, samples: int, site: Site, seed0: int) -> tuple[np.ndarray, float, int]:
    """Asset-page latencies (s) with 8 upload clients running beside them; (latencies, uploads/s
    during the sampling, failures)."""
    env = {"GEARWATCH_ANALYSIS_WORKERS": str(os.cpu_count() or 1)} | site.env
    app_dir = Path(__file__).parent if target.startswith("_") else Path(env.get("PYTHONPATH", ROOT))
    proc, url = start_uvicorn(target, env, app_dir, True, 1)
    base = _worn()
    stop = threading.Event()
    seeds = iter(range(seed0, seed0 + 1_000_000))
    lock = threading.Lock()
    uploaded: list[float] = []
    failures = 0

    def uploader() -> None:
        nonlocal failures
        with httpx.Client(base_url=url, headers={"X-API-Key": site.write}, timeout=300) as c:
            while not stop.is_set():
                with lock:
                    seed = next(seeds)
                r = c.post(f"/api/v1/assets/{site.asset_id}/records",
                           files={"file": ("r.wav", variant(base, seed), "audio/wav")})
                with lock:
                    uploaded.append(time.perf_counter())
                    failures += r.status_code != 201

    threads = [threading.Thread(target=uploader) for _ in range(CLIENTS)]
    latencies = []
    try:
        for th in threads:
            th.start()
        with httpx.Client(base_url=url, headers={"X-API-Key": site.read}, timeout=300) as c:
            while len(uploaded) < 2 * CLIENTS:  # the load running (and the analysis processes spawned)
                time.sleep(0.1)
            t_start = time.perf_counter()
            for _ in range(samples):
                t0 = time.perf_counter()
                r = c.get(f"/assets/{site.asset_id}")
                latencies.append(time.perf_counter() - t0)
                assert r.status_code == 200 and "Order spectrum of the latest record" in r.text, r.text[:300]
            t_end = time.perf_counter()
    finally:
        stop.set()
        for th in threads:
            th.join()
        proc.terminate()
        proc.wait(timeout=30)
    during = sum(t_start <= t <= t_end for t in uploaded) / (t_end - t_start)
    return np.array(latencies), during, failures


def page_cost(tree: Path, requests: int, records: int) -> dict[str, Any]:
    """The asset page in-process (benchmarks/_asset_page.py) on ``tree``'s code, in its own process."""
    cache = os.environ.get("GEARWATCH_CACHE_DIR", str(ROOT / "build" / "bench-cache"))
    out = subprocess.run([sys.executable, str(Path(__file__).with_name("_asset_page.py")), "--tree", str(tree),
                          "--requests", str(requests), "--records", str(records), "--cache-dir", cache],
                         env={**os.environ, "PYTHONPATH": str(tree)}, cwd=tree, capture_output=True, text=True,
                         check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def analysis_cpu(tree: Path, records: int) -> list[float]:
    """CPU ms per upload's analysis in an analysis process (benchmarks/_analysis_cpu.py) on ``tree``'s code."""
    cache = os.environ.get("GEARWATCH_CACHE_DIR", str(ROOT / "build" / "bench-cache"))
    out = subprocess.run([sys.executable, str(Path(__file__).with_name("_analysis_cpu.py")), "--tree", str(tree),
                          "--records", str(records), "--cache-dir", cache],
                         env={**os.environ, "PYTHONPATH": str(tree)}, cwd=tree, capture_output=True, text=True,
                         check=True).stdout
    return json.loads(out.strip().splitlines()[-1])["cpu_ms"]


def bench_analysis_cpu(records: int, main_src: Path | None) -> str:
    """The analysis's CPU per upload on this tree (and main's), the trees alternating in two passes
    so that both see the same machine noise."""
    trees = ([("main's code (before this branch)", main_src)] if main_src is not None else []) + [("this branch", ROOT)]
    cpu: dict[str, list[float]] = {label: [] for label, _ in trees}
    for _ in range(2):
        for label, tree in trees:
            cpu[label] += analysis_cpu(tree, records)
    rows = [f"| {label} | {len(v)} | {np.median(v):.1f} | {np.min(v):.1f} | {np.percentile(v, 90):.1f} |"
            for label, v in cpu.items()]
    ratio = ""
    if main_src is not None:
        before, after = (np.median(v) for v in cpu.values())
        ratio = f" Median CPU per analysis {before:.0f} -> {after:.0f} ms ({before / after:.2f}x less)."
    return ("CPU time of one upload's analysis (`run_job`: read, measure, calibrate, estimate, view data) on distinct "
            "30 s, 25.6 kHz WAV records with a 0 um baseline, timed inside an analysis process made as the service's "
            "pool makes it (benchmarks/_analysis_cpu.py; process CPU time, the figure the machine's other jobs disturb "
            "least):\n\n| revision | analyses | CPU p50 ms | CPU min ms | CPU p90 ms |\n|---|---|---|---|---|\n" +
            "\n".join(rows) + f"\n\n{ratio.strip()}\n")


def bench_page(samples_before: int, samples_after: int, main_src: Path | None = None) -> str:
    site = _page_setup()
    runs: list[tuple[str, str, int, int, Site]] = [
        ("before stored views: plot re-read and measured from the raw file", "_rereading_app:create_app", samples_before,
         10**6, site)]
    if main_src is not None:
        runs.append(("main's code (before this branch)", "service.app:create_app", samples_after, 3 * 10**6,
                     _tree_site(main_src, Path(site.env["GEARWATCH_CACHE_DIR"]), {})))
    runs.append(("this branch", "service.app:create_app", samples_after, 2 * 10**6, site))
    rows, p95 = [], {}
    for label, target, samples, seed0, where in runs:
        lat, rate, fails = page_under_load(target, samples, where, seed0)
        p95[label] = np.percentile(lat, 95) * 1000
        rows.append(f"| {label} | {samples} | {np.percentile(lat, 50) * 1000:.0f} | {p95[label]:.0f} | {lat.max() * 1000:.0f} | "
                    f"{rate:.2f} | {fails} |")
    before, after = p95[runs[0][0]], p95["this branch"]
    cost = ""
    if main_src is not None:
        trees = (("main's code (before this branch)", main_src), ("this branch", ROOT))
        measured = {label: page_cost(tree, 30, 60) for label, tree in trees}
        lines = [f"| {label} | {m['records']} | {np.percentile(m['cpu'], 50):.1f} | {np.percentile(m['cpu'], 95):.1f} | "
                 f"{np.percentile(m['wall'], 50):.1f} | {int(np.median(m['queries']))} | {m['page_kb']:.0f} |"
                 for label, m in measured.items()]
        cpu = [np.percentile(m["cpu"], 50) for m in measured.values()]
        cost = ("\nThe page's own cost, in-process (ASGI, no network, no upload load; benchmarks/_asset_page.py), one "
                "asset with 60 analysed records, 30 requests: process CPU time per request (the figure the machine's "
                "other jobs disturb least) and SQL statements per request:\n\n"
                "| revision | records | CPU p50 ms | CPU p95 ms | wall p50 ms | SQL statements | page kB |\n"
                "|---|---|---|---|---|---|---|\n" + "\n".join(lines) +
                f"\n\nCPU per page: {cpu[0]:.1f} -> {cpu[1]:.1f} ms ({cpu[0] / cpu[1]:.1f}x less).\n")
    return ("Asset page `GET /assets/{id}` (HTML with the wear-trend and order-spectrum SVGs, indicator sparklines, "
            f"records, reports), one request at a time, while {CLIENTS} clients keep uploading distinct 30 s, 25.6 kHz "
            "WAV records of the same asset to the same uvicorn process (1 worker, analysis processes = cores); "
            "both on loopback, load generator in the same machine:\n\n"
            "| asset page | requests | p50 ms | p95 ms | max ms | uploads/s beside it | upload failures |\n"
            "|---|---|---|---|---|---|---|\n" + "\n".join(rows) +
            f"\n\n**Asset page p95 {after:.0f} ms** (target < 300 ms), before the stored views {before:.0f} ms "
            f"({before / after:.0f}x)" + (f", main's code {p95[runs[1][0]]:.0f} ms" if main_src is not None else "") +
            ".\n" + cost)


def bench_storage_page(previous: Path, rounds: int, samples: int, others: list[tuple[str, Path]]) -> str:
    """The asset page under upload load (part 3's load) on the previous storage layout (the bulk of
    each analysis in the database; ``previous``: its checkout), on this one (the bulk in the blob
    store) and on ``others`` (label, checkout), each with the directory store and with S3 (moto's
    server): installations made by their own code, every round running each once, the order
    reversed every other round."""
    from tests.service.s3 import S3Server

    cache = Path(os.environ.get("GEARWATCH_CACHE_DIR", ROOT / "build" / "bench-cache"))
    s3 = S3Server.start(Path(tempfile.mkdtemp(prefix="gearwatch-bench-moto-")) / "moto.log")
    layouts = (("previous layout (bulk in the database)", previous), *others,
               ("this layout (bulk in the blob store)", ROOT))
    try:
        sites = {(store, layout): _tree_site(tree, cache, {**s3.env, "GEARWATCH_BLOB_URL": s3.url()} if store == "S3" else {})
                 for store in ("directory", "S3") for layout, tree in layouts}
        lat: dict[tuple[str, str], list[np.ndarray]] = {k: [] for k in sites}
        rates: dict[tuple[str, str], list[float]] = {k: [] for k in sites}
        fails = dict.fromkeys(sites, 0)
        for r in range(rounds):
            for k in (list(sites) if r % 2 == 0 else list(sites)[::-1]):
                got, rate, failed = page_under_load("service.app:create_app", samples, sites[k], 10**6 * (r + 1))
                lat[k].append(got)
                rates[k].append(rate)
                fails[k] += failed
                print(k, f"round {r}: p95 {np.percentile(got, 95) * 1000:.0f} ms, {rate:.2f} uploads/s", flush=True)
    finally:
        s3.stop()
    rows, verdicts = [], []
    for store in ("directory", "S3"):
        p95 = {}
        for layout, _ in layouts:
            k = (store, layout)
            pooled = np.concatenate(lat[k]) * 1000
            p95[layout] = np.percentile(pooled, 95)
            rounds_p95 = ", ".join(f"{np.percentile(x, 95) * 1000:.0f}" for x in lat[k])
            rows.append(f"| {store} | {layout} | {pooled.size} | {np.percentile(pooled, 50):.0f} | {p95[layout]:.0f} | "
                        f"{rounds_p95} | {np.median(rates[k]):.2f} | {fails[k]} |")
        before, after = p95[layouts[0][0]], p95[layouts[-1][0]]
        per_round = [np.percentile(a, 95) / np.percentile(b, 95)
                     for a, b in zip(lat[(store, layouts[-1][0])], lat[(store, layouts[0][0])])]
        beside = "".join(f", {label} {p95[label] / before - 1:+.0%}" for label, _ in layouts[1:-1])
        verdicts.append(f"{store}: p95 {before:.0f} ms previous, {after:.0f} ms this layout, **{after / before - 1:+.0%}** "
                        f"(rounds {', '.join(f'{x - 1:+.0%}' for x in per_round)}; target at most +10 %: "
                        f"{'met' if after <= 1.10 * before else 'not met'}{beside})")
    return (f"Asset page `GET /assets/{{id}}` one request at a time while {CLIENTS} clients keep uploading distinct "
            "30 s, 25.6 kHz WAV records of the same asset to the same uvicorn process (part 3's load: 1 worker, "
            "analysis processes = cores, the uploads' raw files in the same blob store), on the previous storage "
            "layout (its checkout's code and schema: each analysis's payload, measurement and view arrays in the "
            "database) and on this one (the compact row; the rest one document per analysis in the blob store, read "
            f"through the per-process document cache). {rounds} rounds, each running the {len(sites)} installations once "
            f"({samples} page requests each after {2 * CLIENTS} uploads of warm-up), the order reversed every other "
            "round; wall time on loopback, the load generator in the same process as the page's client:\n\n"
            "| blob store | layout | requests | p50 ms | p95 ms (all rounds) | p95 ms per round | uploads/s beside it "
            "| upload failures |\n|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n" +
            "; ".join(verdicts) + ".\n")


def seed_analyses(url: str, n: int) -> tuple[int, float]:
    """One asset with ``n`` records and analyses, one every 30 s, through SQLAlchemy Core in bulk;
    then the rollups through the service's own rebuild."""
    import sqlalchemy as sa

    from db.models import Analysis, Asset, Record
    from service.records.derived import rebuild_derived

    upgrade(url)
    engine = make_engine(url)
    t0 = time.perf_counter()
    with engine.begin() as c:
        c.execute(sa.insert(Asset), [{"name": "big", "preset": "paper-gb2-stage1", "thresholds_um": [5, 10, 20],
                                      "wear_limit_um": 20.0, "tags": [], "sensor": {},
                                      "created_at": datetime.now(timezone.utc), "updated_at": datetime.now(timezone.utc)}])
    start = datetime(2025, 1, 1, tzinfo=timezone.utc)
    rng = np.random.default_rng(1)
    chunk = 50_000
    for i0 in range(0, n, chunk):
        idx = np.arange(i0, min(n, i0 + chunk))
        depth = 10.0 * idx / n + 0.3 * rng.standard_normal(idx.size)
        recs, ans = [], []
        for i, d in zip(idx.tolist(), depth.tolist()):
            t = start + timedelta(seconds=30 * i)
            recs.append({"id": i + 1, "asset_id": 1, "recorded_at": t, "content_hash": f"{i:064x}", "blob": f"x/{i}",
                         "filename": "r.wav", "size_bytes": 1, "fs_hz": 25600.0, "samples": 1, "channels": [],
                         "read_options": {}, "created_at": t})
            ans.append({"record_id": i + 1, "asset_id": 1, "recorded_at": t, "state": "mild", "wear_depth_um": d,
                        "wear_lo_um": d - 0.5, "wear_hi_um": d + 0.5, "calibrated": True,
                        "metrics": {"wear_depth_um": [d, d - 0.5, d + 0.5]}, "code_version": "bench",
                        "created_at": t})
        with engine.begin() as c:
            c.execute(sa.insert(Record), recs)
            c.execute(sa.insert(Analysis), ans)
    with session_factory(engine)() as s:
        rebuild_derived(s, 1)
        s.commit()
    seeded = time.perf_counter() - t0
    engine.dispose()
    return n, seeded


def bench_trend(n: int) -> str:
    from fastapi.testclient import TestClient
    import sqlalchemy as sa

    from service.app import create_app

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-trend-"))
    settings = Settings(data_dir=tmp, cache_dir=tmp / "cache")
    _, seeded = seed_analyses(settings.database, n)
    engine = make_engine(settings.database)
    with session_factory(engine)() as s:
        key = create_key(s, "bench", "read")
    times = []
    with TestClient(create_app(settings), base_url="http://localhost") as c:  # a Host the service answers
        params = {"metric": "wear_depth_um", "bucket": "day"}
        first = c.get("/api/v1/assets/1/trend", params=params, headers={"X-API-Key": key})
        assert first.status_code == 200, first.text
        points = first.json()["points"]
        for _ in range(60):
            t0 = time.perf_counter()
            r = c.get("/api/v1/assets/1/trend", params=params, headers={"X-API-Key": key})
            times.append(time.perf_counter() - t0)
            assert r.status_code == 200
    lat = np.array(times)
    # baseline: the same buckets straight from the analyses table
    base_times = []
    q = sa.text("SELECT strftime('%Y-%m-%d', recorded_at) AS d, avg(wear_depth_um), min(wear_lo_um), max(wear_hi_um), "
                "count(*) FROM analyses WHERE asset_id = 1 GROUP BY d ORDER BY d")
    with engine.connect() as conn:
        for _ in range(5):
            t0 = time.perf_counter()
            rows = conn.execute(q).all()
            base_times.append(time.perf_counter() - t0)
    engine.dispose()
    assert len(rows) == len(points) and sum(p["n"] for p in points) == n
    assert all(abs(p["value"] - r[1]) < 1e-6 for p, r in zip(points, rows))
    p95 = np.percentile(lat, 95) * 1000
    base = np.median(base_times) * 1000
    return (f"Trend `metric=wear_depth_um&bucket=day` over the full range of one asset with {n:,} analyses "
            f"({len(points)} day buckets; seeding with the rollup rebuild took {seeded:.0f} s), 60 queries in-process "
            "through the ASGI app with key check:\n\n"
            f"| query | p50 ms | p95 ms |\n|---|---|---|\n"
            f"| gearwatch trend (daily rollups) | {np.percentile(lat, 50) * 1000:.1f} | {p95:.1f} |\n"
            f"| baseline: GROUP BY day over the analyses table (SQL only) | {base:.0f} | {np.percentile(base_times, 95) * 1000:.0f} |\n\n"
            f"**p95 {p95:.1f} ms** (target < 50 ms); the baseline query alone takes {base / (np.percentile(lat, 50) * 1000):.0f}x the "
            "gearwatch median. Both give the same buckets (checked).\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--uploads-per-client", type=int, default=6)
    ap.add_argument("--analyses", type=int, default=1_000_000)
    ap.add_argument("--workers", type=int, nargs="+", default=[1], help="uvicorn workers (each setting is run)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--only", choices=("uploads", "trend", "page", "storage-page"),
                    help="run one part (RESULTS.md is written for uploads + trend; for uploads alone, with the analysis's "
                         "CPU per upload; for page, which runs uploads too)")
    ap.add_argument("--page-samples", type=int, nargs=2, default=[15, 40], metavar=("BEFORE", "AFTER"))
    ap.add_argument("--main-src", type=Path, help="a source tree of main (git archive main | tar -x -C DIR): its "
                                                 "uploads measured in the same rounds")
    ap.add_argument("--analysis-records", type=int, default=10,
                    help="distinct records per revision and pass of the analysis CPU (--only uploads)")
    ap.add_argument("--previous", type=Path, help="--only storage-page: a checkout of the previous storage layout "
                                                  "(the parent of the compact rows' first commit)")
    ap.add_argument("--also", nargs=2, action="append", default=[], metavar=("LABEL", "DIR"),
                    help="--only storage-page: another checkout measured beside the two")
    args = ap.parse_args()
    if args.only == "storage-page":
        if args.previous is None:
            ap.error("--only storage-page needs --previous DIR")
        load_before = os.getloadavg()[0]
        page = bench_storage_page(args.previous, args.rounds, args.page_samples[1],
                                  [(label, Path(tree)) for label, tree in args.also])
        print(page)
        write_section("Storage: asset page under upload load, previous layout and this (bench_service.py --only "
                      "storage-page)",
                      f"Command: `nice -n 10 .venv/bin/python benchmarks/bench_service.py {' '.join(sys.argv[1:])}`\n\n"
                      f"Load average of the machine (1 min) {load_before:.1f} before and {os.getloadavg()[0]:.1f} after "
                      "the run, on 2 cores shared with other jobs: compare the rows of one run, not runs.\n\n" + page)
        return
    if args.only == "page":
        load_before = os.getloadavg()[0]
        uploads = "\n".join(bench_uploads(args.uploads_per_client, w, args.rounds, args.main_src) for w in args.workers)
        print(uploads)
        page = bench_page(*args.page_samples, args.main_src)
        print(page)
        write_section("Service: asset page under upload load (bench_service.py)",
                      f"Command: `.venv/bin/python benchmarks/bench_service.py {' '.join(sys.argv[1:])}`\n\n"
                      f"Load average of the machine (1 min) {load_before:.1f} before and {os.getloadavg()[0]:.1f} after the "
                      "run, on 2 cores: figures above ~2 mean other jobs took most of the CPU and every figure here is "
                      "slower than on a quiet machine; compare the rows of one run, not runs.\n\n" + page + "\nUpload throughput in the same "
                      "run (part 1, shortened):\n\n" + uploads)
        return
    load_before = os.getloadavg()[0]
    uploads = ("\n".join(bench_uploads(args.uploads_per_client, w, args.rounds, args.main_src) for w in args.workers)
               if args.only != "trend" else "")
    print(uploads)
    if args.only == "uploads":
        cpu = bench_analysis_cpu(args.analysis_records, args.main_src)
        print(cpu)
        write_section("Service: upload throughput and analysis CPU (bench_service.py --only uploads)",
                      f"Command: `.venv/bin/python benchmarks/bench_service.py {' '.join(sys.argv[1:])}`\n\n"
                      f"Load average of the machine (1 min) {load_before:.1f} before and {os.getloadavg()[0]:.1f} after the "
                      "run, on 2 cores: figures above ~2 mean other jobs took most of the CPU; compare the rows of one "
                      "run, not runs.\n\n" + uploads + "\n" + cpu)
        return
    trend = bench_trend(args.analyses)
    print(trend)
    if args.only:
        return
    write_section("Service: uploads and dashboard queries (bench_service.py)",
                  "Command: `.venv/bin/python benchmarks/bench_service.py`\n\n" + uploads + "\n" + trend)


if __name__ == "__main__":
    main()
