"""Benchmark: ingest safety.

One ``gearwatch serve`` (a subprocess on loopback, one analysis process, the default settings:
GEARWATCH_MAX_SAMPLES 16,000,000, GEARWATCH_ANALYSIS_MEMORY_BYTES 3 GiB). Each hostile record of
tests/security/bombs.py is uploaded once; before each upload the peak resident set of the server
process and of its analysis process is reset (``/proc/<pid>/clear_refs``), after it ``VmHWM`` of
each is read. Baseline, in the same run and the same way: a valid 30 s, 25.6 kHz float32 WAV
(vibration + tacho, 6.1 MB) of the paper's gearbox, analysed and stored. Target: every bomb 413,
each peak < 512 MB.

    .venv/bin/python benchmarks/bench_ingest_safety.py
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))

from _results import write_section  # noqa: E402

from tests.security import bombs  # noqa: E402
from tests.security.procmem import analysis_processes, peak_mb, reset_peak  # noqa: E402
from tests.security.server import start_server  # noqa: E402
from tests.service.helpers import synthetic_wav  # noqa: E402

LIMIT_MB = 512


def measure(server, data: bytes, name: str, form: dict[str, str]) -> tuple[int, float, float, float, bool]:
    """(status, seconds, server peak MB, analysis-process peak MB, peaks were reset)."""
    pids = [server.proc.pid, *analysis_processes(server.proc.pid)]
    reset = all([reset_peak(pid) for pid in pids])
    t0 = time.perf_counter()
    r = server.upload(data, name, **form)
    dt = time.perf_counter() - t0
    workers = analysis_processes(server.proc.pid)
    return r.status_code, dt, peak_mb(server.proc.pid), peak_mb(workers[0]) if workers else float("nan"), reset


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-ingest-"))
    cache = Path(os.environ.get("GEARWATCH_CACHE_DIR", tmp / "cache"))
    server = start_server(tmp, cache)
    rows = []
    try:
        warm = synthetic_wav(0.0, 1, duration_s=4.0, fs=25600.0)
        assert server.upload(warm, "warm.wav").status_code == 201  # the analysis process and the curve
        valid = synthetic_wav(4.0, 2, duration_s=30.0, fs=25600.0)
        rows.append(("valid 30 s, 25.6 kHz WAV (baseline)", len(valid), *measure(server, valid, "valid.wav", {})))
        for label, (build, name, form) in bombs.BOMBS.items():
            data = build()
            rows.append((label, len(data), *measure(server, data, name, form)))
            print(rows[-1], flush=True)
    finally:
        server.stop()
    all_reset = all(r[-1] for r in rows)
    lines = ["| record | bytes sent | answer | time s | server peak MB | analysis process peak MB |",
             "|---|---:|---:|---:|---:|---:|"]
    for label, size, status, dt, srv, worker, _ in rows:
        lines.append(f"| {label} | {size:,} | {status} | {dt:.2f} | {srv:.0f} | {worker:.0f} |")
    bombs_ok = all(r[2] == 413 and r[4] < LIMIT_MB and r[5] < LIMIT_MB for r in rows[1:])
    body = f"""Command: `.venv/bin/python benchmarks/bench_ingest_safety.py`

One `gearwatch serve` subprocess (one analysis process, default GEARWATCH_MAX_SAMPLES and
GEARWATCH_ANALYSIS_MEMORY_BYTES); each record uploaded once; peak resident memory (`VmHWM` from
`/proc`) of the server process and of the analysis process, {"reset before each upload (so each row is that upload's peak)" if all_reset else "NOT resettable here: lifetime peaks"}.
The first row is the baseline: a valid record, analysed and stored (201).

{chr(10).join(lines)}

Target: every bomb 413 with both peaks < {LIMIT_MB} MB: {"met" if bombs_ok else "NOT met"}.
"""
    write_section("Ingest safety: peak memory per hostile record (bench_ingest_safety.py)", body)
    print(body)


if __name__ == "__main__":
    main()
