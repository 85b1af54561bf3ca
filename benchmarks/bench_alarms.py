"""Benchmark: alarms and events on a site / area / machine hierarchy.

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
   HTML), and with ``--baseline-rev`` that revision's fleet page on the same seed (its own process).
   Target: p95 < 200 ms.

    .venv/bin/python benchmarks/bench_alarms.py [--uploads 12] [--requests 40] [--baseline-rev main]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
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
from db.session import make_engine  # noqa: E402
from service.alarms import store as alarm_store  # noqa: E402
from service.fleet import assets as asset_logic  # noqa: E402
from service.monitor import Monitor  # noqa: E402
from service.records.documents import service_sessions  # noqa: E402
from service.records.meta import UploadMeta  # noqa: E402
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
    sessions = service_sessions(settings, engine)
    with sessions() as s:
        ruled = asset_logic.create_asset(s, name="ruled", preset="paper-gb2-stage1", path=PATH).id
        bare = asset_logic.create_asset(s, name="bare", preset="paper-gb2-stage1", path="bare/gb").id
        fifty_rules(s)
        # the stored rules (the root's implicit defaults, id None, apply to both assets alike)
        n_rules = {a: sum(r.id is not None for r in alarm_store.rules_for(s, p).values())
                   for a, p in ((ruled, PATH), (bare, "bare/gb"))}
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


def bench_fleet_page(requests: int, baseline_rev: str | None) -> str:
    """The branch's page in this process; ``baseline_rev``'s (a source tree extracted with ``git
    archive``) in a subprocess on the same seed; two rounds each, alternating, against machine noise."""
    import _fleet_page

    runs: dict[str, list[dict]] = {"this revision": []}
    tree = None
    if baseline_rev:
        tree = Path(tempfile.mkdtemp(prefix="gearwatch-baseline-"))
        archive = subprocess.run(["git", "archive", baseline_rev], cwd=ROOT, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
        runs[f"baseline `{baseline_rev}`"] = []
    for _ in range(2):
        runs["this revision"].append(_fleet_page.measure(requests // 2))
        if tree is not None:
            out = subprocess.run([sys.executable, str(Path(__file__).with_name("_fleet_page.py")), "--tree", str(tree),
                                  "--requests", str(requests // 2)], check=True, capture_output=True, text=True).stdout
            runs[f"baseline `{baseline_rev}`"].append(json.loads(out.strip().splitlines()[-1]))
    ours = runs["this revision"][0]
    # the page lists the first 25 of the 100 alarms; the 1,000 machines are their assets' rows
    assert ours["alarms"] == 25 and ours["nodes"] == 110, (ours["alarms"], ours["nodes"])
    lines = []
    for label, rs in runs.items():
        for url in ("/", "/api/v1/fleet/health"):
            wall = np.concatenate([r["wall"][url] for r in rs])
            cpu = np.concatenate([r["cpu"][url] for r in rs])
            queries = [q for r in rs for q in r.get("queries", {}).get(url, [])]
            lines.append(f"| {label} | `GET {url}` | {np.percentile(wall, 50):.1f} | {np.percentile(wall, 95):.1f} | "
                         f"{np.percentile(cpu, 50):.1f} | {np.percentile(cpu, 95):.1f} | "
                         f"{int(np.median(queries)) if queries else '-'} |")
    page = np.concatenate([r["wall"]["/"] for r in runs["this revision"]])
    p95 = np.percentile(page, 95)
    load = os.getloadavg()[0]
    cpu_of = {label: np.percentile(np.concatenate([r["cpu"]["/"] for r in rs]), 50) for label, rs in runs.items()}
    versus = "".join(f" CPU per page {cpu_of[label]:.1f} ms at {label} against {cpu_of['this revision']:.1f} ms here "
                     f"({cpu_of[label] / cpu_of['this revision']:.1f}x)." for label in cpu_of if label != "this revision")
    return ("The fleet page with 1,000 assets in a 3-level tree (10 sites x 10 areas x 10 machines: 1,110 tree "
            f"nodes), 100 standing alarms (the first 25 listed with their forms), sparklines from 30 days of daily "
            f"rollups (page {ours['page_kb']:.0f} kB); {requests} requests each, in-process through the ASGI app with "
            "the key check. The baseline revision's page (with whatever tree and alarms its schema has) on the same seed, in "
            "its own process:\n\n"
            "| revision | request | p50 ms | p95 ms | CPU p50 ms | CPU p95 ms | SQL statements |\n|---|---|---|---|---|---|---|\n"
            + "\n".join(lines) +
            f"\n\n**Fleet page p95 {p95:.0f} ms** (target < 200 ms). CPU is the process's CPU time per request (the "
            "server runs in its threads): the figure the other processes of the machine disturb least; the load "
            f"average was {load:.1f} on {os.cpu_count()} cores during the run.{versus}\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--uploads", type=int, default=12)
    ap.add_argument("--requests", type=int, default=40)
    ap.add_argument("--baseline-rev", default=None, help="also time this git revision's fleet page (e.g. main)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    body = bench_uploads(args.uploads) + "\n" + bench_fleet_page(args.requests, args.baseline_rev)
    body += f"\nRun time {time.perf_counter() - t0:.0f} s.\n"
    command = " ".join(["`.venv/bin/python benchmarks/bench_alarms.py", *sys.argv[1:]]) + "`"
    write_section("Service: alarms (bench_alarms.py)", f"Command: {command}\n\n" + body)
    print(body)


if __name__ == "__main__":
    main()
