"""``gearwatch worker --threads 4`` on a fresh database: the migrations run once per worker process
before its threads start, so four first jobs at once all succeed (threads that migrated at once
broke each other's Alembic context: ``KeyError: 'config'``). On the machine's Redis (127.0.0.1:6379)
under a namespace of its own."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from service.jobs.queue import REANALYSE, Queue
from service.settings import Settings

REDIS = ("127.0.0.1", 6379)


def _redis_answers() -> bool:
    try:
        with socket.create_connection(REDIS, timeout=1.0):
            return True
    except OSError:
        return False


pytestmark = pytest.mark.skipif(not _redis_answers(), reason="no Redis on 127.0.0.1:6379")


def test_four_threads_first_jobs_on_a_fresh_database(tmp_path: Path) -> None:
    namespace = f"gw-boot-{uuid.uuid4().hex[:8]}"
    env = {**os.environ, "GEARWATCH_QUEUE_URL": "redis://127.0.0.1:6379/0", "GEARWATCH_QUEUE_NAMESPACE": namespace,
           "GEARWATCH_DATA_DIR": str(tmp_path / "data"), "GEARWATCH_CACHE_DIR": str(tmp_path / "cache"),
           "GEARWATCH_WORKER_METRICS_PORT": "0", "GEARWATCH_ANALYSIS_WORKERS": "0"}
    env.pop("GEARWATCH_DATABASE_URL", None)
    settings = Settings(queue_url=env["GEARWATCH_QUEUE_URL"], queue_namespace=namespace, data_dir=tmp_path / "data")
    queue = Queue.of(settings)
    for _ in range(4):  # waiting before the worker starts: its four threads take them at once
        queue.enqueue(REANALYSE, None)
    exe = shutil.which("gearwatch", path=str(Path(sys.executable).parent)) or "gearwatch"
    log = tmp_path / "worker.log"
    proc = subprocess.Popen([exe, "worker", "--processes", "1", "--threads", "4"], env=env,
                            stdout=subprocess.DEVNULL, stderr=open(log, "wb"), start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and log.read_text().count("re-analysed 0 record(s)") < 4:
            assert proc.poll() is None, log.read_text()[-3000:]
            time.sleep(0.2)
        text = log.read_text()
        assert text.count("re-analysed 0 record(s)") == 4, text[-3000:]
        assert "KeyError" not in text and "Traceback" not in text, text[-3000:]
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        queue.close()
