"""The load-insensitive measurement of an upload's analysis for bench_service.py: the CPU time of
``run_job`` (read, measure, calibrate, estimate, view data: what an analysis process does per
upload) on distinct 30 s, 25.6 kHz WAV records of the paper's gearbox, timed inside an analysis
process made as the service makes its pool (its initializer, spawned). The jobs are the ones a
``Monitor.upload`` hands its pool, caught in-process. Imports only what every revision since the
analysis pool has, so the same code measures another revision (``--tree DIR``: a source tree of
it; prints the figures as JSON).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any


def timed(job: Any) -> float:
    """CPU seconds of one analysis in this process."""
    try:
        from service.records.analyse import run_job
    except ImportError:  # a revision before service/monitor.py was split
        from service.monitor import run_job

    t0 = time.process_time()
    run_job(job)
    return time.process_time() - t0


def jobs(records: int, cache_dir: str) -> list[Any]:
    """The analysis jobs of ``records`` distinct uploads to an asset with a 0 um baseline."""
    import service.monitor as monitor_module
    from db.migrate import upgrade
    from service.records.documents import service_sessions
    from service.fleet import assets as asset_logic
    from service.monitor import Monitor
    from service.settings import Settings
    try:
        from service.records.meta import UploadMeta
    except ImportError:  # a revision before service/monitor.py was split
        from service.monitor import UploadMeta
    from tests.service.helpers import synthetic_wav, variant

    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-analysis-cpu-"))
    settings = Settings(data_dir=tmp / "data", cache_dir=Path(cache_dir), analysis_workers=0)
    upgrade(settings.database)
    sessions = service_sessions(settings)
    with sessions() as s:
        asset = asset_logic.create_asset(s, name="bench", preset="paper-gb2-stage1")
    monitor = Monitor(settings, sessions)
    monitor.upload(asset.id, synthetic_wav(0.0, 0, duration_s=30.0, fs=25600.0), UploadMeta(baseline_depth_um=0))
    caught: list[Any] = []
    run_job = monitor_module.run_job

    def catch(job: Any) -> Any:  # the job with a copy of its staged file (the upload moves it)
        from dataclasses import replace

        copy = tmp / f"job{len(caught)}.wav"
        copy.write_bytes(Path(job.path).read_bytes())
        caught.append(replace(job, path=str(copy)))
        return run_job(job)

    monitor_module.run_job = catch
    base = synthetic_wav(4.0, 1, duration_s=30.0, fs=25600.0)
    for i in range(records):
        monitor.upload(asset.id, variant(base, 30_000 + i), UploadMeta(filename="r.wav"))
    monitor_module.run_job = run_job
    monitor.close()
    return caught


def measure(records: int, cache_dir: str) -> dict[str, Any]:
    caught = jobs(records, cache_dir)
    # the pool's initializer as the service gives it (an older revision's is limit_memory alone)
    try:
        from service.records.analyse import init_analysis_process as init
    except ImportError:  # a revision before service/monitor.py was split
        import service.monitor as monitor_module

        init = getattr(monitor_module, "init_analysis_process", None) or monitor_module.limit_memory
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=init,
                             initargs=(3 * 1024**3,)) as pool:
        pool.submit(timed, caught[0]).result()  # warm-up: imports, first allocations
        cpu = [pool.submit(timed, job).result() * 1000 for job in caught]
    return {"records": records, "cpu_ms": cpu}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--tree", type=Path, required=True)
    ap.add_argument("--records", type=int, default=10)
    ap.add_argument("--cache-dir", required=True)
    args = ap.parse_args()
    sys.path.insert(0, str(args.tree))
    print(json.dumps(measure(args.records, args.cache_dir)))
