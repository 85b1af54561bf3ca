"""``gearwatch serve`` as a subprocess on a free port, over a fresh data directory with one asset
(its twin curve stored) and a write key: what a hostile client reaches, with the server's own
process to measure."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

from db.migrate import upgrade
from db.session import make_engine, session_factory
from service.fleet import assets as asset_logic
from service.access.keys import create_key
from service.curves.keys import asset_context
from service.monitor import Monitor
from service.settings import Settings

PRESET = "paper-gb2-stage1"


@dataclass(frozen=True)
class Server:
    url: str
    key: str
    asset_id: int
    proc: subprocess.Popen
    data_dir: Path

    def upload(self, data: bytes, name: str, timeout_s: float = 300.0, **form: str) -> httpx.Response:
        return httpx.post(f"{self.url}/api/v1/assets/{self.asset_id}/records", files={"file": (name, data)},
                          data=form, headers={"X-API-Key": self.key}, timeout=timeout_s)

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)  # uvicorn shuts down and closes the analysis pool
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(tmp: Path, cache_dir: Path, env: dict[str, str] | None = None) -> Server:
    settings = Settings(data_dir=tmp / "data", cache_dir=cache_dir, database_url=None)
    upgrade(settings.database)
    engine = make_engine(settings.database)
    sessions = session_factory(engine)
    with sessions() as s:
        key = create_key(s, "attacker", "write")
        asset = asset_logic.create_asset(s, name="gb2", preset=PRESET)
        asset_id = asset.id
    # the asset's twin curve into its database first (from the cache when there): the server's
    # memory then shows what an upload costs, not a curve build
    monitor = Monitor(settings, sessions)
    monitor.curve(asset_context(asset))
    monitor.close()
    engine.dispose()
    port = _free_port()
    exe = shutil.which("gearwatch", path=str(Path(sys.executable).parent)) or "gearwatch"
    full = {**os.environ, "GEARWATCH_DATA_DIR": str(settings.data_dir), "GEARWATCH_CACHE_DIR": str(cache_dir),
            "GEARWATCH_ANALYSIS_WORKERS": "1", **(env or {})}
    full.pop("GEARWATCH_DATABASE_URL", None)
    proc = subprocess.Popen([exe, "serve", "--host", "127.0.0.1", "--port", str(port)], env=full,
                            stdout=subprocess.DEVNULL, stderr=open(tmp / "server.log", "wb"))
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"gearwatch serve exited: {(tmp / 'server.log').read_text()[-2000:]}")
        try:
            if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                return Server(url, key, asset_id, proc, settings.data_dir)
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError("gearwatch serve did not start within 60 s")
