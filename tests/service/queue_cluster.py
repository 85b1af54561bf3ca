"""A queued-mode installation for the tests, on servers the tests start: a Redis on a free port
(``redis-server``, nothing on disk), a PostgreSQL cluster of its own (``initdb``/``pg_ctl`` as an
unprivileged user on a free port) or, where that cannot run, a database created for the run on the
machine's PostgreSQL; ``gearwatch serve`` and ``gearwatch worker`` processes over them."""

from __future__ import annotations

import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import httpx

GEARWATCH = str(Path(sys.executable).with_name("gearwatch"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ProcessDied(AssertionError):
    pass


def _alive(proc: subprocess.Popen, log: Path) -> bool:
    if proc.poll() is not None:
        raise ProcessDied(f"{log.name} ended with {proc.returncode}: {log.read_text(errors='replace')[-1500:]}")
    return True


def wait_for(check, timeout_s: float, what: str, poll_s: float = 0.2):
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            got = check()
        except ProcessDied:
            raise
        except Exception:  # a server not up yet
            got = None
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(poll_s)


@dataclass
class RedisServer:
    port: int
    proc: subprocess.Popen

    @classmethod
    def start(cls, folder: Path) -> RedisServer:
        port = free_port()
        proc = subprocess.Popen(["redis-server", "--port", str(port), "--bind", "127.0.0.1", "--save", "",
                                 "--appendonly", "no", "--dir", str(folder)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        server = cls(port, proc)
        wait_for(lambda: server.cli("PING").strip() == "PONG", 20, "redis-server")
        return server

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def cli(self, *args: str) -> str:
        return subprocess.run(["redis-cli", "-p", str(self.port), *args], capture_output=True, text=True,
                              timeout=10).stdout

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


def _unprivileged() -> list[str] | None:
    """The prefix that runs a command as an unprivileged user (initdb refuses root), or None."""
    if os.geteuid() != 0:
        return []
    if shutil.which("runuser") is None:
        return None
    try:
        pwd.getpwnam("nobody")
    except KeyError:
        return None
    return ["runuser", "-u", "nobody", "--"]


@dataclass
class OwnPostgres:
    """A PostgreSQL cluster of the test's own, which it may stop and start."""

    folder: Path
    port: int
    prefix: list[str]

    @classmethod
    def start(cls, folder: Path) -> OwnPostgres | str:
        """The running cluster, or why it cannot run here."""
        prefix = _unprivileged()
        if prefix is None or shutil.which("initdb") is None or shutil.which("pg_ctl") is None:
            return "initdb/pg_ctl or an unprivileged user (runuser, nobody) is missing"
        folder.mkdir(parents=True, exist_ok=True)
        if prefix:
            shutil.chown(folder, "nobody")
            os.chmod(folder.parent, 0o755)
            parent = folder.parent
            while parent != parent.parent:  # nobody must reach the folder
                os.chmod(parent, os.stat(parent).st_mode | 0o011)
                parent = parent.parent
        done = subprocess.run([*prefix, "initdb", "-D", str(folder / "data"), "-U", "gw", "--auth=trust",
                               "--no-sync", "-E", "UTF8"], capture_output=True, text=True, timeout=180)
        if done.returncode != 0:
            return f"initdb failed: {done.stderr.strip()[-300:]}"
        pg = cls(folder, free_port(), prefix)
        pg.pg_ctl_start()
        return pg

    @property
    def url(self) -> str:
        return f"postgresql+psycopg://gw@127.0.0.1:{self.port}/postgres"

    def pg_ctl_start(self) -> None:
        opts = f"-p {self.port} -k {self.folder} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200"
        done = subprocess.run([*self.prefix, "pg_ctl", "-D", str(self.folder / "data"), "-l", str(self.folder / "log"),
                               "-o", opts, "-w", "-t", "60", "start"], capture_output=True, text=True, timeout=90)
        if done.returncode != 0:  # what pg_ctl and the server said, not only the exit status
            log = (self.folder / "log").read_text()[-1500:] if (self.folder / "log").exists() else ""
            raise RuntimeError(f"pg_ctl start failed ({done.returncode}): {done.stdout} {done.stderr}\n{log}")

    def pg_ctl_stop(self, mode: str = "fast") -> None:
        subprocess.run([*self.prefix, "pg_ctl", "-D", str(self.folder / "data"), "-m", mode, "-w", "stop"],
                       check=True, capture_output=True, timeout=90)

    def remove(self) -> None:
        """Stop the cluster for good at the end: fast, else immediate (a loaded machine can take
        longer than pg_ctl waits), and nothing when it is not running any more."""
        for mode in ("fast", "immediate"):
            if subprocess.run([*self.prefix, "pg_ctl", "-D", str(self.folder / "data"), "status"],
                              capture_output=True, timeout=30).returncode != 0:
                return
            try:
                self.pg_ctl_stop(mode)
                return
            except subprocess.CalledProcessError:
                continue


def shared_postgres_database(admin_url: str) -> tuple[str, object] | None:
    """A database created for the run on the machine's PostgreSQL (and its admin engine), or None."""
    import sqlalchemy as sa

    try:
        admin = sa.create_engine(admin_url, isolation_level="AUTOCOMMIT")
        name = f"gw_queue_{uuid.uuid4().hex[:12]}"
        with admin.connect() as c:
            c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    except Exception:
        return None
    return admin_url.rsplit("/", 1)[0] + f"/{name}", admin


@dataclass
class Cluster:
    """API and worker processes of one installation."""

    folder: Path
    env: dict[str, str]
    api_ports: list[int] = field(default_factory=list)
    apis: list[subprocess.Popen] = field(default_factory=list)
    workers: dict[int, subprocess.Popen] = field(default_factory=dict)
    worker_ports: dict[int, int] = field(default_factory=dict)
    scheduler: subprocess.Popen | None = None

    def _spawn(self, name: str, args: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
        log = open(self.folder / f"{name}.log", "ab")
        return subprocess.Popen([GEARWATCH, *args], env={**self.env, **(env or {})}, stdout=log, stderr=log,
                                start_new_session=True)

    def start_api(self) -> str:
        port = free_port()
        self.api_ports.append(port)
        self.apis.append(self._spawn(f"api-{port}", ["serve", "--port", str(port)]))
        url = f"http://127.0.0.1:{port}"
        proc = self.apis[-1]
        wait_for(lambda: _alive(proc, self.folder / f"api-{port}.log")
                 and httpx.get(url + "/healthz", timeout=2).status_code == 200, 300, f"the API on {port}")
        return url

    @property
    def api_urls(self) -> list[str]:
        return [f"http://127.0.0.1:{p}" for p in self.api_ports]

    def start_worker(self, i: int) -> None:
        port = self.worker_ports.setdefault(i, free_port())
        self.workers[i] = self._spawn(f"worker-{i}", ["worker", "--processes", "1", "--threads", "1"],
                                      {"GEARWATCH_WORKER_METRICS_PORT": str(port)})
        proc = self.workers[i]
        wait_for(lambda: _alive(proc, self.folder / f"worker-{i}.log")
                 and httpx.get(f"http://127.0.0.1:{port}/metrics", timeout=2).status_code == 200, 300,
                 f"worker {i}'s metrics")

    def worker_metric(self, i: int, name: str) -> float:
        text = httpx.get(f"http://127.0.0.1:{self.worker_ports[i]}/metrics", timeout=10).text
        return sum(float(line.split()[-1]) for line in text.splitlines()
                   if line.startswith(name) and not line.startswith("#"))

    def kill_worker(self, i: int) -> None:
        """kill -9 the worker (its process group: dramatiq's main process and its worker process)."""
        proc = self.workers.pop(i)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)

    def stop_worker(self, i: int) -> None:
        proc = self.workers.pop(i)
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)

    def start_scheduler(self, env: dict[str, str]) -> None:
        self.scheduler = self._spawn("scheduler", ["scheduler"], env)

    def stop_scheduler(self) -> None:
        if self.scheduler is not None:
            os.killpg(self.scheduler.pid, signal.SIGTERM)
            self.scheduler.wait(60)
            self.scheduler = None

    def stop(self) -> None:
        self.stop_scheduler()
        for i in list(self.workers):
            self.stop_worker(i)
        for proc in self.apis:
            os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.apis:
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
