"""However `gearwatch serve` and `gearwatch demo` are stopped, they leave no process behind (neither
their analysis processes nor the multiprocessing resource tracker the spawned pool started) and
print no traceback: SIGTERM (a service manager), Ctrl-C (SIGINT to the terminal's whole process
group) and SIGKILL (the children see their parent gone and exit)."""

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
from service.records.documents import service_sessions
from db.session import make_engine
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


def _stop(proc: subprocess.Popen, how: str) -> None:
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM if how == "sigterm" else signal.SIGKILL)


def _ignore_nothing() -> None:
    # a background job of a non-interactive shell starts with SIGINT ignored; a terminal's does not
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to list the server's processes")
@pytest.mark.parametrize("how", ["sigterm", "ctrl-c", "sigkill"])
def test_a_stopped_server_leaves_no_process_and_no_traceback(tmp_path, how) -> None:
    settings = Settings(data_dir=tmp_path / "data", cache_dir=tmp_path / "cache", analysis_workers=1)
    upgrade(settings.database)
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        key = create_key(s, "w", "write")
    engine.dispose()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {**os.environ, "GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(settings.cache_dir),
           "GEARWATCH_ANALYSIS_WORKERS": "1"}
    server = subprocess.Popen([sys.executable, "-c", "from service.cli import main; main()", "serve", "--port", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                              preexec_fn=_ignore_nothing)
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
        _stop(server, how)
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


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to list the demo's processes")
@pytest.mark.parametrize("how", ["sigterm", "ctrl-c"])
def test_a_stopped_demo_leaves_no_process_no_traceback_and_no_key(tmp_path, curve_cache, how) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    settings = Settings(data_dir=tmp_path / "data", cache_dir=curve_cache)
    env = {**os.environ, "GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(curve_cache)}
    demo = subprocess.Popen([sys.executable, "-c", "from service.cli import main; main()", "demo", "--port", str(port)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=_ignore_nothing, text=True)
    try:
        lines = []
        for line in demo.stdout:
            lines.append(line)
            if "press Ctrl-C" in line:
                break
        assert any("revoked when the demo stops" in line for line in lines), lines
        children = _children(demo.pid)
        assert children
        _stop(demo, how)
        assert demo.wait(timeout=120) == 0
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert [p for p in children if _alive(p)] == []
        assert "Traceback" not in demo.stderr.read()
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    from service.access.keys import list_keys

    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        keys = list_keys(s)
    engine.dispose()
    assert keys and all(k.revoked_at is not None for k in keys), keys  # the run's admin key ended with it
