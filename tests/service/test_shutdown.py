"""Issue 20, item 13: after SIGTERM, `gearwatch serve` leaves no process behind: neither its
analysis processes nor the multiprocessing resource tracker the spawned pool started."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from db.migrate import upgrade
from db.session import make_engine, session_factory
from service.access.keys import create_key
from service.settings import Settings
from tests.service.helpers import PRESET, h, synthetic_wav

pytestmark = pytest.mark.slow


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to list the server's processes")
def test_sigterm_ends_the_analysis_pool_and_the_resource_tracker(tmp_path) -> None:
    settings = Settings(data_dir=tmp_path / "data", cache_dir=tmp_path / "cache", analysis_workers=1)
    upgrade(settings.database)
    engine = make_engine(settings.database)
    with session_factory(engine)() as s:
        key = create_key(s, "w", "write")
    engine.dispose()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {**os.environ, "GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(settings.cache_dir),
           "GEARWATCH_ANALYSIS_WORKERS": "1"}
    server = subprocess.Popen([sys.executable, "-c", "from service.cli import main; main()", "serve", "--port", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        base = f"http://127.0.0.1:{port}/api/v1"
        for _ in range(600):
            try:
                httpx.get(f"{base}/fleet/health", headers=h(key), timeout=2)
                break
            except httpx.TransportError:
                time.sleep(0.2)
        # no curve for this asset (its nominal point is outside its range): the job runs in the pool
        # without a twin-curve build
        aid = httpx.post(f"{base}/assets", headers=h(key), json={
            "name": "a", "preset": PRESET, "operating_range": {"speed_rpm": [300.0, 400.0]}}).json()["id"]
        r = httpx.post(f"{base}/assets/{aid}/records", headers=h(key), timeout=300,
                       files={"file": ("r.wav", synthetic_wav(1.0, 50, duration_s=2.0))})
        assert r.status_code == 201, r.text
        children = _children(server.pid)
        assert len(children) >= 2, children  # the analysis process and the resource tracker
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=120)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert [p for p in children if _alive(p)] == []
        assert b"Traceback" not in server.stderr.read()
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
