"""Dedupe before analysis: identical simultaneous uploads run one analysis (the upload claim's
primary key decides which), a killed holder's claim is taken over, and a rejected upload leaves
no row of any kind (not even the twin curve it built)."""

from __future__ import annotations

import re
import socket
import threading
import time
from datetime import datetime, timedelta, timezone

import httpx
import pytest
from sqlalchemy import func, select

from db.models import Base, Record, UploadClaim
from service.records.documents import service_sessions
from db.session import make_engine
from service import monitor as monitor_module
from service.demo import ServerThread
from service.records import intake
from tests.service.helpers import PRESET, blob_files, h, synthetic_wav, upload, variant

#: Tables an upload may write to; a rejected one must leave each of them as it was.
UPLOAD_TABLES = ("records", "analyses", "baselines", "twin_curves", "upload_claims", "metric_rollups",
                 "metric_rollups_daily", "asset_latest", "outbox")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _analyses_total(text: str) -> float:
    return sum(float(v) for v in re.findall(r'^gearwatch_analyses_total\{[^}]*\} (\S+)$', text, re.M))


def _counts(settings) -> dict[str, int]:
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        out = {name: s.scalar(select(func.count()).select_from(Base.metadata.tables[name])) for name in UPLOAD_TABLES}
    engine.dispose()
    return out


@pytest.mark.contract
def test_identical_simultaneous_uploads_run_one_analysis(settings, keys, monkeypatch) -> None:
    from service.app import create_app

    runs: list[str] = []
    real = monitor_module.run_job

    def slow_job(job):  # every upload is in flight while the first one is being analysed
        runs.append(job.path)
        time.sleep(1.0)
        return real(job)

    monkeypatch.setattr(monitor_module, "run_job", slow_job)
    port = _free_port()
    server = ServerThread(create_app(settings), "127.0.0.1", port)
    server.start()
    url = f"http://127.0.0.1:{port}"
    wav = synthetic_wav(2.0, 3)
    try:
        with httpx.Client(base_url=url, headers=h(keys["write"]), timeout=120) as c:
            aid = c.post("/api/v1/assets", json={"name": "dup", "preset": PRESET}).json()["id"]
            # a first upload builds the twin curve, so the eight below race only on their analysis
            assert c.post(f"/api/v1/assets/{aid}/records", files={"file": ("a.wav", variant(wav, 1))}).status_code == 201
            before = _analyses_total(c.get("/metrics").text)
        runs.clear()
        gate = threading.Barrier(8)
        answers: list[httpx.Response] = []
        lock = threading.Lock()

        def send(n: int) -> None:
            with httpx.Client(base_url=url, headers=h(keys["write"]), timeout=120) as c:
                gate.wait()
                r = c.post(f"/api/v1/assets/{aid}/records", files={"file": (f"same-{n}.wav", wav)})
            with lock:
                answers.append(r)

        threads = [threading.Thread(target=send, args=(n,)) for n in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        with httpx.Client(base_url=url, headers=h(keys["read"]), timeout=60) as c:
            metrics = c.get("/metrics").text
    finally:
        server.stop()
    assert sorted(r.status_code for r in answers) == [200] * 7 + [201], [r.text[:200] for r in answers]
    bodies = [r.json() for r in answers]
    assert len({b["id"] for b in bodies}) == 1
    assert sorted(b["duplicate"] for b in bodies) == [False] + [True] * 7
    assert all(b["analysis"] == bodies[0]["analysis"] for b in bodies)
    assert len(runs) == 1
    assert _analyses_total(metrics) == before + 1
    assert re.search(r"^gearwatch_duplicate_uploads_total 7\.0$", metrics, re.M)
    counts = _counts(settings)
    assert counts["records"] == 2 and counts["analyses"] == 2 and counts["upload_claims"] == 0


@pytest.mark.contract
def test_a_killed_uploads_claim_is_taken_over(client, keys, asset, settings) -> None:
    wav = synthetic_wav(1.0, 5)
    import hashlib

    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:  # what a process killed during the analysis leaves
        s.add(UploadClaim(asset_id=asset["id"], content_hash=hashlib.sha256(wav).hexdigest(),
                          claimed_until=datetime.now(timezone.utc) - timedelta(seconds=1)))
        s.commit()
    r = upload(client, keys["write"], asset["id"], wav)
    assert r.status_code == 201 and not r.json()["duplicate"]
    with service_sessions(settings, engine)() as s:
        assert s.scalar(select(func.count()).select_from(UploadClaim)) == 0
        assert s.scalar(select(func.count(Record.id))) == 1
    engine.dispose()


@pytest.mark.contract
def test_a_rejected_upload_leaves_no_row(client, keys, asset, settings) -> None:
    """A rejected upload stores nothing (the asset's twin curve is the asset's: stored when it was
    built, at the asset's creation here, from the shared cache)."""
    empty = _counts(settings)
    assert all(n == 0 for name, n in empty.items() if name != "twin_curves") and empty["twin_curves"] == 1
    noise = variant(synthetic_wav(0.0, 0), 5, level=1e4)
    rejected = [upload(client, keys["write"], asset["id"], b"\x00\x01junk" * 99, name="x.bin"),
                upload(client, keys["write"], asset["id"], noise, baseline_depth_um=0),  # no mesh: no baseline
                upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), fs="-5")]
    assert [r.status_code for r in rejected] == [415, 422, 422], [r.text for r in rejected]
    assert _counts(settings) == empty
    assert blob_files(settings) == []
    assert upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0)).status_code == 201
    counts = _counts(settings)
    assert counts["twin_curves"] == 1 and counts["records"] == 1


def test_a_held_claim_is_renewed_while_its_analysis_runs(settings, keys, monkeypatch) -> None:
    from service.monitor import Monitor

    monkeypatch.setattr(intake, "CLAIM_LEASE_S", 0.6)
    engine = make_engine(settings.database)
    sessions = service_sessions(settings, engine)
    with sessions() as s:
        from service.fleet.assets import create_asset

        aid = create_asset(s, name="lease", preset=PRESET).id
    monitor = Monitor(settings, sessions)
    try:
        assert monitor._claim(aid, "ab" * 32) is None
        with sessions() as s:
            first = s.scalar(select(UploadClaim.claimed_until))
        time.sleep(1.0)  # longer than the lease: only the renewal keeps it
        with sessions() as s:
            renewed = s.scalar(select(UploadClaim.claimed_until))
        assert renewed > first and renewed > datetime.now(timezone.utc)
        monitor._release(aid, "ab" * 32)
        with sessions() as s:
            assert s.scalar(select(func.count()).select_from(UploadClaim)) == 0
    finally:
        monitor.close()
        engine.dispose()
