"""An analysis process keeps its freed memory for the next record (service.monitor.init_analysis_process):
memory handed back to the system is faulted in again page by page, a quarter of an analysis's CPU time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# a record's full-length temporaries, made and freed five times; the minor page faults of the repeats
_PROBE = """
import resource, sys
import numpy as np
from service.records.analyse import ANALYSIS_HEAP_KEEP_BYTES, ANALYSIS_MMAP_THRESHOLD_BYTES, keep_freed_memory
if sys.argv[1] == "keep" and not keep_freed_memory(ANALYSIS_HEAP_KEEP_BYTES, ANALYSIS_MMAP_THRESHOLD_BYTES):
    print("unsupported")
    raise SystemExit
def record():
    x = np.ones(768_000)
    d = x - x.mean()
    return float(np.sum(d * d * d))
record()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    record()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> str:
    return subprocess.run([sys.executable, "-c", _PROBE, mode], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="page-fault counts and mallopt are glibc/Linux")
def test_analysis_process_reuses_freed_memory() -> None:
    kept = _faults("keep")
    if kept == "unsupported":
        pytest.skip("the C library has no mallopt (not glibc)")
    assert int(kept) < 100, kept
    assert int(_faults("default")) > 10 * max(int(kept), 100)  # the probe sees the faults it is about
