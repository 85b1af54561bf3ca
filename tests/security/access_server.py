"""A real ``gearwatch serve`` in a subprocess for the access tests (slow clients and memory need the
real server and its own process), with API keys of every scope in its database."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from db.migrate import upgrade
from db.session import make_engine, session_factory
from service.access.keys import create_key

ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Served:
    url: str
    host: str
    port: int
    pid: int
    data_dir: Path
    keys: dict[str, str]

    @property
    def staging(self) -> Path:
        return self.data_dir / "blobs" / ".staging"

    def staged_files(self) -> list[Path]:
        return sorted(self.staging.glob("*")) if self.staging.exists() else []

    def rss_kib(self, field: str = "VmRSS") -> int:
        for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
        raise AssertionError(f"no {field} in /proc/{self.pid}/status")

    def reset_peak_rss(self) -> None:
        """Reset the process's peak RSS (VmHWM) to its current RSS (Linux: clear_refs 5)."""
        Path(f"/proc/{self.pid}/clear_refs").write_text("5")

    def connect(self, timeout_s: float = 30.0) -> socket.socket:
        return socket.create_connection((self.host, self.port), timeout=timeout_s)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def serve(tmp_path: Path, curve_cache: Path | None = None, **env: str) -> Iterator[Served]:
    """``gearwatch serve`` on a free port over a fresh SQLite database in ``tmp_path``; ``env``:
    further ``GEARWATCH_*`` settings (names without the prefix)."""
    data = tmp_path / "data"
    data.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{data / 'gearwatch.db'}"
    upgrade(url)
    engine = make_engine(url)
    with session_factory(engine)() as s:
        keys = {scope: create_key(s, f"{scope}-key", scope) for scope in ("read", "write", "admin")}
    engine.dispose()
    port = free_port()
    environ = {**os.environ, "GEARWATCH_DATA_DIR": str(data), "GEARWATCH_DATABASE_URL": url,
               "GEARWATCH_CACHE_DIR": str(curve_cache or tmp_path / "cache"), "GEARWATCH_ANALYSIS_WORKERS": "0",
               **{f"GEARWATCH_{k.upper()}": str(v) for k, v in env.items()}}
    log = open(tmp_path / "server.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--port", str(port)], cwd=ROOT,
                            env=environ, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"the server exited: {(tmp_path / 'server.log').read_text()}")
            try:
                if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise AssertionError("the server did not start within 60 s")
            time.sleep(0.1)
        yield Served(f"http://127.0.0.1:{port}", "127.0.0.1", port, proc.pid, data, keys)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def read_response(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes (or resets) the connection."""
    out = bytearray()
    while True:
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:
            break
        if not chunk:
            break
        out += chunk
    return bytes(out)
