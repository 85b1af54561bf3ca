"""``gearwatch demo`` on the service: start the API on the configured database (SQLite by default),
create the paper's gearbox as an asset, upload a simulated run of records from 0 to 720 h (the 0 h
record as the calibration baseline) over HTTP, and compare the estimates with the truth.

Every record is synthesised by the twin with a fixed seed, so a second run uploads the same bytes:
the service recognises them and answers with the stored analyses.
"""

from __future__ import annotations

import contextlib
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any, Iterator

import httpx
import uvicorn
from sqlalchemy.orm import Session

from twin.synthesis import SynthesisSpec

from service.errors import ServiceError
from service.analysis.synthetic_files import write_record
from service.settings import Settings
from service.analysis.twin_views import resolve, simulate_record

ASSET = "demo-paper-gb2"
PRESET = "paper-gb2-stage1"
HOURS = (0, 90, 180, 270, 360, 450, 540, 630, 720)
START = datetime(2026, 1, 5, tzinfo=timezone.utc)
#: Calendar time per operating hour in the demo run (the test rig runs ~16 h a day).
CALENDAR_PER_HOUR = timedelta(hours=1.5)


@dataclass(frozen=True, slots=True)
class DemoRow:
    hours: float
    true_um: float
    estimate_um: float | None
    ci95_um: tuple[float, float] | None
    state: str | None
    record_id: int
    duplicate: bool


class ServerThread:
    """uvicorn in a background thread (so the demo can talk to it over HTTP, as a user would)."""

    def __init__(self, app: Any, host: str, port: int, settings: Settings | None = None) -> None:
        from service.server import guarded_protocol

        # the timeouts of `gearwatch serve` (``settings``, default from the environment)
        self.server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning",
                                                    http=guarded_protocol(settings or Settings())))
        self.thread = threading.Thread(target=self.server.run, name="gearwatch-uvicorn", daemon=True)

    def start(self, timeout_s: float = 60.0) -> None:
        self.thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise ServiceError("the server did not start (is the port in use? try --port)")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


def port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def ensure_asset(client: httpx.Client) -> int:
    r = client.post("/api/v1/assets", json={"name": ASSET, "preset": PRESET, "tags": ["demo", "paper"]})
    if r.status_code == 201:
        return int(r.json()["id"])
    if r.status_code != 409:
        raise ServiceError(f"creating the demo asset failed: {r.status_code} {r.text}")
    for a in client.get("/api/v1/assets", params={"tag": "demo", "limit": 1000}).json()["data"]:
        if a["name"] == ASSET:
            return int(a["id"])
    raise ServiceError(f"an asset named {ASSET!r} exists but cannot be listed")


def upload_run(client: httpx.Client, asset_id: int, progress: Any = None) -> list[DemoRow]:
    """Synthesise and upload the run; the analyses as rows of true vs estimated wear."""
    ctx = resolve(PRESET)
    rows = []
    with tempfile.TemporaryDirectory(prefix="gearwatch-demo-") as tmp:
        for i, hours in enumerate(HOURS):
            spec = SynthesisSpec(duration_s=20.0, fs_hz=25600.0, snr_db=20.0, gain=2.5, path_seed=42, seed=i,
                                 speed_drift_pct=1.0, other_mesh_orders=ctx.gearbox.other_mesh_orders(0))
            sim = simulate_record(ctx, hours=float(hours) if hours else None, depth_um=None if hours else 0.0,
                                  synthesis=spec)
            path = write_record(sim.record, Path(tmp) / f"demo-{hours:03d}h.wav")
            form = {"recorded_at": (START + hours * CALENDAR_PER_HOUR).isoformat(), "operating_hours": str(hours)}
            if hours == 0:
                form["baseline_depth_um"] = "0"
            with open(path, "rb") as fh:
                r = client.post(f"/api/v1/assets/{asset_id}/records", files={"file": (path.name, fh, "audio/wav")},
                                data=form)
            if r.status_code not in (200, 201):
                raise ServiceError(f"upload of {path.name} failed: {r.status_code} {r.text}")
            body = r.json()
            wear = (body.get("analysis") or {}).get("wear")
            rows.append(DemoRow(hours, sim.record.wear_depth_um, None if wear is None else wear["depth_um"],
                                None if wear is None else tuple(wear["ci95_um"]),
                                None if wear is None else wear["state"], int(body["id"]), bool(body.get("duplicate"))))
            if progress is not None:
                progress((i + 1) / len(HOURS))
    return rows


def start_server(settings: Settings, host: str, port: int, with_scheduler: bool = True) -> ServerThread:
    from service.app import create_app

    if not port_free(host, port):
        raise ServiceError(f"port {port} on {host} is in use: give another with --port")
    server = ServerThread(create_app(settings, with_scheduler=with_scheduler), host, port, settings)
    server.start()
    return server


def demo_key(settings: Settings) -> tuple[str, str]:
    """A new admin key for this demo run (stored hashed like any other): (its name, the key).
    :func:`revoke_demo_key` ends it with the run, so runs do not pile up admin keys."""
    from service.access.keys import create_key

    name = f"demo-{datetime.now(timezone.utc):%Y%m%dT%H%M%S.%f}"
    with _sessions(settings) as s:
        return name, create_key(s, name, "admin")


def revoke_demo_key(settings: Settings, name: str) -> None:
    from service.access.keys import revoke_key

    with _sessions(settings) as s:
        revoke_key(s, name)


@contextlib.contextmanager
def _sessions(settings: Settings) -> Iterator[Session]:
    from db.migrate import upgrade
    from db.session import make_engine

    from service.records.documents import service_sessions

    upgrade(settings.database)
    engine = make_engine(settings.database)
    try:
        with service_sessions(settings, engine)() as s:
            yield s
    finally:
        engine.dispose()
