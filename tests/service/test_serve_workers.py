"""``gearwatch serve --workers 2`` (stateless API replicas): two uvicorn worker processes
over one port and one database, and a ``/metrics`` that tells the whole server's story from
whichever worker answers (prometheus-client multiprocess mode)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from db.migrate import upgrade
from service.records.documents import service_sessions
from db.session import make_engine
from service.access.keys import create_key
from service.settings import Settings
from tests.security.server import _free_port

MISSES = 30


def _sample(metrics: str, name: str, labels: str) -> float:
    m = re.search(rf"^{re.escape(name)}\{{{re.escape(labels)}\}} (\S+)$", metrics, re.M)
    return float(m.group(1)) if m else 0.0


@pytest.fixture
def served(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", cache_dir=tmp_path / "cache", database_url=None)
    upgrade(settings.database)
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        key = create_key(s, "reader", "read")
    engine.dispose()
    metrics_dir = tmp_path / "metrics"
    metrics_dir.mkdir()
    port = _free_port()
    exe = shutil.which("gearwatch", path=str(Path(sys.executable).parent)) or "gearwatch"
    env = {k: v for k, v in os.environ.items() if not k.startswith("GEARWATCH_")}
    env.update({"GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(settings.cache_dir),
                "GEARWATCH_ANALYSIS_WORKERS": "0", "PROMETHEUS_MULTIPROC_DIR": str(metrics_dir)})
    proc = subprocess.Popen([exe, "serve", "--host", "127.0.0.1", "--port", str(port), "--workers", "2"], env=env,
                            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "server.log", "wb"))
    url = f"http://127.0.0.1:{port}"
    log = tmp_path / "server.log"
    try:
        deadline = time.monotonic() + 180
        # both workers up (each logs its startup), not only the first to answer
        while log.read_text().count("Application startup complete") < 2:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
            time.sleep(0.3)
        assert httpx.get(f"{url}/healthz", timeout=30).status_code == 200
        yield url, key, metrics_dir
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_two_workers_one_port_metrics_add_up(served) -> None:
    url, key, metrics_dir = served
    # a new connection per request, several at once: a worker busy with one leaves the next
    # connection to the other's accept()
    def miss(i: int) -> httpx.Response:
        return httpx.get(f"{url}/api/v1/assets/{900_000 + i}", headers={"X-API-Key": key}, timeout=60)

    with ThreadPoolExecutor(10) as pool:
        answers = list(pool.map(miss, range(MISSES)))
    assert all(r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")
               for r in answers)
    pids = {int(m.group(1)) for p in metrics_dir.iterdir() if (m := re.search(r"_(\d+)\.db$", p.name))}
    assert len(pids) >= 2, f"the requests all reached one worker: {sorted(p.name for p in metrics_dir.iterdir())}"
    # every answer of /metrics, whichever worker gives it, counts the 404s of both
    for _ in range(6):
        text = httpx.get(f"{url}/metrics", timeout=30).text
        assert _sample(text, "gearwatch_errors_total", 'status="404"') == MISSES
    assert httpx.get(f"{url}/api/v1/assets", headers={"X-API-Key": key}, timeout=30).json()["count"] == 0
