"""Housekeeping of the blob store: it removes staging files and unreferenced blobs older than the
grace period and nothing else; it is safe beside running uploads (also re-uploads of the bytes of
an unreferenced blob it is removing) and after a kill -9 of the server during uploads it leaves
only the blobs of acknowledged records, each matching its SHA-256."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import select

from db.models import Record, UploadClaim
from service.records.documents import service_sessions
from db.session import make_engine
from service.ingest.blobs import DirectoryBlobStore as BlobStore
from service.demo import ServerThread
from service.jobs.housekeeping import housekeep
from tests.service.helpers import PRESET, h, synthetic_wav, upload, variant

HOUR_AGO = time.time() - 3600 - 60


def _age(path: Path, when: float = HOUR_AGO) -> None:
    os.utime(path, (when, when))


def _plant_blob(blobs: BlobStore, data: bytes, when: float = HOUR_AGO) -> Path:
    digest = hashlib.sha256(data).hexdigest()
    path = blobs.root / blobs.relpath(digest)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    _age(path, when)
    return path


def _plant_staging(blobs: BlobStore, name: str, size: int, when: float = HOUR_AGO) -> Path:
    blobs.staging.mkdir(parents=True, exist_ok=True)
    path = blobs.staging / name
    path.write_bytes(os.urandom(size))
    _age(path, when)
    return path


def _sessions(settings):
    engine = make_engine(settings.database)
    return engine, service_sessions(settings, engine)


def _check_store(settings) -> dict[str, str]:
    """Every blob is a record's and matches its SHA-256, every record has its blob, and no staging
    or moved-aside file is left. Returns content hash -> blob path of the records."""
    engine, sessions = _sessions(settings)
    with sessions() as s:
        records = dict(s.execute(select(Record.content_hash, Record.blob)).all())
    engine.dispose()
    root = settings.data_dir / "blobs"
    assert {p.name for p in root.glob("??/*")} == set(records), "a blob without a record, or a record without its blob"
    for digest, rel in records.items():
        assert hashlib.sha256((root / rel).read_bytes()).hexdigest() == digest
    assert list(root.glob(".staging/*")) == [] and list(root.glob(".trash/*")) == []
    return records


@pytest.mark.contract
def test_housekeeping_removes_only_old_leftovers(client, keys, asset, settings, cli, monkeypatch) -> None:
    blobs = BlobStore(settings.data_dir / "blobs")
    kept = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0)).json()
    _age(blobs.root / blobs.relpath(kept["content_hash"]))  # old but referenced: kept
    deleted = upload(client, keys["write"], asset["id"], synthetic_wav(2.0, 1)).json()
    assert client.delete(f"/api/v1/records/{deleted['id']}", headers=h(keys["admin"])).status_code == 204
    gone_blob = blobs.root / blobs.relpath(deleted["content_hash"])
    _age(gone_blob)  # a deleted record's blob, old: removed
    orphan = _plant_blob(blobs, b"an orphan committed by a killed upload" * 100)
    young_orphan = _plant_blob(blobs, b"a blob whose record commit is in flight" * 10, when=time.time())
    stale = _plant_staging(blobs, "upload-killed", 5000)
    fresh = _plant_staging(blobs, "upload-running", 3000, when=time.time())
    # a run killed after moving a referenced blob aside: the next run puts it back
    kept_path = blobs.root / blobs.relpath(kept["content_hash"])
    (blobs.root / ".trash").mkdir(exist_ok=True)
    os.rename(kept_path, blobs.root / ".trash" / kept["content_hash"])
    for name, value in (("GEARWATCH_DATABASE_URL", settings.database), ("GEARWATCH_DATA_DIR", str(settings.data_dir))):
        monkeypatch.setenv(name, value)
    code, out, err = cli("housekeeping", "--json")
    assert code == 0, err
    assert json.loads(out) == {"staging_removed": 1, "blobs_removed": 2,
                               "bytes_freed": 5000 + 3800 + deleted["size_bytes"], "claims_removed": 0,
                               "raw_expired": 0, "audit_expired": 0, "docs_expired": 0, "documents_removed": 0}
    assert kept_path.exists() and not gone_blob.exists() and not orphan.exists() and not stale.exists()
    assert young_orphan.exists() and fresh.exists()
    assert client.get(f"/api/v1/records/{kept['id']}/raw", headers=h(keys["read"])).status_code == 200
    # nothing old is left: a second run removes nothing
    code, out, _ = cli("housekeeping", "--json")
    assert json.loads(out) == {"staging_removed": 0, "blobs_removed": 0, "bytes_freed": 0, "claims_removed": 0,
                               "raw_expired": 0, "audit_expired": 0, "docs_expired": 0, "documents_removed": 0}


@pytest.mark.contract
def test_a_reupload_of_an_unreferenced_blobs_bytes_keeps_it(client, keys, asset, settings) -> None:
    """The bytes of a deleted record, old and awaiting housekeeping, uploaded again: the commit
    refreshes the blob's time, so housekeeping keeps it for the new record."""
    blobs = BlobStore(settings.data_dir / "blobs")
    wav = synthetic_wav(1.0, 2)
    first = upload(client, keys["write"], asset["id"], wav).json()
    assert client.delete(f"/api/v1/records/{first['id']}", headers=h(keys["admin"])).status_code == 204
    path = blobs.root / blobs.relpath(first["content_hash"])
    _age(path)
    again = upload(client, keys["write"], asset["id"], wav)
    assert again.status_code == 201
    assert path.stat().st_mtime > time.time() - 60
    engine, sessions = _sessions(settings)
    assert housekeep(blobs, sessions, 3600).blobs_removed == 0
    engine.dispose()
    assert client.get(f"/api/v1/records/{again.json()['id']}/raw", headers=h(keys["read"])).content == wav


@pytest.mark.contract
def test_housekeeping_during_50_concurrent_uploads_removes_none_of_theirs(settings, keys) -> None:
    """50 uploads at once (10 of them the bytes of old unreferenced blobs) while housekeeping runs
    in a loop: every upload is stored with its blob intact; the old leftovers planted beside them
    are removed."""
    from service.app import create_app

    # the per-key upload cap of the service must not refuse these 50
    busy = settings.model_copy(update={"max_uploads_per_key": 100})
    blobs = BlobStore(settings.data_dir / "blobs")
    base = synthetic_wav(3.0, 9, duration_s=2.0)
    bodies = [variant(base, 500 + i) for i in range(50)]
    port = _free_port()
    server = ServerThread(create_app(busy), "127.0.0.1", port)
    server.start()
    reused = [_plant_blob(blobs, body) for body in bodies[:10]]  # deleted records' bytes, uploaded again
    junk = [_plant_blob(blobs, os.urandom(2000)) for _ in range(10)]
    stale = [_plant_staging(blobs, f"upload-dead-{i}", 1000) for i in range(5)]
    url = f"http://127.0.0.1:{port}"
    engine, sessions = _sessions(settings)
    stop = threading.Event()
    runs: list = []

    def keep_housekeeping() -> None:
        while not stop.is_set():
            runs.append(housekeep(blobs, sessions, busy.housekeeping_grace_s))

    answers: list[httpx.Response] = []
    lock = threading.Lock()
    try:
        with httpx.Client(base_url=url, headers=h(keys["write"]), timeout=300) as c:
            aid = c.post("/api/v1/assets", json={"name": "busy", "preset": PRESET}).json()["id"]
            c.post(f"/api/v1/assets/{aid}/records", files={"file": ("b.wav", synthetic_wav(0.0, 0, duration_s=2.0))})
        gate = threading.Barrier(50)

        def send(i: int) -> None:
            with httpx.Client(base_url=url, headers=h(keys["write"]), timeout=300) as c:
                gate.wait()
                r = c.post(f"/api/v1/assets/{aid}/records", files={"file": (f"u{i}.wav", bodies[i])})
            with lock:
                answers.append(r)

        cleaner = threading.Thread(target=keep_housekeeping)
        cleaner.start()
        threads = [threading.Thread(target=send, args=(i,)) for i in range(50)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        stop.set()
        cleaner.join()
    finally:
        stop.set()
        server.stop()
        engine.dispose()
    assert [r.status_code for r in answers] == [201] * 50, [r.text[:200] for r in answers if r.status_code != 201]
    assert len(runs) >= 2
    assert all(p.exists() for p in reused) and not any(p.exists() for p in junk + stale)
    records = _check_store(settings)
    assert {hashlib.sha256(b).hexdigest() for b in bodies} <= set(records)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(settings, port: int) -> subprocess.Popen:
    """`gearwatch serve` as a subprocess (its own process group: its analysis processes with it)."""
    env = {**os.environ, "GEARWATCH_DATABASE_URL": settings.database, "GEARWATCH_DATA_DIR": str(settings.data_dir),
           "GEARWATCH_CACHE_DIR": str(settings.cache_dir), "GEARWATCH_ANALYSIS_WORKERS": "2"}
    exe = Path(sys.executable).with_name("gearwatch")
    proc = subprocess.Popen([str(exe), "serve", "--port", str(port)], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("gearwatch serve did not start")


@pytest.mark.contract
@pytest.mark.slow
def test_kill_9_during_uploads_then_housekeeping(settings, keys) -> None:
    """8 clients upload distinct records to a `gearwatch serve` subprocess; it is killed (SIGKILL,
    with its analysis processes) while uploads are staged; housekeeping afterwards leaves exactly
    the blobs of the stored records, every acknowledged record among them, intact."""
    port = _free_port()
    proc = _serve(settings, port)
    url = f"http://127.0.0.1:{port}"
    staging = settings.data_dir / "blobs" / ".staging"
    base = synthetic_wav(3.0, 11, duration_s=8.0, fs=25600.0)
    acknowledged: dict[str, int] = {}
    lock = threading.Lock()
    killed = threading.Event()
    try:
        with httpx.Client(base_url=url, headers=h(keys["write"]), timeout=120) as c:
            aid = c.post("/api/v1/assets", json={"name": "killed", "preset": PRESET}).json()["id"]
            assert c.post(f"/api/v1/assets/{aid}/records", files={"file": ("b.wav", base)}).status_code == 201

        def client(n: int) -> None:
            with httpx.Client(base_url=url, headers=h(keys["write"]), timeout=120) as c:
                for i in range(100):
                    if killed.is_set():
                        return
                    body = variant(base, 10_000 * n + i)
                    try:
                        r = c.post(f"/api/v1/assets/{aid}/records", files={"file": (f"k{n}-{i}.wav", body)})
                    except httpx.HTTPError:
                        return  # the server is gone
                    if r.status_code == 201:
                        with lock:
                            acknowledged[hashlib.sha256(body).hexdigest()] = r.json()["id"]

        threads = [threading.Thread(target=client, args=(n,)) for n in range(8)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not (len(acknowledged) >= 12 and any(staging.iterdir())):
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
        killed.set()
        left_staged = len(list(staging.iterdir()))
        for t in threads:
            t.join()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert len(acknowledged) >= 12 and left_staged > 0
    # the service is down: no upload of its is in flight, so nothing is too young to remove
    engine, sessions = _sessions(settings)
    done = housekeep(BlobStore(settings.data_dir / "blobs"), sessions, grace_s=0)
    engine.dispose()
    assert done.staging_removed >= left_staged
    records = _check_store(settings)
    assert set(acknowledged) <= set(records)
    engine, sessions = _sessions(settings)
    with sessions() as s:  # claims of uploads killed in their analysis: none of an acknowledged one
        claimed = set(s.scalars(select(UploadClaim.content_hash)))
    engine.dispose()
    assert not claimed & set(acknowledged)
