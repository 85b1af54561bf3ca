"""The outbox: a report's webhook is written in the report's transaction and delivered by one
claimant per message, retried with backoff across restarts, each attempt carrying
``X-Gearwatch-Delivery: <id>`` and the same payload; across a receiver outage and a kill -9 of the
scheduler process every delivery arrives, none twice with different payloads."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from datetime import datetime, timedelta, timezone
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from sqlalchemy import func, select

from db.models import OutboxMessage, Report, ReportSchedule
from service.notify import outbox as outbox_module
from service.errors import ServiceError
from service.notify.channels import senders
from service.notify.outbox import DELIVERY_HEADER, Outbox, body_of, enqueue
from service.jobs.scheduler import ReportRunner


class Receiver:
    """A real local HTTP receiver: records every request (delivery id, body); answers 503 to the
    first ``fail_first`` requests and 204 after."""

    def __init__(self, port: int = 0, fail_first: int = 0, delay_s: float = 0.0) -> None:
        self.requests: list[tuple[str | None, bytes]] = []
        self.delivered: list[tuple[str | None, bytes]] = []
        self.fail_first = fail_first
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = self.rfile.read(int(self.headers["Content-Length"]))
                time.sleep(delay_s)
                with outer.lock:
                    outer.requests.append((self.headers.get(DELIVERY_HEADER), body))
                    fail = outer.fail_first > 0
                    outer.fail_first -= fail
                    if not fail:
                        outer.delivered.append((self.headers.get(DELIVERY_HEADER), body))
                self.send_response(503 if fail else 204)
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", port), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_port}/hook"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture(autouse=True)
def loopback_allowed(monkeypatch) -> None:
    """The receivers listen on loopback, which the outbound policy refuses by default (also for the
    scheduler processes started here, which inherit the environment)."""
    monkeypatch.setenv("GEARWATCH_OUTBOUND_ALLOW", "127.0.0.1/32")


def _pending(sessions) -> list[OutboxMessage]:
    with sessions() as s:
        return s.scalars(select(OutboxMessage).order_by(OutboxMessage.id)).all()


def _drain_until_done(box: Outbox, sessions, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while any(m.delivered_at is None and m.abandoned_at is None for m in _pending(sessions)):
        assert time.monotonic() < deadline, "the outbox did not drain"
        box.drain()
        time.sleep(0.02)


@pytest.mark.contract
def test_every_attempt_carries_the_delivery_id_and_the_same_payload(sessions, settings) -> None:
    receiver = Receiver(fail_first=3)
    try:
        with sessions() as s:
            ids = [enqueue(s, "webhook", receiver.url, {"n": n, "nested": {"x": [1.5, None]}}) for n in range(2)]
            s.commit()
            ids = [m.id for m in ids]
        box = Outbox(sessions, backoff_s=1.0, senders=senders(settings))
        t0 = datetime.now(timezone.utc)
        first = box.drain()
        t1 = datetime.now(timezone.utc)
        assert (first.delivered, first.failed) == (0, 2)
        assert box.drain() == first.__class__(0, 0, 0)  # not due again before its backoff
        for m in _pending(sessions):  # the first backoff, from the failed attempt on
            assert m.attempts == 1 and "503" in m.last_error and m.claimed_until is None
            assert t0 + timedelta(seconds=1) <= m.next_attempt_at <= t1 + timedelta(seconds=1)
        assert box.backoff(3) == timedelta(seconds=4) and box.backoff(30) == timedelta(seconds=outbox_module.MAX_BACKOFF_S)
        time.sleep(1.0)
        box.backoff_s = 0.02
        _drain_until_done(box, sessions)
    finally:
        receiver.close()
    by_id = defaultdict(set)
    for delivery, body in receiver.requests:
        by_id[delivery].add(body)
    assert set(by_id) == {str(i) for i in ids}
    assert all(len(bodies) == 1 for bodies in by_id.values())  # the same bytes on every attempt
    assert sorted(json.loads(b)["n"] for _, b in receiver.delivered) == [0, 1]
    rows = _pending(sessions)
    assert all(m.delivered_at is not None and m.last_error is None for m in rows)
    assert sum(m.attempts for m in rows) == len(receiver.requests) == 5


@pytest.mark.contract
def test_one_claimant_per_message(sessions, settings) -> None:
    receiver = Receiver(delay_s=0.02)
    try:
        with sessions() as s:
            for n in range(30):
                enqueue(s, "webhook", receiver.url, {"n": n})
            s.commit()
        boxes = [Outbox(sessions, senders=senders(settings)) for _ in range(4)]
        threads = [threading.Thread(target=b.drain) for b in boxes]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        receiver.close()
    ids = [d for d, _ in receiver.delivered]
    assert len(ids) == 30 and len(set(ids)) == 30
    assert all(m.attempts == 1 and m.delivered_at is not None for m in _pending(sessions))


def test_a_message_is_given_up_after_its_attempts(sessions, settings, monkeypatch) -> None:
    monkeypatch.setattr(outbox_module, "MAX_ATTEMPTS", 3)
    with sessions() as s:
        enqueue(s, "webhook", "http://127.0.0.1:9/nothing", {"x": 1})
        s.commit()
    box = Outbox(sessions, backoff_s=0.01, senders=senders(settings))
    for _ in range(3):
        time.sleep(0.05)
        box.drain()
    (m,) = _pending(sessions)
    assert m.attempts == 3 and m.abandoned_at is not None and m.delivered_at is None
    assert "unreachable" in m.last_error
    assert box.drain().abandoned == 0 and _pending(sessions)[0].attempts == 3
    with sessions() as s, pytest.raises(ServiceError, match="'pigeon' is unknown"):
        enqueue(s, "pigeon", "coop", {})


def test_body_is_canonical_json() -> None:
    assert body_of({"b": 1, "a": [2.5, None]}) == b'{"a":[2.5,null],"b":1}'


def test_a_reports_webhook_is_written_in_its_transaction(sessions) -> None:
    anchor = datetime.now(timezone.utc) - timedelta(minutes=3, seconds=10)
    with sessions() as s:
        s.add(ReportSchedule(name="fleet", interval_s=60, anchor=anchor, format="html", webhook_url="http://127.0.0.1:9/h"))
        s.commit()
    now = datetime.now(timezone.utc)
    runners = [ReportRunner(sessions) for _ in range(2)]
    threads = [threading.Thread(target=r.run_due, args=(now,)) for r in runners]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with sessions() as s:  # the racing runner's lost reports took their webhooks with them
        reports = s.scalars(select(Report.id).order_by(Report.id)).all()
        payloads = s.scalars(select(OutboxMessage.payload).order_by(OutboxMessage.id)).all()
    assert len(reports) == 3
    assert sorted(p["report_id"] for p in payloads) == reports
    assert all(p["schedule"] == "fleet" and p["kind"] == "fleet" for p in payloads)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scheduler(settings) -> subprocess.Popen:
    env = {**os.environ, "GEARWATCH_DATABASE_URL": settings.database, "GEARWATCH_DATA_DIR": str(settings.data_dir),
           "GEARWATCH_SCHEDULER_TICK_S": "0.3", "GEARWATCH_OUTBOX_TICK_S": "0.2", "GEARWATCH_OUTBOX_BACKOFF_S": "0.3",
           "GEARWATCH_REPORT_CATCHUP_MAX": "5"}  # the five periods below, none skipped
    exe = Path(sys.executable).with_name("gearwatch")
    return subprocess.Popen([str(exe), "scheduler"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait(what, timeout_s: float, message: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        assert time.monotonic() < deadline, message
        time.sleep(0.1)


@pytest.mark.contract
@pytest.mark.slow
def test_webhooks_survive_a_receiver_outage_and_a_scheduler_kill(settings, sessions) -> None:
    port = _free_port()
    url = f"http://127.0.0.1:{port}/hook"  # nothing listens there yet: the receiver is down
    with sessions() as s:
        # five hourly periods due at once, and the sixth 50 min away: however slow the machine, the
        # test sees exactly five reports
        s.add(ReportSchedule(name="hourly", interval_s=3600, format="html", webhook_url=url,
                             anchor=datetime.now(timezone.utc) - timedelta(hours=5, minutes=10)))
        s.commit()
    procs = [_scheduler(settings)]
    receiver = None
    try:
        def retried_in_the_outage() -> bool:
            rows = _pending(sessions)
            return len(rows) == 5 and all(m.attempts >= 2 for m in rows)

        _wait(retried_in_the_outage, 90, "the scheduler did not make 5 reports and retry their webhooks")
        os.killpg(procs[0].pid, signal.SIGKILL)  # during its backoff
        procs[0].wait(timeout=30)
        assert all(m.delivered_at is None for m in _pending(sessions))
        receiver = Receiver(port=port, fail_first=2)  # back, and flaky at first
        procs = [_scheduler(settings), _scheduler(settings)]  # restarted, with a second drainer beside it
        _wait(lambda: all(m.delivered_at is not None for m in _pending(sessions)), 90, "not every webhook arrived")
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)
        if receiver is not None:
            receiver.close()
    rows = _pending(sessions)
    with sessions() as s:
        reports = s.scalars(select(Report.id).order_by(Report.id)).all()
        assert s.scalar(select(func.count(Report.id))) == 5
    assert len(rows) == 5
    bodies = defaultdict(set)
    for delivery, body in receiver.requests:
        bodies[delivery].add(body)
    assert set(bodies) == {str(m.id) for m in rows}  # every delivery id arrived
    assert all(len(b) == 1 for b in bodies.values())  # never twice with different payloads
    assert sorted(json.loads(b)["report_id"] for _, b in receiver.delivered) == reports
    assert len(receiver.delivered) == 5  # and, with no crash after the restart, each once
