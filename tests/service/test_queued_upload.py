"""Queued mode's upload in the API process, on the machine's Redis (127.0.0.1:6379, a namespace of
the test's own) and the test's database: what the 202 checked (the form and the record's headers,
each refusal storing nothing and enqueueing nothing), the record it stored, and the worker's job
that finds what only the samples show, failing that record with the reader's message."""

from __future__ import annotations

import io
import uuid

import numpy as np
import pytest
import redis
from fastapi.testclient import TestClient
from scipy.io import wavfile
from sqlalchemy import func, select

from db.models import Record
from service.app import create_app
from service.jobs import queued as jobs
from service.jobs.queue import queue_name
from tests.service.helpers import PRESET, h, synthetic_wav, upload

REDIS_URL = "redis://127.0.0.1:6379/0"


@pytest.fixture
def queued(settings, keys):
    """(client, settings, Redis connection) of an app in queued mode; the namespace's keys go after."""
    try:
        conn = redis.Redis.from_url(REDIS_URL)
        conn.ping()
    except redis.RedisError as exc:
        pytest.skip(f"no Redis at {REDIS_URL} ({exc})")
    qs = settings.model_copy(update={"queue_url": REDIS_URL, "queue_namespace": f"test-{uuid.uuid4().hex[:8]}"})
    with TestClient(create_app(qs), client=("127.0.0.1", 50000)) as c:
        yield c, qs, conn
    for key in conn.scan_iter(f"{qs.queue_namespace}*"):
        conn.delete(key)
    conn.close()


def _jobs(conn: redis.Redis, settings) -> int:
    """Messages waiting on the namespace's queue (Dramatiq's Redis layout: a hash of messages)."""
    return conn.hlen(f"{settings.queue_namespace}:{queue_name(settings)}.msgs")


def _wav(vibration: np.ndarray, tacho: np.ndarray, fs: int = 12800) -> bytes:
    buf = io.BytesIO()
    wavfile.write(buf, fs, np.column_stack([vibration, tacho]).astype(np.float32))
    return buf.getvalue()


def _records(sessions) -> int:
    with sessions() as s:
        return s.scalar(select(func.count(Record.id)))


def test_the_202_checks_the_headers_and_stores_nothing_on_a_refusal(queued, keys, sessions):
    client, settings, conn = queued
    aid = client.post("/api/v1/assets", json={"name": "q", "preset": PRESET}, headers=h(keys["write"])).json()["id"]
    good = synthetic_wav(0.0, 3, duration_s=1.0)
    before = _jobs(conn, settings)  # the asset's curve build, queued at its creation
    refusals = [(415, dict(data=b"\x00\x01 not a record " * 50, name="r.bin")),
                (422, dict(data=good, fs="50")),  # outside the bounds of the form
                (422, dict(data=good, fs="9000")),  # contradicts the file's own rate
                (422, dict(data=good, vibration_channel="acc")),  # no such channel
                (422, dict(data=good, unit="V")),  # volts without the sensor's sensitivity
                (422, dict(data=good[:2000])),  # truncated: the header declares more
                (422, dict(data=good, operating_hours="-5"))]
    for status, form in refusals:
        r = upload(client, keys["write"], aid, **form)
        assert r.status_code == status, (form.keys(), r.text)
    assert _records(sessions) == 0 and _jobs(conn, settings) == before
    assert list((settings.data_dir / "blobs").rglob("upload-*")) == []  # no staging file left

    r = upload(client, keys["write"], aid, good, tacho_channel="1")
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] == "queued" and body["analysis"] is None and r.headers["location"].endswith(f"/{body['id']}")
    assert (body["fs_hz"], body["samples"], body["channels"]) == (12800.0, 12800, ["ch0", "ch1"])
    assert (body["fs_source"], body["unit_source"]) == ("file", "default")
    assert _jobs(conn, settings) == before + 1
    with sessions() as s:
        ro = s.get(Record, body["id"]).read_options
    assert (ro["vibration"], ro["tacho"]) == ("ch0", "ch1")


def test_what_only_the_samples_show_fails_the_record_in_its_job(queued, keys, sessions):
    client, settings, conn = queued
    aid = client.post("/api/v1/assets", json={"name": "q", "preset": PRESET}, headers=h(keys["write"])).json()["id"]
    t = np.arange(12800) / 12800
    tacho = np.where(np.mod(t * 20, 1.0) < 0.1, 5.0, 0.0)
    vibration = np.sin(2 * np.pi * 300 * t)
    flat, nan = np.zeros_like(t), np.where(np.arange(t.size) == 777, np.nan, vibration)
    ids = {}
    for name, vib in (("flat", flat), ("nan", nan)):
        r = upload(client, keys["write"], aid, _wav(vib, tacho))
        assert r.status_code == 202, r.text
        ids[name] = r.json()["id"]
    good = upload(client, keys["write"], aid, synthetic_wav(0.0, 4, duration_s=2.0))
    assert good.status_code == 202
    ids["good"] = good.json()["id"]
    with sessions() as s:  # roles the headers leave open (no channel named): the samples decide
        assert s.get(Record, ids["good"]).read_options["tacho"] is None
    monitor = client.app.state.monitor
    for name, record_id in ids.items():  # as gearwatch worker's analyse_record runs the job
        try:
            assert jobs.analyse_record(monitor, record_id) == "analysed"
        except Exception as exc:
            assert name != "good", exc
            assert jobs.is_input_error(exc)  # failed at once, no retry
            assert jobs.note_failure(monitor.sessions, record_id, exc, settings.job_max_retries, final=True)
    with sessions() as s:
        rows = {name: s.get(Record, i) for name, i in ids.items()}
        assert (rows["flat"].status, rows["nan"].status, rows["good"].status) == ("failed", "failed", "analysed")
        assert "is flat" in rows["flat"].error and "NaN/Inf samples (first at index 777)" in rows["nan"].error
        assert (rows["good"].read_options["vibration"], rows["good"].read_options["tacho"]) == ("ch0", "ch1")
        assert rows["good"].error is None
    shown = client.get(f"/api/v1/records/{ids['nan']}", headers=h(keys["read"])).json()
    assert shown["status"] == "failed" and "NaN" in shown["error"] and shown["analysis"] is None
    raw = client.get(f"/api/v1/records/{ids['nan']}/raw", headers=h(keys["read"]))
    assert raw.status_code == 200 and raw.content == _wav(nan, tacho)  # nothing lost: the bytes kept
