"""Notifications of alarm events, end to end against real servers started by the tests: an SMTP
server (aiosmtpd, with a login), the machine's Mosquitto on 127.0.0.1:1883 (a topic prefix of
this run's own), a Mosquitto of the test's own for the broker restart, and an HTTP receiver that
checks each webhook's HMAC. A wear run that raises alert then danger reaches every channel once
per event with the right content; a receiver down and an SMTP server refusing for a while
(``outage_s``: 30 s in the slow run), the broker restarted, and the scheduler killed between
writing and sending, and in the middle of a delivery: after recovery every event is delivered, and
no receiver sees one delivery id with two payloads."""

from __future__ import annotations

import email
import email.policy
import hashlib
import hmac
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import defaultdict
from datetime import datetime, timedelta, timezone
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from pydantic import SecretStr
from sqlalchemy import select

from db.models import Alarm, AlarmEvent, Asset, OutboxMessage
from service.alarms import store as alarm_store
from service.notify import subscriptions as notifications
from service.notify.channels import MQTT_DELIVERY_PROPERTY, senders
from service.notify.outbound import OutboundPolicy
from service.notify.outbox import DELIVERY_HEADER, SIGNATURE_HEADER, Outbox
from tests.service.helpers import PRESET, h, synthetic_wav, upload

# the test's SMTP server takes a login without TLS: on loopback, nothing to protect
pytestmark = pytest.mark.filterwarnings("ignore:Requiring AUTH while not requiring TLS")

SECRET = "s3cret-of-the-receiver-0123456789"
SMTP_LOGIN = ("gearwatch", "pw-of-the-mail-relay")
PUBLIC_URL = "https://gearwatch.example.org"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(what, timeout_s: float, message) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        assert time.monotonic() < deadline, message() if callable(message) else message
        time.sleep(0.05)


# -- the receivers ----------------------------------------------------------------------------------
class HookReceiver:
    """An HTTP receiver that checks ``X-Gearwatch-Signature`` against the body; it can be started
    and stopped on one port (down: nothing listens) and answers ``hold_s`` late to the first
    request when asked (a delivery in flight when its sender dies)."""

    def __init__(self, port: int) -> None:
        self.port, self.url = port, f"http://127.0.0.1:{port}/alarms"
        self.seen: list[tuple[str, bytes, bool]] = []  # (delivery id, body, signature right)
        self.hold_s = 0.0
        self.server: ThreadingHTTPServer | None = None
        self.lock = threading.Lock()

    def start(self) -> None:
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = self.rfile.read(int(self.headers["Content-Length"]))
                want = "sha256=" + hmac.new(SECRET.encode(), body, hashlib.sha256).hexdigest()
                ok = hmac.compare_digest(want, self.headers.get(SIGNATURE_HEADER, ""))
                with outer.lock:
                    outer.seen.append((self.headers[DELIVERY_HEADER], body, ok))
                    hold, outer.hold_s = outer.hold_s, 0.0
                time.sleep(hold)
                self.send_response(204 if ok else 401)
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def stop(self) -> None:
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()
            self.server = None


class MailReceiver:
    """aiosmtpd with a login (no TLS needed on loopback); refuses every message with 451 while
    ``refusing``."""

    def __init__(self) -> None:
        from aiosmtpd.controller import Controller
        from aiosmtpd.smtp import AuthResult

        self.port = _free_port()
        self.messages: list[email.message.EmailMessage] = []
        self.refused = 0
        self.refusing = False
        outer = self

        class Handler:
            async def handle_DATA(self, server, session, envelope):  # noqa: N802 - aiosmtpd's name
                if outer.refusing:
                    outer.refused += 1
                    return "451 4.3.0 relay busy, try again later"
                outer.messages.append(email.message_from_bytes(envelope.content, policy=email.policy.default))
                return "250 OK"

        def login(server, session, envelope, mechanism, auth_data):
            return AuthResult(success=(auth_data.login.decode(), auth_data.password.decode()) == SMTP_LOGIN)

        self.controller = Controller(Handler(), hostname="127.0.0.1", port=self.port, authenticator=login,
                                     auth_required=True, auth_require_tls=False)
        self.controller.start()
        self.url = f"smtp://{SMTP_LOGIN[0]}:{SMTP_LOGIN[1]}@127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.controller.stop()


class MqttWatcher:
    """An MQTT v5 subscriber to ``<prefix>/#`` that comes back after a broker restart."""

    def __init__(self, host: str, port: int, prefix: str) -> None:
        import paho.mqtt.client as mqtt

        self.seen: list[tuple[str, str | None, bytes, bool]] = []  # (topic, delivery id, payload, retained)
        self.subscribed = threading.Event()
        self.client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"watch-{uuid.uuid4().hex[:8]}",
                                  protocol=mqtt.MQTTv5)
        self.client.reconnect_delay_set(0.1, 0.5)

        def on_connect(c, _u, _f, reason, _p):
            if not reason.is_failure:
                c.subscribe(f"{prefix}/#", qos=1)

        def on_subscribe(*_args):
            self.subscribed.set()

        def on_disconnect(*_args):
            self.subscribed.clear()

        def on_message(_c, _u, msg):
            props = dict(getattr(msg.properties, "UserProperty", []) or [])
            self.seen.append((msg.topic, props.get(MQTT_DELIVERY_PROPERTY), msg.payload, bool(msg.retain)))

        self.client.on_connect, self.client.on_subscribe = on_connect, on_subscribe
        self.client.on_disconnect, self.client.on_message = on_disconnect, on_message
        self.client.connect(host, port)
        self.client.loop_start()
        assert self.subscribed.wait(10), "the test's MQTT subscriber did not get its subscription"

    def stop(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def _retained(host: str, port: int, topic: str) -> bytes | None:
    """The retained message of a topic, as a new subscriber gets it."""
    w = MqttWatcher(host, port, topic.rsplit("/", 1)[0])
    try:
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            found = [p for t, _, p, r in w.seen if t == topic and r]
            if found:
                return found[-1]
            time.sleep(0.05)
        return None
    finally:
        w.stop()


def _one_payload_per_delivery(pairs) -> dict[str, bytes]:
    """delivery id -> payload, asserting no id came with two different payloads."""
    by_id: dict[str, set[bytes]] = defaultdict(set)
    for delivery, payload in pairs:
        by_id[delivery].add(payload)
    doubled = {d: p for d, p in by_id.items() if len(p) > 1}
    assert not doubled, f"delivery ids with two payloads: {doubled}"
    return {d: next(iter(p)) for d, p in by_id.items()}


def _mail_payload(m) -> bytes:
    return m.as_bytes()


# -- fixtures ---------------------------------------------------------------------------------------
@pytest.fixture
def prefix() -> str:
    return f"gwtest-{uuid.uuid4().hex[:10]}"


@pytest.fixture(autouse=True)
def loopback_allowed(monkeypatch) -> None:
    """The webhook receiver listens on loopback, which the outbound policy refuses by default (also
    for the scheduler processes started here, which inherit the environment)."""
    monkeypatch.setenv("GEARWATCH_OUTBOUND_ALLOW", "127.0.0.1/32")


def _subscribe(client, key, **body) -> dict:
    r = client.post("/api/v1/subscriptions", json=body, headers=h(key))
    assert r.status_code == 201, r.text
    return r.json()


# -- the API --------------------------------------------------------------------------------------
@pytest.mark.contract
def test_subscriptions_api_and_bad_input(client, keys) -> None:
    adm = h(keys["admin"])
    sub = _subscribe(client, keys["admin"], path="site-a/", min_level="danger", kinds=["raised", "escalated"],
                     channel="webhook", target="https://ops.example.com/hook", secret=SECRET)
    assert set(sub) >= {"id", "path", "min_level", "kinds", "channel", "target", "has_secret"}
    assert (sub["path"], sub["has_secret"]) == ("site-a", True) and "secret" not in sub  # write-only
    listed = client.get("/api/v1/subscriptions", headers=adm).json()
    assert listed["count"] == 1 and SECRET not in json.dumps(listed)
    assert client.get(f"/api/v1/subscriptions/{sub['id']}", headers=adm).json()["target"] == sub["target"]
    assert client.get(f"/api/v1/subscriptions/{sub['id']}/deliveries", headers=adm).json() == {"data": [], "count": 0}
    for bad, needle in (({"channel": "pigeon", "target": "coop"}, "channel='pigeon'"),
                        ({"channel": "webhook", "target": "not a url"}, "is not an http"),
                        ({"channel": "webhook", "target": "ftp://x.example/h"}, "is not an http"),
                        ({"channel": "webhook", "target": "http://:80/h"}, "is not an http"),
                        ({"channel": "email", "target": "ops at example.com"}, "not an e-mail address"),
                        ({"channel": "email", "target": "ops@"}, "not an e-mail address"),
                        ({"channel": "mqtt", "target": "plant/#"}, "no wildcards"),
                        ({"channel": "mqtt", "target": "plant/+/x"}, "no wildcards"),
                        ({"channel": "mqtt", "target": "a//b"}, "not an MQTT topic prefix"),
                        ({"channel": "mqtt", "target": "g", "min_level": "warning"}, "min_level='warning'"),
                        ({"channel": "mqtt", "target": "g", "kinds": ["exploded"]}, "kinds="),
                        ({"channel": "mqtt", "target": "g", "path": "a//b"}, "path="),
                        ({"channel": "email", "target": "ops@example.com", "secret": "x" * 20}, "webhooks only")):
        r = client.post("/api/v1/subscriptions", json=bad, headers=adm)
        assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), (bad, r.text)
        assert needle in r.json()["detail"], (bad, r.json())
    assert client.post("/api/v1/subscriptions", json={"channel": "mqtt", "target": "g"},
                       headers=h(keys["write"])).status_code == 403
    assert client.get("/api/v1/subscriptions", headers=h(keys["read"])).status_code == 403
    assert client.delete(f"/api/v1/subscriptions/{sub['id']}", headers=adm).status_code == 204
    assert client.get(f"/api/v1/subscriptions/{sub['id']}", headers=adm).status_code == 404
    assert client.get("/api/v1/subscriptions", headers=adm).json()["count"] == 0


# -- a wear run, every channel ----------------------------------------------------------------------
T0 = datetime(2026, 3, 2, 6, tzinfo=timezone.utc)
RULE = {"name": "wear", "path": "site-a/", "metric": "wear_depth_um", "comparison": ">", "alert": 6.0, "danger": 15.0,
        "deadband": 0.5}


@pytest.mark.slow  # a twin curve and three analyses: minutes on a loaded machine
def test_a_wear_run_reaches_webhook_email_and_mqtt_once_per_event(client, keys, settings, sessions, mqtt_broker,
                                                                  prefix) -> None:
    host, port = mqtt_broker
    hook, mail = HookReceiver(_free_port()), MailReceiver()
    hook.start()
    watcher = MqttWatcher(host, port, prefix)
    try:
        adm = keys["admin"]
        subs = {"webhook": _subscribe(client, adm, path="site-a", channel="webhook", target=hook.url, secret=SECRET),
                "email": _subscribe(client, adm, path="site-a/", channel="email", target="ops@example.com"),
                "mqtt": _subscribe(client, adm, path="site-a", channel="mqtt", target=prefix),
                "danger-only": _subscribe(client, adm, path="", min_level="danger", kinds=["escalated"],
                                          channel="email", target="boss@example.com"),
                "elsewhere": _subscribe(client, adm, path="site-b", channel="email", target="nobody@example.com")}
        a = client.post("/api/v1/assets", json={"name": "gb", "preset": PRESET, "path": "site-a/line-1/gb"},
                        headers=h(keys["write"])).json()
        assert client.post("/api/v1/alarm-rules", json=RULE, headers=h(adm)).status_code == 201
        # the last record past the rule's danger (15 um) and short of the 20 um wear limit, so that the
        # implicit wear_limit rule stays quiet: this test follows one rule's events to every channel
        for i, depth in enumerate((0.0, 10.0, 17.0)):
            form = {"recorded_at": (T0 + timedelta(hours=60 * i)).isoformat(), "operating_hours": 60 * i}
            if i == 0:
                form["baseline_depth_um"] = 0
            r = upload(client, keys["write"], a["id"], synthetic_wav(depth, 300 + i, duration_s=2.0), f"r{i}.wav", **form)
            assert r.status_code == 201, r.text
        events = client.get("/api/v1/events", params={"asset_id": a["id"]}, headers=h(keys["read"])).json()["data"]
        assert [(e["kind"], e["level"]) for e in events] == [("raised", "alert"), ("escalated", "danger")], events
        # written with the events, not sent yet: the uploads waited for no channel
        with sessions() as s:
            assert s.scalars(select(OutboxMessage.event_id).where(OutboxMessage.delivered_at.is_(None))).all()

        box = Outbox(sessions, backoff_s=0.1, senders=senders(settings.model_copy(update={
            "smtp_url": SecretStr(mail.url), "mqtt_url": SecretStr(f"mqtt://{host}:{port}"), "public_url": PUBLIC_URL})))
        box.drain()
        with sessions() as s:
            pending = s.scalars(select(OutboxMessage).where(OutboxMessage.delivered_at.is_(None),
                                                            OutboxMessage.abandoned_at.is_(None))).all()
            assert not pending, [(m.channel, m.last_error) for m in pending]
        _wait(lambda: len([t for t, *_ in watcher.seen if t.endswith("/events")]) == 2, 10, lambda: watcher.seen)
    finally:
        hook.stop()
        mail.stop()
        watcher.stop()

    ids = [e["id"] for e in events]
    # webhook: each event once, signed, the event with its alarm and asset
    assert all(ok for _, _, ok in hook.seen) and len(hook.seen) == 2
    bodies = [json.loads(b) for b in _one_payload_per_delivery((d, b) for d, b, _ in hook.seen).values()]
    assert sorted(b["event"]["id"] for b in bodies) == ids
    for b in bodies:
        assert b["asset"] == {"id": a["id"], "name": "gb", "path": "site-a/line-1/gb"}
        assert (b["alarm"]["rule"], b["alarm"]["asset_id"], b["subscription_id"]) == ("wear", a["id"],
                                                                                       subs["webhook"]["id"])
        lo, hi = b["interval"]
        assert lo <= b["event"]["value"] <= hi
    # e-mail: the subscriber each event once, the danger-only subscriber the escalation, site-b nothing
    to = defaultdict(list)
    for m in mail.messages:
        to[m["To"]].append(m)
    assert sorted(to) == ["boss@example.com", "ops@example.com"] and len(to["ops@example.com"]) == 2
    assert [m["Subject"] for m in to["boss@example.com"]] == ["[gearwatch] DANGER escalated: site-a/line-1/gb/gb wear"]
    for m, e in zip(sorted(to["ops@example.com"], key=lambda m: int(m[DELIVERY_HEADER])), events):
        plain = m.get_body(("plain",)).get_content()
        page = m.get_body(("html",)).get_content()
        assert f"{e['level'].upper()} {e['kind']}" in m["Subject"]
        link = f"{PUBLIC_URL}/assets/{a['id']}"
        assert link in plain and f'href="{link}"' in page
        assert f"{e['value']:.4g}" in plain and f"{e['value']:.4g}" in page and "95 % interval" in plain
        assert "site-a/line-1/gb/gb" in plain and m["Message-ID"] == f"<delivery-{m[DELIVERY_HEADER]}@gearwatch>"
    # MQTT: each event once on the asset's events topic, QoS 1; the state retained
    base = f"{prefix}/site-a/line-1/gb/{a['id']}"
    ev = [(d, p) for t, d, p, _ in watcher.seen if t == f"{base}/events"]
    assert sorted(json.loads(p)["event"]["id"] for p in _one_payload_per_delivery(ev).values()) == ids
    state = json.loads(_retained(host, port, f"{base}/state"))
    assert (state["asset_id"], state["alarm_level"], state["event_id"]) == (a["id"], "danger", ids[-1])
    assert state["state"] == r.json()["analysis"]["wear"]["state"] and len(state["alarms"]) == 1
    log = client.get(f"/api/v1/subscriptions/{subs['mqtt']['id']}/deliveries", headers=h(adm)).json()
    assert log["count"] == 4  # two events, two states (the first superseded before it went out)
    assert sorted(d["status"] for d in log["data"]) == ["abandoned", "delivered", "delivered", "delivered"]
    assert {d["target"] for d in log["data"]} == {f"{base}/events", f"{base}/state"}
    hooks = client.get(f"/api/v1/subscriptions/{subs['webhook']['id']}/deliveries", headers=h(adm)).json()
    assert [(d["event_id"], d["status"], d["attempts"]) for d in hooks["data"]] == [(i, "delivered", 1)
                                                                                      for i in reversed(ids)]


# -- faults -----------------------------------------------------------------------------------------
def _alarm(sessions, path: str = "plant/line") -> tuple[int, int]:
    """An asset at ``path`` with an active danger alarm (its events come from acknowledging and
    shelving it, through ``service.alarms.store`` as the API does)."""
    with sessions() as s:
        asset = Asset(name=f"gb-{uuid.uuid4().hex[:6]}", preset=PRESET, thresholds_um=[5.0, 10.0, 15.0],
                      wear_limit_um=20.0, path=path)
        s.add(asset)
        s.flush()
        alarm = Alarm(asset_id=asset.id, rule="wear", rule_path="", metric="wear_depth_um", level="danger",
                      state="active", value=17.0, raised_at=datetime.now(timezone.utc))
        s.add(alarm)
        s.commit()
        return asset.id, alarm.id


def _shelve(sessions, alarm_id: int, n: int) -> None:
    for _ in range(n):
        with sessions() as s:
            t0 = time.monotonic()
            alarm_store.shelve(s, alarm_id, "operator", datetime.now(timezone.utc) + timedelta(days=1), "night shift")
            # the event's transaction never waits for a channel, working or not
            assert time.monotonic() - t0 < 5


def _event_ids(sessions) -> list[int]:
    with sessions() as s:
        return s.scalars(select(AlarmEvent.id).order_by(AlarmEvent.id)).all()


def _rows(sessions) -> list[OutboxMessage]:
    with sessions() as s:
        return s.scalars(select(OutboxMessage).order_by(OutboxMessage.id)).all()


def _scheduler(settings, **env) -> subprocess.Popen:
    full = {**os.environ, "GEARWATCH_DATABASE_URL": settings.database, "GEARWATCH_DATA_DIR": str(settings.data_dir),
            "GEARWATCH_SCHEDULER_TICK_S": "5", "GEARWATCH_OUTBOX_TICK_S": "0.2", "GEARWATCH_OUTBOX_BACKOFF_S": "0.3",
            "GEARWATCH_OUTBOX_CLAIM_LEASE_S": "2", "GEARWATCH_PUBLIC_URL": PUBLIC_URL, **env}
    exe = Path(sys.executable).with_name("gearwatch")
    return subprocess.Popen([str(exe), "scheduler"], env=full, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


@pytest.mark.parametrize("outage_s", [pytest.param(2.0, marks=pytest.mark.contract),
                                      pytest.param(30.0, marks=pytest.mark.slow)])
def test_receiver_down_smtp_refusing_and_the_scheduler_killed(settings, sessions, mqtt_broker, prefix,
                                                              outage_s) -> None:
    host, port = mqtt_broker
    hook, mail = HookReceiver(_free_port()), MailReceiver()  # the receiver is down: nothing listens yet
    mail.refusing = True
    watcher = MqttWatcher(host, port, prefix)
    env = {"GEARWATCH_SMTP_URL": mail.url, "GEARWATCH_MQTT_URL": f"mqtt://{host}:{port}"}
    procs: list[subprocess.Popen] = []
    try:
        asset_id, alarm_id = _alarm(sessions)
        with sessions() as s:
            for channel, target, secret in (("webhook", hook.url, SECRET), ("email", "ops@example.com", None),
                                            ("mqtt", prefix, None)):
                notifications.create_subscription(s, {"path": "plant", "channel": channel, "target": target,
                                                      "secret": secret},
                                                  policy=OutboundPolicy.parse(settings.outbound_allow))
            alarm_store.acknowledge(s, alarm_id, "operator", "seen")
        _shelve(sessions, alarm_id, 2)
        # the outage, drained in this process (as the scheduler does, on its tick)
        box = Outbox(sessions, backoff_s=0.3, senders=senders(settings.model_copy(update={
            "smtp_url": SecretStr(mail.url), "mqtt_url": SecretStr(f"mqtt://{host}:{port}"), "public_url": PUBLIC_URL})))
        t_down = time.monotonic()

        def failing() -> bool:
            box.drain()
            rows = [m for m in _rows(sessions) if m.channel in ("webhook", "email")]
            return len(rows) == 6 and all(m.attempts >= 2 and m.delivered_at is None for m in rows)

        _wait(failing, 60, lambda: [(m.channel, m.attempts, m.last_error) for m in _rows(sessions)])
        # MQTT went on while the others failed: a failing channel blocks no other
        _wait(lambda: len([t for t, *_ in watcher.seen if t.endswith("/events")]) == 3, 20, lambda: watcher.seen)
        _shelve(sessions, alarm_id, 1)  # more events during the outage
        errors = {m.channel: m.last_error for m in _rows(sessions) if m.last_error}
        assert "unreachable" in errors["webhook"] and "451" in errors["email"], errors
        while time.monotonic() - t_down < outage_s:
            box.drain()
            time.sleep(0.2)
        hook.hold_s = 3.0  # back; its first request answered late: the scheduler dies with it in flight
        hook.start()
        mail.refusing = False
        procs.append(_scheduler(settings, **env))
        _wait(lambda: len(hook.seen) >= 1, 60, "the scheduler sent no webhook")
        _kill(procs.pop())  # the receiver has the delivery; the scheduler never heard back
        procs.append(_scheduler(settings, **env))  # restarted
        _wait(lambda: all(m.delivered_at is not None or m.abandoned_at is not None for m in _rows(sessions)), 60,
              lambda: [(m.channel, m.attempts, m.last_error) for m in _rows(sessions) if m.delivered_at is None])
        _wait(lambda: len([t for t, *_ in watcher.seen if t.endswith("/events")]) >= 4, 20, lambda: watcher.seen)
    finally:
        for p in procs:
            _kill(p)
        hook.stop()
        mail.stop()
        watcher.stop()
    events = _event_ids(sessions)
    assert len(events) == 4
    hooked = _one_payload_per_delivery((d, b) for d, b, _ in hook.seen)
    assert all(ok for *_, ok in hook.seen)
    assert sorted(json.loads(b)["event"]["id"] for b in hooked.values()) == events  # every event, by the webhook
    assert len(hook.seen) >= len(hooked) + 1  # the delivery cut short came again, the same
    mailed = _one_payload_per_delivery((m[DELIVERY_HEADER], _mail_payload(m)) for m in mail.messages)
    assert sorted(json.loads(notifications_payload(sessions, int(d)))["event"]["id"] for d in mailed) == events
    assert mail.refused >= 6
    # the scheduler was killed after writing its claim and sending, before recording the delivery
    assert any(m.attempts >= 2 and m.channel == "webhook" for m in _rows(sessions))
    ev = _one_payload_per_delivery((d, p) for t, d, p, _ in watcher.seen if t.endswith("/events"))
    assert sorted(json.loads(p)["event"]["id"] for p in ev.values()) == events
    assert all(m.delivered_at is not None for m in _rows(sessions) if not m.target.endswith("/state"))


def notifications_payload(sessions, delivery_id: int) -> str:
    with sessions() as s:
        return json.dumps(s.get(OutboxMessage, delivery_id).payload)


@pytest.fixture
def own_broker():
    """A Mosquitto of this test's own on a free port (restarting the machine's would disturb others)."""
    if shutil.which("mosquitto") is None:
        pytest.skip("no mosquitto to start")
    port = _free_port()
    procs: list[subprocess.Popen] = []

    def start() -> None:
        procs.append(subprocess.Popen(["mosquitto", "-p", str(port)], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        _wait(lambda: _port_open(port), 10, "the test's mosquitto did not start")

    def stop() -> None:
        p = procs.pop()
        p.terminate()
        p.wait(timeout=10)

    start()
    yield port, start, stop
    while procs:
        stop()


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def test_the_broker_restarted(settings, sessions, own_broker, prefix) -> None:
    port, start, stop = own_broker
    watcher = MqttWatcher("127.0.0.1", port, prefix)
    box = Outbox(sessions, backoff_s=0.05, senders=senders(settings.model_copy(update={
        "mqtt_url": SecretStr(f"mqtt://127.0.0.1:{port}")})))
    try:
        asset_id, alarm_id = _alarm(sessions, path="")  # at the root: <prefix>/<asset_id>/...
        with sessions() as s:
            notifications.create_subscription(s, {"channel": "mqtt", "target": prefix + "/"},
                                              policy=OutboundPolicy.parse(settings.outbound_allow))
            alarm_store.acknowledge(s, alarm_id, "operator", "seen")
        assert box.drain().delivered == 2  # the event and the state
        stop()
        _shelve(sessions, alarm_id, 2)
        drained = box.drain()
        assert drained.delivered == 0 and drained.failed == 1  # the broker is down: one try, the rest wait
        assert any("unreachable" in (m.last_error or "") for m in _rows(sessions) if m.abandoned_at is None)
        start()
        assert watcher.subscribed.wait(10), "the subscriber did not come back"
        _wait(lambda: box.drain() is not None and all(m.delivered_at or m.abandoned_at for m in _rows(sessions)), 20,
              lambda: [(m.target, m.last_error) for m in _rows(sessions)])
        _wait(lambda: len([t for t, *_ in watcher.seen if t.endswith("/events")]) == 3, 10, lambda: watcher.seen)
        retained = json.loads(_retained("127.0.0.1", port, f"{prefix}/{asset_id}/state"))
    finally:
        watcher.stop()
    events = _event_ids(sessions)
    ev = _one_payload_per_delivery((d, p) for t, d, p, _ in watcher.seen if t == f"{prefix}/{asset_id}/events")
    assert sorted(json.loads(p)["event"]["id"] for p in ev.values()) == events
    assert retained["event_id"] == events[-1] and retained["alarm_level"] is None  # shelved: not standing
    assert [a["state"] for a in retained["alarms"]] == ["shelved"]
