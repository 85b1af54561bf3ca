"""Fixtures of the service tests: a fresh database per test (SQLite in the test's folder, or a
fresh PostgreSQL database when ``GEARWATCH_TEST_DATABASE=postgresql``), a blob store per test (a
folder in the test's data directory, or a fresh prefix on a local S3 server when
``GEARWATCH_TEST_BLOB_STORE=s3``: ``tests/service/s3.py``), API keys of every scope, and synthetic
records of the paper's gearbox (the twin curve is built once per test session)."""

from __future__ import annotations

import fcntl
import os
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from db.migrate import upgrade
from db.session import make_engine, session_factory
from service.app import create_app
from service.access.keys import create_key
from service.records.documents import service_sessions
from service.settings import Settings
from tests.service.helpers import PRESET, h
from tests.service.s3 import S3Server, s3_wanted

PG_ADMIN_URL = os.environ.get("GEARWATCH_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def postgres_wanted() -> bool:
    return os.environ.get("GEARWATCH_TEST_DATABASE", "sqlite") == "postgresql"


def _pg_database() -> Iterator[str]:
    import sqlalchemy as sa

    try:
        admin = sa.create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
        with admin.connect() as c:
            name = f"gw_test_{uuid.uuid4().hex[:12]}"
            c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    except Exception as exc:  # no driver, no server, no rights: say which
        pytest.skip(f"GEARWATCH_TEST_DATABASE=postgresql but no PostgreSQL server answers at {PG_ADMIN_URL} ({exc})")
    url = PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    try:
        yield url
    finally:
        with admin.connect() as c:
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture
def database_url(tmp_path) -> Iterator[str]:
    if postgres_wanted():
        yield from _pg_database()
    else:
        yield f"sqlite:///{tmp_path / 'gearwatch.db'}"


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory) -> Iterator[S3Server]:
    """moto's S3 server for the session; boto3 finds it through the ``AWS_*`` variables, set here
    for the session (so the API, worker and scheduler processes a test starts inherit them)."""
    server = S3Server.start(tmp_path_factory.mktemp("s3") / "moto.log")
    saved = {k: os.environ.get(k) for k in server.env}
    os.environ.update(server.env)
    try:
        yield server
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        server.stop()


@pytest.fixture
def blob_url(request, monkeypatch) -> str | None:
    """The test's ``GEARWATCH_BLOB_URL``: None (the data directory's folder), or a fresh prefix on
    the local S3 server when ``GEARWATCH_TEST_BLOB_STORE=s3``, also in the environment (for the CLI
    commands a test runs in-process)."""
    if not s3_wanted():
        return None
    url = request.getfixturevalue("s3_server").url()
    monkeypatch.setenv("GEARWATCH_BLOB_URL", url)
    return url


#: A small wear-rate table for the prognosis (one speed, three torques, 8 x 6 cells): any test that
#: reaches GET .../prognosis (the schemathesis run does) builds it in seconds, not minutes.
WEAR_TABLE = {"wear_table_profile_cells": 8, "wear_table_width_cells": 6, "wear_table_speed_factors": [1.0],
              "wear_table_torque_factors": [0.75, 1.0, 1.25], "wear_table_depth_um": 30.0}


@pytest.fixture
def settings(tmp_path, curve_cache, database_url, blob_url) -> Settings:
    # analyses in the request's thread: a process pool per test would spawn interpreters for
    # nothing; test_concurrent_uploads_over_a_real_server runs the pool
    return Settings(data_dir=tmp_path / "data", cache_dir=curve_cache, database_url=database_url, analysis_workers=0,
                    blob_url=blob_url, allowed_hosts=["testserver", "127.0.0.1", "localhost"], **WEAR_TABLE)


@pytest.fixture(scope="session")
def wear_table_file(curve_cache) -> Path:
    """The preset's wear-rate table as the twin-curve store keeps it, built once for every test of
    every worker and run (in the curve cache, whose name follows the twin's sources) under a file
    lock: a test that needs a prognosis reads a prepared table instead of building one."""
    from service import asset_prognosis
    from service.analysis.twin_views import resolve
    from twin.wear_law import tabulate_wear_rate

    path = curve_cache / "wear-table-prognosis.npz"
    with open(curve_cache / ".wear-table.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not path.exists():
                settings = Settings(cache_dir=curve_cache, **WEAR_TABLE)
                ctx = resolve(PRESET)
                grid, wear_settings = asset_prognosis.table_settings(settings)
                table = tabulate_wear_rate(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, grid, wear_settings)
                tmp = path.with_name(path.name + ".tmp")
                with open(tmp, "wb") as f:
                    np.savez(f, **table.to_arrays())
                tmp.replace(path)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return path


@pytest.fixture
def prepared_wear_table(settings, sessions, wear_table_file):
    """Store the preset's wear-rate table for an asset (by id) in the test's database, as a finished
    background build leaves it: the first GET of its prognosis answers at once."""
    from db.models import Asset, TwinCurveRow
    from service import asset_prognosis
    from service.curves.keys import asset_context

    def prepare(asset_id: int) -> None:
        with np.load(wear_table_file, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        with sessions() as s:
            key = asset_prognosis.table_key(asset_context(s.get(Asset, asset_id)), settings)
            if s.scalar(select(TwinCurveRow.id).where(TwinCurveRow.key == key)) is None:
                s.add(TwinCurveRow(key=key, arrays=asset_prognosis._to_bytes(arrays, key)))
                s.commit()

    return prepare


@pytest.fixture
def keys(settings) -> dict[str, str]:
    upgrade(settings.database)
    engine = make_engine(settings.database)
    with session_factory(engine)() as s:
        out = {scope: create_key(s, f"{scope}-key", scope) for scope in ("read", "write", "admin")}
    engine.dispose()
    return out


@pytest.fixture
def sessions(settings):
    """A session factory on the test's migrated database, for tests that read or plant rows."""
    upgrade(settings.database)
    engine = make_engine(settings.database)
    yield service_sessions(settings, engine)
    engine.dispose()


@pytest.fixture
def client(settings, keys) -> Iterator[TestClient]:
    # a loopback client: /metrics answers loopback clients only when GEARWATCH_METRICS_TOKEN is unset
    with TestClient(create_app(settings), client=("127.0.0.1", 50000)) as c:
        yield c


@pytest.fixture
def asset(client, keys) -> dict:
    r = client.post("/api/v1/assets", json={"name": "gb2", "preset": PRESET}, headers=h(keys["write"]))
    assert r.status_code == 201, r.text
    return r.json()


def _answers(host: str, port: int) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


@pytest.fixture(scope="session")
def mqtt_broker() -> tuple[str, int]:
    """The machine's Mosquitto on 127.0.0.1:1883, started (``mosquitto -d``, left running like the
    machine's other services) when nothing answers there."""
    import shutil
    import subprocess
    import time

    host, port = "127.0.0.1", 1883
    if not _answers(host, port):
        if shutil.which("mosquitto") is None:
            pytest.skip("no MQTT broker on 127.0.0.1:1883 and no mosquitto to start")
        subprocess.run(["mosquitto", "-d"], check=True)
        deadline = time.monotonic() + 10
        while not _answers(host, port):
            assert time.monotonic() < deadline, "mosquitto -d started but nothing answers on 127.0.0.1:1883"
            time.sleep(0.1)
    return host, port
