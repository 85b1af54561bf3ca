"""The blob store by URL: the S3 store against moto's standalone server (a local S3
protocol server in its own process, tests/service/s3.py), the URL choosing the store, and the
memory an upload and a download take (streamed: one multipart part at a time).

Smoke test of the fast subset: an upload to an ``s3://`` store is analysed, its raw download gives
the bytes back, and housekeeping removes the object once no record references it."""

from __future__ import annotations

import asyncio
import gc
import hashlib
import os
import time
import tracemalloc

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from db.migrate import upgrade
from db.models import Analysis
from service.records.documents import service_sessions
from db.session import make_engine
from service.app import create_app
from service.access.keys import create_key
from service.ingest.blobs import (BlobGone, BlobStoreUnavailable, BlobUrlError, DirectoryBlobStore, S3BlobStore,
                                  open_blob_store)
from service.jobs.housekeeping import housekeep
from service.settings import Settings
from service.uploads import receive_upload
from tests.service.helpers import PRESET, h, synthetic_wav, upload
from tests.service.s3 import S3Server
from tests.service.test_uploads import _body, _request

MiB = 1024 * 1024
CHUNK = 5 * MiB  # S3's smallest part


@pytest.fixture
def s3_settings(tmp_path, curve_cache, s3_server, database_url) -> Settings:
    return Settings(data_dir=tmp_path / "data", cache_dir=curve_cache, database_url=database_url,
                    analysis_workers=0, blob_url=s3_server.url(), blob_chunk_bytes=CHUNK,
                    allowed_hosts=["testserver"])


def _objects(server: S3Server, store: S3BlobStore) -> list[str]:
    got = server.client().list_objects_v2(Bucket=store.bucket, Prefix=store.prefix + "/")
    return [o["Key"] for o in got.get("Contents", [])]


def test_the_url_chooses_the_store(tmp_path, s3_server) -> None:
    base = {"data_dir": tmp_path / "data"}
    assert isinstance(open_blob_store(Settings(**base)), DirectoryBlobStore)
    assert open_blob_store(Settings(**base)).root == tmp_path / "data" / "blobs"
    assert open_blob_store(Settings(**base, blob_url=str(tmp_path / "shared"))).root == tmp_path / "shared"
    assert open_blob_store(Settings(**base, blob_url=f"file://{tmp_path}/x")).root == tmp_path / "x"
    s3 = open_blob_store(Settings(**base, blob_url="s3://bucket/raw/site-a/"))
    assert isinstance(s3, S3BlobStore) and (s3.bucket, s3.prefix) == ("bucket", "raw/site-a")
    assert s3.key("ab/" + "ab" * 32) == "raw/site-a/ab/" + "ab" * 32
    assert s3.staging == tmp_path / "data" / "staging"
    with pytest.raises(BlobUrlError, match="'gs://b/p'"):
        open_blob_store(Settings(**base, blob_url="gs://b/p"))
    with pytest.raises(BlobUrlError, match="names no bucket"):
        open_blob_store(Settings(**base, blob_url="s3:///p"))


def test_s3_smoke_upload_analysed_download_housekeeping(s3_settings, s3_server) -> None:
    """Upload -> analysed -> raw download -> housekeeping, on an s3:// blob store."""
    upgrade(s3_settings.database)
    engine = make_engine(s3_settings.database)
    sessions = service_sessions(s3_settings, engine)
    with sessions() as s:
        key = create_key(s, "admin", "admin")
    data = synthetic_wav(0.0, 3, duration_s=2.0)
    with TestClient(create_app(s3_settings)) as client:
        store = client.app.state.monitor.blobs
        assert isinstance(store, S3BlobStore)
        asset = client.post("/api/v1/assets", json={"name": "s3-gb", "preset": PRESET}, headers=h(key)).json()
        r = upload(client, key, asset["id"], data)
        assert r.status_code == 201, r.text
        rec = r.json()
        assert rec["status"] == "analysed" and rec["analysis"] is not None and rec["raw"] == "present"
        with sessions() as s:  # the raw file and, beside it, the analysis document
            doc = s.scalar(select(Analysis.doc).where(Analysis.record_id == rec["id"]))
        assert sorted(_objects(s3_server, store)) == sorted([
            f"{store.prefix}/{rec['content_hash'][:2]}/{rec['content_hash']}", f"{store.prefix}/analyses/{doc[:2]}/{doc}"])
        assert list(store.staging.iterdir()) == []  # the staged file went with the commit
        raw = client.get(f"/api/v1/records/{rec['id']}/raw", headers=h(key))
        assert raw.status_code == 200 and raw.content == data
        assert raw.headers["content-length"] == str(len(data))
        assert client.get(f"/api/v1/records/{rec['id']}/plot", headers=h(key)).status_code == 200
        # referenced: kept even when old
        assert housekeep(store, sessions, 0, now=time.time() + 60).blobs_removed == 0
        assert client.delete(f"/api/v1/records/{rec['id']}", headers=h(key)).status_code == 204
        assert housekeep(store, sessions, 3600).blobs_removed == 0  # younger than the grace period
        done = housekeep(store, sessions, 3600, now=time.time() + 7200)
        assert (done.blobs_removed, done.documents_removed) == (1, 1) and done.bytes_freed > len(data)
        assert _objects(s3_server, store) == []
    engine.dispose()


def test_s3_gone_object_is_410_and_an_existing_one_is_renewed(tmp_path, s3_server) -> None:
    store = open_blob_store(Settings(data_dir=tmp_path, blob_url=s3_server.url()))
    data = b"gear" * 1000
    first = store.stage_bytes(data, 10 * MiB)
    rel = store.commit(first)
    assert not first.path.exists() and store.exists(rel)
    before = store.mtime(first.digest)
    time.sleep(1.1)  # LastModified has whole seconds
    again = store.stage_bytes(data, 10 * MiB)
    assert store.commit(again) == rel
    assert store.mtime(first.digest) > before  # a second commit renews housekeeping's clock
    with store.local(rel) as path:
        assert path.read_bytes() == data
    assert not path.exists()
    store.remove(first.digest)
    with pytest.raises(BlobGone, match=r"no longer in the blob store 's3://"):
        store.open(rel)
    with pytest.raises(BlobGone):
        with store.local(rel):
            pass


def _traced_peak(fn) -> int:
    """Bytes allocated by ``fn`` at its peak above what was allocated before (tracemalloc)."""
    gc.collect()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        fn()
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_an_upload_and_a_download_stream_under_two_chunks_of_memory(tmp_path, s3_server) -> None:
    """Peak memory of an upload of 6 chunks (30 MiB) - the request body read into the staging file
    in 64 KiB messages, hashed and committed to S3 in multipart parts - and of its download, each
    under 2x the part size above the baseline. The figures are printed (``-s``)."""
    store = open_blob_store(Settings(data_dir=tmp_path, blob_url=s3_server.url(), blob_chunk_bytes=CHUNK))
    data = os.urandom(6 * CHUNK)
    body = _body(data)
    piece = 64 * 1024
    messages = [{"type": "http.request", "body": body[i:i + piece], "more_body": True}
                for i in range(0, len(body), piece)]
    messages.append({"type": "http.request", "body": b"", "more_body": False})
    del body
    out: dict[str, str] = {}

    def up() -> None:
        form = asyncio.run(receive_upload(_request(messages), store, 64 * CHUNK))
        out["rel"] = store.commit(form.staged)

    # the messages list holds the body already (the baseline): only what the upload adds counts
    up_peak = _traced_peak(up)
    rel = out["rel"]
    assert rel.endswith(hashlib.sha256(data).hexdigest())
    head = s3_server.client().head_object(Bucket=store.bucket, Key=store.key(rel), PartNumber=1)
    assert head["PartsCount"] == 6  # multipart, in CHUNK parts

    def down() -> None:
        digest = hashlib.sha256()
        for chunk in store.chunks(rel):
            digest.update(chunk)
        assert digest.hexdigest() == rel.split("/")[1]

    down_peak = _traced_peak(down)
    print(f"\nupload of {len(data) / MiB:.0f} MiB to S3 in {CHUNK / MiB:.0f} MiB parts: peak +{up_peak / MiB:.2f} MiB; "
          f"download: peak +{down_peak / MiB:.2f} MiB")
    assert up_peak < 2 * CHUNK, f"upload peak {up_peak} B >= 2 x {CHUNK} B"
    assert down_peak < 2 * CHUNK, f"download peak {down_peak} B >= 2 x {CHUNK} B"


def test_a_directory_download_streams(client, keys, asset, settings) -> None:
    """The raw download of the directory store goes out in chunks too (a streamed response, no
    whole-file read), with its length and the same bytes."""
    data = synthetic_wav(0.0, 4, duration_s=2.0)
    rec = upload(client, keys["write"], asset["id"], data).json()
    with client.stream("GET", f"/api/v1/records/{rec['id']}/raw", headers=h(keys["read"])) as r:
        assert r.status_code == 200 and r.headers["content-length"] == str(len(data))
        assert b"".join(r.iter_bytes()) == data


def test_a_missing_bucket_is_a_503_saying_which_store(tmp_path, s3_server) -> None:
    store = open_blob_store(Settings(data_dir=tmp_path, blob_url="s3://no-such-bucket/raw"))
    staged = store.stage_bytes(b"x" * 100, MiB)
    with pytest.raises(BlobStoreUnavailable, match=r"'s3://no-such-bucket/raw' failed to store a blob") as err:
        store.commit(staged)
    assert err.value.status == 503 and not staged.path.exists()
