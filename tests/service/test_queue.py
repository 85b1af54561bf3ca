"""Queued mode on real servers started by the tests: 2 API processes and 2 Dramatiq
workers over a Redis and a PostgreSQL of their own (see ``queue_cluster``); the faults a job
queue must survive (a worker killed mid-job, a flushed queue, PostgreSQL stopped, a poison record), the
curve-build race, and a smoke test over the machine's RabbitMQ."""

from __future__ import annotations

import os
import shutil
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timezone
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select

from db.migrate import upgrade
from db.models import Analysis, Asset, Record, TwinCurveRow
from db.session import make_engine, session_factory
from service.ingest.blobs import ANALYSES, S3BlobStore, open_blob_store
from service.jobs.housekeeping import housekeep
from service.access.keys import create_key
from service.jobs.queue import ANALYSE, Queue
from service.settings import Settings
from tests.service.conftest import PG_ADMIN_URL
from tests.service.helpers import PRESET, synthetic_wav, variant
from tests.service.s3 import s3_wanted
from tests.service.queue_cluster import Cluster, OwnPostgres, RedisServer, shared_postgres_database, wait_for

pytestmark = pytest.mark.skipif(shutil.which("redis-server") is None, reason="redis-server is not installed")

#: Short records: the queue is under test, not the analysis.
DURATION_S = 2.0
#: The broker's heartbeat in the tests: a killed worker's job moves on within seconds.
HEARTBEAT_S = 10


def _record(seed: int) -> bytes:
    return variant(synthetic_wav(0.0, 7, duration_s=DURATION_S), seed)


class Installation:
    def __init__(self, folder: Path, db_url: str, queue_url: str, namespace: str, curve_cache: Path,
                 blob_url: str | None = None) -> None:
        self.folder = folder
        self.db_url = db_url
        self.settings = Settings(data_dir=folder / "data", cache_dir=curve_cache, database_url=db_url,
                                 queue_url=queue_url, queue_namespace=namespace, blob_url=blob_url)
        upgrade(db_url)
        self.engine = make_engine(db_url)
        self.sessions = session_factory(self.engine)
        with self.sessions() as s:
            self.key = create_key(s, f"writer-{uuid.uuid4().hex[:6]}", "admin")
        env = {k: v for k, v in os.environ.items() if not k.startswith("GEARWATCH_")}
        env.update({"GEARWATCH_DATA_DIR": str(folder / "data"), "GEARWATCH_CACHE_DIR": str(curve_cache),
                    "GEARWATCH_DATABASE_URL": db_url, "GEARWATCH_QUEUE_URL": queue_url,
                    "GEARWATCH_QUEUE_NAMESPACE": namespace, "GEARWATCH_QUEUE_HEARTBEAT_S": str(HEARTBEAT_S),
                    "GEARWATCH_JOB_BACKOFF_S": "0.2", "GEARWATCH_ANALYSIS_WORKERS": "0",
                    "GEARWATCH_MAX_UPLOADS_PER_KEY": "64", "GEARWATCH_HOUSEKEEPING_GRACE_S": "3600"})
        if blob_url is not None:
            env["GEARWATCH_BLOB_URL"] = blob_url
        self.cluster = Cluster(folder, env)

    def headers(self) -> dict[str, str]:
        return {"X-API-Key": self.key}

    def asset(self, name: str, **body) -> int:
        r = httpx.post(self.cluster.api_urls[0] + "/api/v1/assets", json={"name": name, "preset": PRESET, **body},
                       headers=self.headers(), timeout=60)
        assert r.status_code == 201, r.text
        return r.json()["id"]

    def upload(self, base: str, asset_id: int, data: bytes, wait_s: float = 0, name: str = "r.wav",
               **form) -> httpx.Response:
        return httpx.post(f"{base}/api/v1/assets/{asset_id}/records", params={"wait": wait_s} if wait_s else None,
                          files={"file": (name, data)}, data={k: str(v) for k, v in form.items()},
                          headers=self.headers(), timeout=120)

    def twin_status(self, asset_id: int) -> str:
        r = httpx.get(f"{self.cluster.api_urls[0]}/api/v1/assets/{asset_id}", headers=self.headers(), timeout=60)
        return r.json()["twin"]["status"]

    def statuses(self, ids: list[int]) -> dict[str, int]:
        with self.sessions() as s:
            return dict(s.execute(select(Record.status, func.count()).where(Record.id.in_(ids))
                                  .group_by(Record.status)).all())

    def wait_done(self, ids: list[int], timeout_s: float) -> dict[str, int]:
        wait_for(lambda: self.statuses(ids).get("queued", 0) == 0, timeout_s, f"{len(ids)} analyses", 0.5)
        return self.statuses(ids)

    def analyses_per_record(self, ids: list[int]) -> set[int]:
        with self.sessions() as s:
            counts = dict(s.execute(select(Analysis.record_id, func.count()).where(Analysis.record_id.in_(ids))
                                    .group_by(Analysis.record_id)).all())
        return {counts.get(i, 0) for i in ids}

    def close(self) -> None:
        self.cluster.stop()
        self.engine.dispose()


def _upload_many(inst: Installation, asset_id: int, seeds: list[int], clients: int = 8) -> list[httpx.Response]:
    urls = inst.cluster.api_urls
    payloads = [(urls[i % len(urls)], _record(seed)) for i, seed in enumerate(seeds)]
    with ThreadPoolExecutor(clients) as pool:
        return list(pool.map(lambda p: inst.upload(p[0], asset_id, p[1]), payloads))


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory):
    server = RedisServer.start(tmp_path_factory.mktemp("redis"))
    yield server
    server.stop()


@pytest.fixture(scope="module")
def postgres(tmp_path_factory):
    """(url, own cluster or None): a cluster of the test's own where initdb runs, else a database of
    the run's on the machine's PostgreSQL (then the outage test skips: that server is shared)."""
    own = OwnPostgres.start(tmp_path_factory.mktemp("pg") / "cluster")
    if isinstance(own, OwnPostgres):
        yield own.url, own
        own.remove()
        return
    shared = shared_postgres_database(PG_ADMIN_URL)
    if shared is None:
        pytest.skip(f"no PostgreSQL: an own cluster cannot run ({own}) and none answers at {PG_ADMIN_URL}")
    url, admin = shared
    yield url, None
    import sqlalchemy as sa

    with admin.connect() as c:
        c.execute(sa.text(f'DROP DATABASE IF EXISTS "{url.rsplit("/", 1)[1]}" WITH (FORCE)'))


def _warm_curve(cache: Path) -> None:
    """The preset's analysis curve into the session's cache before any worker starts: a build takes
    minutes on a loaded machine, and the tests time the queue, not the twin (the curve race builds
    a curve of its own)."""
    from service.curves.keys import asset_context
    from service.analysis.pipeline import analysis_curve
    from service.fleet.assets import DEFAULT_WEAR_LIMIT_UM

    analysis_curve(asset_context(Asset(name=PRESET, preset=PRESET, wear_limit_um=DEFAULT_WEAR_LIMIT_UM)), cache)


@pytest.fixture(scope="module")
def inst(request, tmp_path_factory, redis_server, postgres, curve_cache):
    _warm_curve(curve_cache)
    installation = Installation(tmp_path_factory.mktemp("queued"), postgres[0], redis_server.url,
                                f"gwtest-{uuid.uuid4().hex[:8]}", curve_cache, _blob_url(request))
    try:
        installation.cluster.start_api()
        installation.cluster.start_api()
        installation.cluster.start_worker(0)
        installation.cluster.start_worker(1)
        yield installation
    finally:
        installation.close()


@pytest.fixture(scope="module")
def asset_id(inst) -> int:
    return inst.asset("gb2-queued")


def _uploads_flow(inst: Installation, asset_id: int, n: int, first_seed: int, timeout_s: float) -> None:
    before = _blob_files(inst)
    answers = _upload_many(inst, asset_id, list(range(first_seed, first_seed + n)))
    assert [r.status_code for r in answers] == [202] * n, [r.text for r in answers if r.status_code != 202][:2]
    bodies = [r.json() for r in answers]
    assert all(b["status"] == "queued" and b["analysis"] is None for b in bodies)
    assert all(r.headers["Location"] == f"/api/v1/records/{b['id']}" for r, b in zip(answers, bodies))
    ids = [b["id"] for b in bodies]
    assert len(set(ids)) == n
    assert inst.wait_done(ids, timeout_s) == {"analysed": n}
    assert inst.analyses_per_record(ids) == {1}
    got = httpx.get(inst.cluster.api_urls[1] + answers[0].headers["Location"], headers=inst.headers(), timeout=30)
    assert got.json()["status"] == "analysed" and got.json()["analysis"]["wear"]["depth_um"] is not None
    # housekeeping (grace 0) removes nothing a record references, and leaves nothing unreferenced
    housekeep(open_blob_store(inst.settings), inst.sessions, 0.0)
    with inst.sessions() as s:
        referenced = set(s.scalars(select(Record.blob)))
        # and each analysis's document beside the raw files
        docs = {f"analyses/{d[:2]}/{d}" for d in s.scalars(select(Analysis.doc)) if d is not None}
    assert _blob_files(inst) == referenced | docs and len(referenced - before) == n and len(docs) >= n


def _blob_url(request) -> str | None:
    """A fresh prefix on the local S3 server under ``GEARWATCH_TEST_BLOB_STORE=s3`` (tests/service/s3.py)."""
    return request.getfixturevalue("s3_server").url() if s3_wanted() else None


def _blob_files(inst: Installation) -> set[str]:
    store = open_blob_store(inst.settings)
    if isinstance(store, S3BlobStore):
        return ({store.relpath(b.digest) for b in store.blobs()}
                | {store.relpath(b.digest, ANALYSES) for b in store.blobs(ANALYSES)})
    root = inst.settings.data_dir / "blobs"
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and "staging" not in p.parts}


def test_uploads_from_8_clients_are_analysed_once_each(inst, asset_id):
    _uploads_flow(inst, asset_id, 24, 1000, 240)


@pytest.mark.slow
def test_200_uploads_from_8_clients(inst, asset_id):
    _uploads_flow(inst, asset_id, 200, 5000, 1200)


def test_rejections_store_nothing_and_wait_answers_201(inst, asset_id):
    with inst.sessions() as s:
        before = s.scalar(select(func.count(Record.id)))
    base = inst.cluster.api_urls[0]
    assert inst.upload(base, asset_id, b"\x00\x01 not a record " * 50, name="r.bin").status_code == 415
    assert inst.upload(base, asset_id, _record(1), operating_hours="-5").status_code == 422
    assert inst.upload(base, asset_id, _record(2), fs="50").status_code == 422
    with inst.sessions() as s:
        assert s.scalar(select(func.count(Record.id))) == before
    waited = inst.upload(base, asset_id, _record(3), wait_s=60)
    assert waited.status_code == 201, waited.text
    assert waited.json()["status"] == "analysed" and waited.json()["analysis"] is not None
    again = inst.upload(inst.cluster.api_urls[1], asset_id, _record(3))
    assert again.status_code == 200 and again.json()["duplicate"] is True


@pytest.mark.skipif(s3_wanted(), reason="the poison is a folder where the directory store expects a file")
def test_poison_record_fails_after_3_attempts_and_others_flow(inst, asset_id):
    r = inst.upload(inst.cluster.api_urls[0], asset_id, _record(20), wait_s=60)
    assert r.status_code == 201
    with inst.sessions() as s:
        good = s.get(Record, r.json()["id"])
        # a record whose raw file the storage turned into a folder: its analysis crashes every time
        poison = Record(**{c: getattr(good, c) for c in ("asset_id", "recorded_at", "filename", "size_bytes", "fs_hz",
                                                          "samples", "channels", "read_options")},
                        content_hash="f" * 64, blob="poison/folder", status="queued",
                        queued_at=datetime.now(timezone.utc))
        s.add(poison)
        s.commit()
    (inst.settings.data_dir / "blobs" / "poison" / "folder").mkdir(parents=True)
    queue = Queue.of(inst.settings)
    queue.enqueue(ANALYSE, poison.id)
    queue.close()
    others = _upload_many(inst, asset_id, [21, 22, 23, 24])
    ids = [a.json()["id"] for a in others]
    assert inst.wait_done(ids + [poison.id], 180) == {"analysed": 4, "failed": 1}
    with inst.sessions() as s:
        row = s.get(Record, poison.id)
        assert (row.attempts, row.status) == (3, "failed")
        assert "3 attempts" in row.error and "IsADirectoryError" in row.error
    shown = httpx.get(f"{inst.cluster.api_urls[1]}/api/v1/records/{poison.id}", headers=inst.headers(), timeout=30).json()
    assert shown["status"] == "failed" and shown["error"] == row.error and shown["analysis"] is None
    with inst.sessions() as s:  # the poison is the test's: gone before the next tests count records
        s.delete(s.get(Record, poison.id))
        s.commit()
    shutil.rmtree(inst.settings.data_dir / "blobs" / "poison")


@pytest.mark.slow  # a failure drill of the cluster: tens of seconds; in make test-all
def test_worker_killed_mid_job_the_other_completes_it(inst, asset_id):
    answers = _upload_many(inst, asset_id, list(range(100, 112)))
    ids = [a.json()["id"] for a in answers]
    # both workers busy (a job each, one prefetched): kill -9 worker 0 mid-job
    wait_for(lambda: inst.statuses(ids).get("analysed", 0) >= 2, 120, "the first analyses")
    inst.cluster.kill_worker(0)
    try:
        assert inst.wait_done(ids, 180) == {"analysed": len(ids)}
        assert inst.analyses_per_record(ids) == {1}
    finally:
        inst.cluster.start_worker(0)


@pytest.mark.slow  # a failure drill of the cluster: tens of seconds; in make test-all
def test_flushed_queue_the_sweeper_finishes_all_50(inst, asset_id, redis_server):
    inst.cluster.stop_worker(0)
    inst.cluster.stop_worker(1)
    try:
        answers = _upload_many(inst, asset_id, list(range(200, 250)))
        assert {a.status_code for a in answers} == {202}
        ids = [a.json()["id"] for a in answers]
        assert redis_server.cli("FLUSHALL").strip() == "OK"  # the server is the test's own
    finally:
        inst.cluster.start_worker(0)
        inst.cluster.start_worker(1)
    time.sleep(2)
    assert inst.statuses(ids) == {"queued": 50}  # nothing on the queue any more
    inst.cluster.start_scheduler({"GEARWATCH_QUEUE_SWEEP_S": "5"})
    try:
        assert inst.wait_done(ids, 300) == {"analysed": 50}
        assert inst.analyses_per_record(ids) == {1}
    finally:
        inst.cluster.stop_scheduler()


@pytest.mark.slow  # a failure drill of the cluster: tens of seconds; in make test-all
def test_postgres_stopped_5_s_under_load(inst, asset_id, postgres):
    own = postgres[1]
    if own is None:
        pytest.skip("the machine's PostgreSQL is shared with others and must not be stopped; no own cluster here")
    answers: list[httpx.Response] = []
    stop = threading.Event()

    def client(k: int) -> None:
        seed = 10_000 + 100 * k
        while not stop.is_set():
            seed += 1
            try:
                answers.append(inst.upload(inst.cluster.api_urls[k % 2], asset_id, _record(seed)))
            except httpx.TransportError:
                pass  # a connection the server closed (its 503 from the key check says close)
            time.sleep(0.05)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    time.sleep(2)
    own.pg_ctl_stop()
    time.sleep(5)
    own.pg_ctl_start()
    time.sleep(3)
    stop.set()
    for t in threads:
        t.join(120)
    codes = {r.status_code for r in answers}
    assert codes <= {202, 503}, codes
    refused = [r for r in answers if r.status_code == 503]
    assert refused, "no upload met the outage"
    assert all(r.headers["content-type"].startswith("application/problem+json") for r in refused)
    accepted = [r.json()["id"] for r in answers if r.status_code == 202]
    assert inst.wait_done(accepted, 300) == {"analysed": len(accepted)}
    # none half-stored: every record of the asset (also one whose answer was lost to the outage)
    # ends analysed with its raw file
    with inst.sessions() as s:
        rows = s.execute(select(Record.id, Record.blob).where(Record.asset_id == asset_id)).all()
    assert inst.wait_done([i for i, _ in rows], 300) == {"analysed": len(rows)}
    assert {blob for _, blob in rows} <= _blob_files(inst)


@pytest.mark.slow
def test_two_workers_racing_for_a_new_curve_build_it_once(inst):
    # a torque range no other test uses: a new curve key (the curve spans the asset's range, so a
    # record's torque alone no longer makes one)
    aid = inst.asset("gb2-new-point", operating_range={"torque_nm": [350.0, 900.0]})
    before = inst.cluster.worker_metric(0, "gearwatch_curve_builds_total") + \
        inst.cluster.worker_metric(1, "gearwatch_curve_builds_total")
    with inst.sessions() as s:
        curves = s.scalar(select(func.count(TwinCurveRow.id)))
    data = [_record(300), _record(301)]
    with ThreadPoolExecutor(2) as pool:
        answers = list(pool.map(lambda d: inst.upload(inst.cluster.api_urls[0], aid, d, torque_nm=700), data))
    ids = [a.json()["id"] for a in answers]
    # the analyses do not wait for the curve: analysed without a depth while it builds
    assert inst.wait_done(ids, 600) == {"analysed": 2}
    deadline = time.monotonic() + 600
    while inst.twin_status(aid) != "ready":
        assert time.monotonic() < deadline, inst.twin_status(aid)
        time.sleep(0.5)
    after = inst.cluster.worker_metric(0, "gearwatch_curve_builds_total") + \
        inst.cluster.worker_metric(1, "gearwatch_curve_builds_total")
    assert after == before + 1
    with inst.sessions() as s:
        assert s.scalar(select(func.count(TwinCurveRow.id))) == curves + 1


def test_worker_metrics(inst):
    assert inst.cluster.worker_metric(0, "gearwatch_queue_depth") == 0
    seconds = inst.cluster.worker_metric(0, "gearwatch_job_seconds_count") + \
        inst.cluster.worker_metric(1, "gearwatch_job_seconds_count")
    assert seconds > 0


def test_reanalyze_failed_queues_them_again(inst, asset_id, cli):
    r = inst.upload(inst.cluster.api_urls[0], asset_id, _record(400), wait_s=60)
    rid = r.json()["id"]
    with inst.sessions() as s:
        row = s.get(Record, rid)
        s.delete(s.scalar(select(Analysis).where(Analysis.record_id == rid)))
        row.status, row.error, row.attempts = "failed", "a failure of the test's making", 3
        s.commit()
    env = {"GEARWATCH_DATABASE_URL": inst.db_url, "GEARWATCH_QUEUE_URL": inst.settings.queue_url,
           "GEARWATCH_QUEUE_NAMESPACE": inst.settings.queue_namespace,
           "GEARWATCH_DATA_DIR": str(inst.settings.data_dir)}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        code, out, err = cli("reanalyze", "--failed", "--json")
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    assert code == 0, err
    assert '"requeued": 1' in out
    assert inst.wait_done([rid], 120) == {"analysed": 1}
    with inst.sessions() as s:
        assert s.get(Record, rid).attempts == 0


# -- RabbitMQ -------------------------------------------------------------------------------------------
RABBIT_URL = os.environ.get("GEARWATCH_TEST_AMQP_URL", "amqp://guest:guest@127.0.0.1:5672/%2F")


@pytest.mark.slow  # a failure drill of the cluster: tens of seconds; in make test-all
def test_amqp_smoke(tmp_path, postgres, curve_cache):
    pika = pytest.importorskip("pika")
    try:
        pika.BlockingConnection(pika.URLParameters(RABBIT_URL)).close()
    except Exception as exc:
        pytest.skip(f"no RabbitMQ answers at {RABBIT_URL} ({exc})")
    namespace = f"gwtest-{uuid.uuid4().hex[:8]}"
    db_url, _ = postgres
    # a database of the test's own beside the module's, on the same server
    import sqlalchemy as sa

    admin = sa.create_engine(db_url, isolation_level="AUTOCOMMIT")
    name = f"gw_amqp_{uuid.uuid4().hex[:8]}"
    with admin.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    url = db_url.rsplit("/", 1)[0] + f"/{name}"
    inst = Installation(tmp_path, url, RABBIT_URL, namespace, curve_cache)
    try:
        base = inst.cluster.start_api()
        inst.cluster.start_worker(0)
        aid = inst.asset("gb2-amqp")
        answers = [inst.upload(base, aid, _record(seed)) for seed in (500, 501)]
        assert [a.status_code for a in answers] == [202, 202]
        ids = [a.json()["id"] for a in answers]
        assert inst.wait_done(ids, 180) == {"analysed": 2}
        assert inst.analyses_per_record(ids) == {1}
    finally:
        inst.close()
        conn = pika.BlockingConnection(pika.URLParameters(RABBIT_URL))
        channel = conn.channel()
        for queue in (f"{namespace}.jobs", f"{namespace}.jobs.DQ", f"{namespace}.jobs.XQ"):
            channel.queue_delete(queue)
        conn.close()
        with admin.connect() as c:
            c.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()
