"""The outbound policy (``service.notify.outbound``) against server-side request forgery: webhook
targets of subscriptions and report schedules at loopback, link-local, private, unspecified and
mapped addresses, in decimal, octal and hex forms, and with credentials, are refused when saved
(422 naming the policy) and, planted in the database, at delivery without a connection to them
(a listener on loopback that the allow list does not cover sees none); they are marked at the
service's start. A private receiver opened by ``GEARWATCH_OUTBOUND_ALLOW`` gets its deliveries
signed; a 302 is not followed; a name that resolves elsewhere at delivery than when saved is
checked again; the delivery log holds coarse classes, never a socket's error text."""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import logging
import select
import socket
import threading
import time
import uuid
from datetime import datetime, timedelta, timezone
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select as sql_select

from db.models import Alarm, Asset, OutboxMessage, ReportSchedule, Subscription
from service.alarms import store as alarm_store
from service.app import create_app
from service.jobs.scheduler import ReportRunner
from service.notify import outbound
from service.notify.channels import WebhookSender, senders
from service.notify.outbound import OutboundPolicy
from service.notify.outbox import DELIVERY_HEADER, SIGNATURE_HEADER, Outbox
from tests.service.helpers import PRESET, h

SECRET = "the-receiver-s-own-secret-0123"
SSRF = ["http://127.0.0.1/hook", "http://[::1]/hook", "http://localhost/hook", "http://0.0.0.0/hook",
        "http://169.254.169.254/latest/meta-data/", "http://10.0.0.1/hook", "http://2130706433/hook",
        "http://user:pw@ops.example.com/hook", "http://0x7f000001/hook", "http://017700000001/hook",
        "http://127.1/hook", "http://LOCALHOST./hook", "https://127.0.0.1:8443/hook", "http://[::ffff:127.0.0.1]/hook",
        "http://[::ffff:169.254.169.254]/hook", "http://[64:ff9b::a9fe:a9fe]/hook", "http://100.64.0.1/hook",
        "http://172.16.0.1/hook", "http://192.168.1.1/hook", "http://[fd00::1]/hook", "http://[fe80::1]/hook",
        "http://224.0.0.1/hook", "http://240.0.0.1/hook", "http://255.255.255.255/hook"]


def _refused_by_policy(r: httpx.Response, field: str) -> None:
    assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json"), r.text
    detail = r.json()["detail"]
    assert "outbound policy" in detail and detail.startswith(f"{field}="), detail
    assert ":pw@" not in detail  # credentials are never echoed


def test_every_ssrf_target_is_refused_when_saved(client, keys) -> None:
    adm, w = h(keys["admin"]), h(keys["write"])
    for target in SSRF:
        _refused_by_policy(client.post("/api/v1/subscriptions", json={"channel": "webhook", "target": target},
                                       headers=adm), "target")
        _refused_by_policy(client.post("/api/v1/report-schedules", json={
            "name": f"s-{uuid.uuid4().hex[:6]}", "interval_s": 3600, "webhook_url": target}, headers=w), "webhook_url")
    ok = client.post("/api/v1/report-schedules", json={"name": "ok", "interval_s": 3600}, headers=w).json()
    for target in SSRF:
        _refused_by_policy(client.patch(f"/api/v1/report-schedules/{ok['id']}", json={"webhook_url": target},
                                        headers=w), "webhook_url")
    assert client.get("/api/v1/subscriptions", headers=adm).json()["count"] == 0
    assert client.get("/api/v1/report-schedules", headers=w).json()["count"] == 1
    # only http and https; a public address, or a name that does not resolve yet, is taken
    assert "is not an http" in client.post("/api/v1/subscriptions", json={"channel": "webhook", "target":
                                           "gopher://8.8.8.8/"}, headers=adm).json()["detail"]
    assert client.post("/api/v1/subscriptions", json={"channel": "webhook", "target": "https://8.8.8.8/hook"},
                       headers=adm).status_code == 201


# -- receivers --------------------------------------------------------------------------------------
class Receiver:
    """An HTTP server on loopback: records (path, headers, body) of each POST and answers ``status``
    (with ``location``)."""

    def __init__(self, status: int = 204, location: str | None = None) -> None:
        self.seen: list[tuple[str, dict[str, str], bytes]] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server's name
                body = self.rfile.read(int(self.headers["Content-Length"]))
                outer.seen.append((self.path, dict(self.headers), body))
                self.send_response(status)
                if location:
                    self.send_header("Location", location)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.port = self.server.server_port
        self.url = f"http://127.0.0.1:{self.port}/hook"
        threading.Thread(target=self.server.serve_forever, args=(0.05,), daemon=True).start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


class Listener:
    """Listening sockets on 127.0.0.1 and (when the host has it) [::1] at one port that never
    accept: :meth:`connected` tells whether anyone connected."""

    def __init__(self) -> None:
        self.socks = [socket.create_server(("127.0.0.1", 0), backlog=16)]
        self.port = self.socks[0].getsockname()[1]
        try:
            self.socks.append(socket.create_server(("::1", self.port), family=socket.AF_INET6, backlog=16,
                                                   dualstack_ipv6=False))
        except OSError:
            pass  # no IPv6 loopback here

    def connected(self) -> bool:
        readable, _, _ = select.select(self.socks, [], [], 0.05)
        return bool(readable)

    def close(self) -> None:
        for s in self.socks:
            s.close()


def _alarm_event(sessions) -> None:
    """An alarm acknowledged, as the API does: its event fans out to every subscription."""
    with sessions() as s:
        asset = Asset(name=f"gb-{uuid.uuid4().hex[:6]}", preset=PRESET, thresholds_um=[5.0, 10.0, 15.0],
                      wear_limit_um=20.0, path="plant")
        s.add(asset)
        s.flush()
        alarm = Alarm(asset_id=asset.id, rule="wear", rule_path="", metric="wear_depth_um", level="danger",
                      state="active", value=17.0, raised_at=datetime.now(timezone.utc))
        s.add(alarm)
        s.commit()
        alarm_store.acknowledge(s, alarm.id, "operator", "seen")


def _rows(sessions) -> list[OutboxMessage]:
    with sessions() as s:
        return s.scalars(sql_select(OutboxMessage).order_by(OutboxMessage.id)).all()


def _verify(headers: dict[str, str], body: bytes) -> None:
    expected = "sha256=" + hmac.new(SECRET.encode(), body, hashlib.sha256).hexdigest()
    assert hmac.compare_digest(headers[SIGNATURE_HEADER], expected), headers


# -- planted in the database --------------------------------------------------------------------------
def test_planted_targets_are_marked_at_start_and_refused_at_delivery_without_a_connection(settings, keys, sessions,
                                                                                           caplog) -> None:
    listener = Listener()
    p = listener.port
    planted = [f"http://127.0.0.1:{p}/h", f"http://[::1]:{p}/h", f"http://localhost:{p}/h", f"http://0.0.0.0:{p}/h",
               f"http://2130706433:{p}/h", f"http://0x7f.1:{p}/h", f"http://017700000001:{p}/h",
               f"http://127.1:{p}/h", f"http://[::ffff:127.0.0.1]:{p}/h", f"http://user:pw@127.0.0.1:{p}/h",
               "http://169.254.169.254/latest/meta-data/", f"http://10.0.0.1:{p}/h", f"gopher://127.0.0.1:{p}/h"]
    anchor = datetime.now(timezone.utc) - timedelta(seconds=70)
    with sessions() as s:  # as a database from before the policy holds them
        for i, url in enumerate(planted):
            s.add(Subscription(path="plant", min_level="alert", channel="webhook", target=url, secret=SECRET))
            s.add(ReportSchedule(name=f"planted-{i}", interval_s=60, anchor=anchor, format="json", webhook_url=url,
                                 secret=SECRET))
        s.commit()
    # allowed: a documentation network, which covers none of them
    narrow = settings.model_copy(update={"outbound_allow": "192.0.2.0/24, hooks.example.org"})
    try:
        with caplog.at_level(logging.WARNING, logger="gearwatch.outbound"), TestClient(create_app(narrow)) as c:
            subs = c.get("/api/v1/subscriptions", params={"outbound_refused": "true"}, headers=h(keys["admin"])).json()
            scheds = c.get("/api/v1/report-schedules", params={"outbound_refused": "true", "limit": 100},
                           headers=h(keys["read"])).json()
            assert c.get("/api/v1/subscriptions", params={"outbound_refused": "false"},
                         headers=h(keys["admin"])).json()["count"] == 0
        assert subs["count"] == scheds["count"] == len(planted)
        for item in subs["data"] + scheds["data"]:
            assert item["outbound_refused"] is True and item["outbound_refused_reason"], item
            assert item["has_secret"] is True and SECRET not in json.dumps(item)
        assert "outbound policy refuses the webhook targets of subscriptions" in caplog.text
        _alarm_event(sessions)
        assert ReportRunner(sessions).run_due() and len(_rows(sessions)) == 2 * len(planted)
        drained = Outbox(sessions, senders=senders(narrow)).drain()
        assert drained.delivered == 0 and drained.failed == 2 * len(planted)
        assert not listener.connected()
    finally:
        listener.close()
    errors = {m.last_error for m in _rows(sessions)}
    assert all(e.startswith("refused_by_policy: ") for e in errors), errors
    assert {"refused_by_policy: a loopback address", "refused_by_policy: a link-local address",
            "refused_by_policy: credentials in the URL", "refused_by_policy: not an http or https URL with a host",
            "refused_by_policy: an IPv4-mapped IPv6 address", "refused_by_policy: an unspecified address"} <= errors


# -- allowed receivers --------------------------------------------------------------------------------
@pytest.fixture
def allowed(settings):
    return settings.model_copy(update={"outbound_allow": "127.0.0.1/32"})


def test_an_allowed_receiver_gets_signed_deliveries(allowed, keys, sessions) -> None:
    hook = Receiver()
    try:
        with TestClient(create_app(allowed)) as c:
            sub = c.post("/api/v1/subscriptions", json={"path": "plant", "channel": "webhook", "target": hook.url,
                                                        "secret": SECRET}, headers=h(keys["admin"]))
            assert sub.status_code == 201 and sub.json()["outbound_refused"] is False, sub.text
            sched = c.post("/api/v1/report-schedules", json={
                "name": "fleet-minutely", "interval_s": 60, "webhook_url": hook.url + "?from=schedule",
                "secret": SECRET, "anchor": (datetime.now(timezone.utc) - timedelta(seconds=70)).isoformat()},
                headers=h(keys["write"]))
            assert sched.status_code == 201, sched.text
            assert sched.json()["has_secret"] is True and "secret" not in sched.json()
        _alarm_event(sessions)
        assert len(ReportRunner(sessions).run_due()) == 1
        assert Outbox(sessions, senders=senders(allowed)).drain().delivered == 2
    finally:
        hook.close()
    assert {path for path, _, _ in hook.seen} == {"/hook", "/hook?from=schedule"}
    for path, headers, body in hook.seen:
        _verify(headers, body)  # one signing, for subscriptions and schedules
        assert headers["Host"] == f"127.0.0.1:{hook.port}" and headers[DELIVERY_HEADER]
    by_path = {path: json.loads(body) for path, _, body in hook.seen}
    assert by_path["/hook"]["subscription_id"] == sub.json()["id"]
    assert by_path["/hook?from=schedule"]["schedule"] == "fleet-minutely"


def test_a_redirect_is_not_followed_and_the_log_keeps_coarse_classes(allowed, sessions) -> None:
    second = Receiver()
    first = Receiver(status=302, location=second.url)
    silent = socket.create_server(("127.0.0.1", 0))  # accepts (backlog) and never answers
    closed = socket.create_server(("127.0.0.1", 0))
    closed_port = closed.getsockname()[1]
    closed.close()
    targets = {"redirect": first.url, "timeout": f"http://127.0.0.1:{silent.getsockname()[1]}/h",
               "closed": f"http://127.0.0.1:{closed_port}/h", "refused": "http://[::1]:9/h"}
    with sessions() as s:
        for url in targets.values():
            s.add(Subscription(path="", min_level="alert", channel="webhook", target=url))
        s.commit()
    sender = WebhookSender(OutboundPolicy.parse(allowed.outbound_allow), timeout_s=0.3)
    try:
        _alarm_event(sessions)
        assert Outbox(sessions, senders={"webhook": sender}).drain().failed == 4
    finally:
        first.close()
        second.close()
        silent.close()
    assert len(first.seen) == 1 and second.seen == []
    errors = {m.target: m.last_error for m in _rows(sessions)}
    assert errors == {targets["redirect"]: "http_status 302", targets["timeout"]: "timeout",
                      targets["closed"]: "unreachable", targets["refused"]: "refused_by_policy: a loopback address"}
    assert all(m.delivered_at is None for m in _rows(sessions))


def test_a_trickling_receiver_is_cut_off_at_the_whole_requests_deadline() -> None:
    """A receiver that answers one byte at a time, each well within the per-read timeout, would hold
    a delivery (and every webhook queued behind it) for as long as it likes: the request as a whole
    has a deadline of DEADLINE_FACTOR per-read timeouts, and past it the delivery is a ``timeout``."""
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def trickle() -> None:
        conn, _ = server.accept()
        with conn:
            conn.recv(65536)
            for byte in b"HTTP/1.1 200 OK\r\nX-Slow: " + b"a" * 10_000:
                if stop.wait(0.1):
                    return
                conn.sendall(bytes([byte]))

    thread = threading.Thread(target=trickle, daemon=True)
    thread.start()
    policy = OutboundPolicy.parse("127.0.0.1/32")
    t0 = time.monotonic()
    try:
        with pytest.raises(outbound.OutboundFailed, match="timeout"):
            policy.post(f"http://127.0.0.1:{server.getsockname()[1]}/h", b"{}", {}, timeout_s=0.5)
    finally:
        stop.set()
        server.close()
    elapsed = time.monotonic() - t0
    assert 0.5 * outbound.DEADLINE_FACTOR <= elapsed < 0.5 * outbound.DEADLINE_FACTOR + 2.0, elapsed


def test_an_allowed_host_name_connects_to_the_address_checked() -> None:
    """``localhost`` allowed by name: the connection goes to its address with ``Host: localhost``."""
    hook = Receiver()
    try:
        policy = OutboundPolicy.parse("localhost")
        assert policy.post(f"http://localhost:{hook.port}/hook", b"{}", {}) == 204
        with pytest.raises(outbound.OutboundFailed, match="refused_by_policy"):
            policy.post(f"http://127.0.0.1:{hook.port}/hook", b"{}", {})  # the name is allowed, not its address
    finally:
        hook.close()
    assert len(hook.seen) == 1 and hook.seen[0][1]["Host"] == f"localhost:{hook.port}"


# -- the connection goes where the check looked -------------------------------------------------------
def _resolver(monkeypatch, answers: dict[str, list[str]]) -> None:
    def getaddrinfo(host, port, *args, **kwargs):
        if host not in answers:
            raise socket.gaierror(socket.EAI_NONAME, "no such name")
        return [(socket.AF_INET6 if ":" in a else socket.AF_INET, socket.SOCK_STREAM, 6, "", (a, port))
                for a in answers[host]]

    monkeypatch.setattr(outbound.socket, "getaddrinfo", getaddrinfo)


def test_a_name_is_checked_again_at_delivery_and_every_address_counts(monkeypatch) -> None:
    listener = Listener()
    policy = OutboundPolicy()
    url = f"http://hooks.example.com:{listener.port}/h"
    try:
        _resolver(monkeypatch, {"hooks.example.com": ["93.184.216.34"]})
        policy.check(url)  # saved while it resolved to a public address
        _resolver(monkeypatch, {"hooks.example.com": ["127.0.0.1"]})  # then rebound to loopback
        with pytest.raises(outbound.OutboundFailed, match="refused_by_policy: a loopback address"):
            policy.post(url, b"{}", {})
        _resolver(monkeypatch, {"hooks.example.com": ["93.184.216.34", "127.0.0.1"]})  # one bad answer of two
        with pytest.raises(outbound.OutboundRefused, match="resolves to a loopback address"):
            policy.check(url)
        assert not listener.connected()
    finally:
        listener.close()


def test_https_connects_to_the_checked_address_with_the_name_for_sni(monkeypatch) -> None:
    _resolver(monkeypatch, {"hooks.example.com": ["93.184.216.34"]})
    sent: list[httpx.Request] = []

    async def send(self, request, **kwargs):
        sent.append(request)
        return httpx.Response(204, request=request)

    monkeypatch.setattr(httpx.AsyncClient, "send", send)
    assert OutboundPolicy().post("https://hooks.example.com/h?x=1#frag", b"{}", {"X-A": "1"}) == 204
    (req,) = sent
    assert str(req.url) == "https://93.184.216.34/h?x=1"  # the address checked, not the name
    assert req.headers["Host"] == "hooks.example.com" and req.extensions["sni_hostname"] == "hooks.example.com"


def test_the_allow_list_setting() -> None:
    policy = OutboundPolicy.parse(" 10.20.0.0/16, fd00:1::/64,Hooks.Plant.Internal., ")
    assert policy.hosts == frozenset({"hooks.plant.internal"}) and len(policy.networks) == 2
    assert policy.allows(ipaddress.ip_address("10.20.3.4")) and not policy.allows(ipaddress.ip_address("10.21.0.1"))
    assert not policy.allows(ipaddress.ip_address("::ffff:10.20.3.4"))  # exactly those: not the mapped form
    with pytest.raises(outbound.ServiceError, match="'10.0.0.0/33' is neither a CIDR"):
        OutboundPolicy.parse("10.0.0.0/33")
