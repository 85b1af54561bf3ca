"""Every input that sets work is bounded, and so is the work; no 500s.

What an attack on ``gearwatch serve`` found, each as a test: a read key's synthetic record that
stalled a core (hours 1e12) or took 42 s before its 422 (depth 1e308); heavy work without a budget
or a per-key bound, going on after its client left; the wear-rate dates past year 9999 and a cursor
past 64 bits (500s), a 500 that reset the keep-alive connection; a schedule anchored in year 1
catching up two thousand years; key names with CR LF or '/'; formulas in CSV exports; a Host the
service does not serve; TRACE answered 401.
"""

from __future__ import annotations

import csv
import io
import multiprocessing
import socket
import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient

from db.models import Analysis, Record, ReportSchedule
from service.records.documents import service_sessions
from db.session import make_engine
from service.app import create_app
from service.jobs.scheduler import ReportRunner
from service.reports.figures import wear_trend
from service.settings import Settings
from service.slots import Slots
from tests.service.helpers import PRESET, h, synthetic_wav, upload


@contextmanager
def served(settings: Settings, app=None) -> Iterator[str]:
    """The app under a real uvicorn server in a thread of this process (its URL)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app or create_app(settings), host="127.0.0.1", port=port,
                                           log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)


def _synthetic(client, key: str, asset_id: int, **body) -> httpx.Response:
    return client.post(f"/api/v1/assets/{asset_id}/twin/synthetic", json=body, headers=h(key))


# -- bounds before any work ------------------------------------------------------------------------
def test_a_read_keys_absurd_synthetic_request_is_a_quick_422(client, keys, asset) -> None:
    for body, field in [({"hours": 1e12, "duration_s": 1}, "hours"), ({"depth_um": 1e308}, "depth_um"),
                        ({"depth_um": 1, "fs": 1e9}, "fs"), ({"depth_um": 1, "duration_s": 1e9}, "duration_s"),
                        ({"depth_um": 1, "seed": -1}, "seed"), ({"depth_um": 1, "snr_db": 1e300}, "snr_db")]:
        t0 = time.perf_counter()
        r = _synthetic(client, keys["read"], asset["id"], **body)
        assert time.perf_counter() - t0 < 1.0, body
        assert r.status_code == 422 and field in r.json()["detail"], (body, r.text)
        assert r.headers["content-type"].startswith("application/problem+json")


def test_bounds_are_in_the_schema(client) -> None:
    spec = client.get("/openapi.json").json()
    synthetic = spec["components"]["schemas"]["SyntheticBody"]["properties"]
    assert synthetic["hours"]["anyOf"][0]["maximum"] == 1e6 and synthetic["depth_um"]["anyOf"][0]["maximum"] == 1000
    assert synthetic["fs"]["minimum"] == 100 and synthetic["fs"]["maximum"] == 1e6
    schedule = spec["components"]["schemas"]["ScheduleCreate"]["properties"]
    assert schedule["interval_s"]["anyOf"][0]["minimum"] == 60
    rule = spec["components"]["schemas"]["RuleCreate"]["properties"]
    assert rule["delay_hours"]["maximum"] == 1e6 and rule["delay_records"]["maximum"] == 10_000
    inspection = spec["components"]["schemas"]["InspectionCreate"]["properties"]
    assert inspection["max_wear_depth_um"]["maximum"] == 1000


def test_an_upload_at_one_rpm_is_inside_the_readmes_bound(client, keys, asset) -> None:
    r = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), speed_rpm="1")
    assert r.status_code == 201, r.text
    over = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 1), speed_rpm="100001")
    assert over.status_code == 422 and "1 to 100000 rpm" in over.json()["detail"].replace("from ", ""), over.text


def test_a_schedule_anchored_in_year_one_is_refused(client, keys) -> None:
    for anchor in ("0001-01-01T00:00:00Z", "1969-12-31T23:59:59Z", "2200-01-01T00:00:00Z", "0001-01-01T00:00:00+01:00"):
        r = client.post("/api/v1/report-schedules", json={"name": "old", "interval_s": 3600, "anchor": anchor},
                        headers=h(keys["write"]))
        assert r.status_code == 422 and "anchor" in r.json()["detail"], (anchor, r.text)


def test_catch_up_makes_the_most_recent_periods_and_counts_the_others(client, keys, settings) -> None:
    w = h(keys["write"])
    for name, body in (("minutely", {"interval_s": 60}), ("cron", {"cron": "* * * * *"})):
        r = client.post("/api/v1/report-schedules", json={"name": name, **body, "anchor": "1970-01-01T00:00:00Z",
                                                          "format": "json"}, headers=w)
        assert r.status_code == 201, r.text
    engine = make_engine(settings.database)
    sessions = service_sessions(settings, engine)
    now = datetime(2026, 12, 1, 12, 0, 30, tzinfo=timezone.utc)
    t0 = time.perf_counter()
    made = ReportRunner(sessions, catchup_max=3).run_due(now)
    assert time.perf_counter() - t0 < 20 and len(made) == 6
    minutes = int((now - datetime(1970, 1, 1, tzinfo=timezone.utc)).total_seconds() // 60)
    with sessions() as s:
        skipped = {r.name: r.skipped_periods for r in s.query(ReportSchedule)}
    assert skipped["minutely"] == minutes - 3
    assert abs(skipped["cron"] - (minutes - 3)) <= minutes * 0.01  # counted at the fire times' mean gap
    listed = client.get("/api/v1/report-schedules", headers=h(keys["read"])).json()["data"]
    assert {d["name"]: d["skipped_periods"] for d in listed} == skipped
    assert ReportRunner(sessions, catchup_max=3).run_due(now) == []  # nothing twice
    engine.dispose()


def test_cursors_and_ids_past_32_bits_are_422(client, keys) -> None:
    rd = h(keys["read"])
    for cursor in ("9223372036854775808", "2147483648", "²", "-1"):
        r = client.get("/api/v1/events", params={"cursor": cursor}, headers=rd)
        assert r.status_code == 422 and "cursor" in r.json()["detail"], (cursor, r.text)
    assert client.get("/api/v1/events", params={"cursor": "2147483647"}, headers=rd).status_code == 200
    assert client.get("/api/v1/assets/9223372036854775808", headers=rd).status_code == 422


# -- the heavy work --------------------------------------------------------------------------------
def test_a_heavy_request_is_stopped_at_its_budget_while_the_server_answers(settings, keys, asset) -> None:
    budget = settings.model_copy(update={"heavy_budget_s": 2.0})
    with served(budget) as url:
        latencies: list[float] = []
        stop = threading.Event()

        def probe() -> None:
            with httpx.Client(base_url=url, timeout=5) as c:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    assert c.get("/healthz").status_code == 200
                    latencies.append(time.perf_counter() - t0)
                    time.sleep(0.05)

        prober = threading.Thread(target=probe)
        prober.start()
        t0 = time.perf_counter()
        try:  # 10^6 h of wear: valid, and ~25 s of CPU before the wear model finds a tooth worn through
            r = httpx.post(f"{url}/api/v1/assets/{asset['id']}/twin/synthetic", json={"hours": 1e6, "duration_s": 1},
                           headers=h(keys["read"]), timeout=60)
        finally:
            stop.set()
            prober.join()
        elapsed = time.perf_counter() - t0
    assert r.status_code == 422 and "GEARWATCH_HEAVY_BUDGET_S" in r.json()["detail"]
    assert elapsed < 2.0 + 8.0, elapsed  # the budget, and a process spawned on a busy machine
    # The server answers while the work runs: work on the event loop, or in a thread holding the GIL,
    # would hold the probes for most of the 2 s budget (every probe slow, or one as long as the work).
    # One probe may meet a scheduler stall on a 2-core machine that runs the rest of the suite beside
    # this test (0.59 s once in CI, at the spawn), so the typical probe and the longest are judged apart.
    assert len(latencies) >= 10, latencies
    p90 = statistics.quantiles(latencies, n=10)[-1]
    assert statistics.median(latencies) < 0.05 and p90 < 0.1 and max(latencies) < 2.0 / 2, latencies
    assert not [p for p in multiprocessing.active_children() if p.name == "gearwatch-heavy"]


def test_a_heavy_request_ends_with_its_client(settings, keys, asset) -> None:
    with served(settings) as url:
        with pytest.raises(httpx.ReadTimeout):
            httpx.post(f"{url}/api/v1/assets/{asset['id']}/twin/synthetic", json={"hours": 1e6, "duration_s": 1},
                       headers=h(keys["read"]), timeout=4)
        deadline = time.monotonic() + 5
        while [p for p in multiprocessing.active_children() if p.name == "gearwatch-heavy"]:
            assert time.monotonic() < deadline, "the work went on after its client left"
            time.sleep(0.1)


def test_heavy_requests_per_key_are_bounded(client, keys, asset, settings) -> None:
    slots = Slots(settings.data_dir / "locks" / "heavy", settings.max_heavy_per_key)
    assert settings.max_heavy_per_key == 2
    with slots.hold("read-key") as a, slots.hold("read-key") as b:
        assert (a, b) == (0, 1)
        r = _synthetic(client, keys["read"], asset["id"], depth_um=1.0, duration_s=1)
        assert r.status_code == 429 and r.headers["retry-after"] and "GEARWATCH_MAX_HEAVY_PER_KEY" in r.json()["detail"]


# -- no 500s ---------------------------------------------------------------------------------------
def _estimates(settings, asset_id: int, rows: list[tuple[str, float, float]]) -> None:
    """Stored wear estimates (time, depth, half of the 95 % interval) without analysing records."""
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        for i, (at, depth, half) in enumerate(rows):
            t = datetime.fromisoformat(at)
            record = Record(asset_id=asset_id, recorded_at=t, content_hash=f"{i:064x}", blob=f"{i}", filename=f"{i}.wav",
                            size_bytes=1, fs_hz=12800.0, samples=1, channels=["x"], read_options={})
            s.add(record)
            s.flush()
            s.add(Analysis(record_id=record.id, asset_id=asset_id, recorded_at=t, payload={}, metrics={},
                           code_version="test", wear_depth_um=depth, wear_lo_um=depth - half, wear_hi_um=depth + half))
        s.commit()
    engine.dispose()


def test_wear_rate_dates_past_year_9999_are_null_with_their_reason(client, keys, asset, settings) -> None:
    _estimates(settings, asset["id"], [("1970-01-02T00:00:00+00:00", 0.0, 0.5), ("2199-12-31T00:00:00+00:00", 1.0, 0.5)])
    rate = client.get(f"/api/v1/assets/{asset['id']}/wear-rate", headers=h(keys["read"]))
    assert rate.status_code == 200, rate.text
    body = rate.json()
    assert body["hours_to_limit"] is not None and None in (body["date_to_limit"], *body["date_to_limit_ci95"])
    assert body["date_to_limit_reason"] == "beyond 9999-12-31"
    # the report's chart of such a run: its time axis stops before the dates end
    points = [{"t": "1970-01-02T00:00:00+00:00", "value": 0.0, "lo": -0.5, "hi": 0.5},
              {"t": "2199-12-31T00:00:00+00:00", "value": 1.0, "lo": 0.5, "hi": 1.5}]
    fig = wear_trend(points, [5.0, 10.0, 20.0], 30.0, body, "wear")
    fig.canvas.draw()


@pytest.mark.slow
def test_projections_past_year_9999_are_null_with_their_reason(client, keys, asset) -> None:
    """End to end: two analysed records 230 years apart, the wear rate, the asset page, a report."""
    w, aid = keys["write"], asset["id"]
    assert upload(client, w, aid, synthetic_wav(0.0, 0), baseline_depth_um=0,
                  recorded_at="1970-01-02T00:00:00Z").status_code == 201
    assert upload(client, w, aid, synthetic_wav(1.0, 1), recorded_at="2199-12-31T00:00:00Z").status_code == 201
    rate = client.get(f"/api/v1/assets/{aid}/wear-rate", headers=h(keys["read"]))
    assert rate.status_code == 200, rate.text
    body = rate.json()
    assert body["hours_to_limit"] is not None and None in (body["date_to_limit"], *body["date_to_limit_ci95"])
    assert body["date_to_limit_reason"] == "beyond 9999-12-31"
    page = client.get(f"/assets/{aid}", headers=h(keys["read"]))
    assert page.status_code == 200 and "asset-projection" in page.text
    report = client.post(f"/api/v1/assets/{aid}/reports", headers=h(w))
    assert report.status_code == 201, report.text


def test_a_500_keeps_the_keep_alive_connection(settings) -> None:
    app = create_app(settings)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("forced")

    with served(settings, app) as url:
        ports = []
        with httpx.Client(base_url=url, limits=httpx.Limits(max_connections=1, max_keepalive_connections=1)) as c:
            for path, status in (("/boom", 500), ("/healthz", 200)):
                r = c.get(path)
                assert r.status_code == status, r.text
                ports.append(r.extensions["network_stream"].get_extra_info("client_addr")[1])
            assert r.json() == {"status": "ok"}
        assert ports[0] == ports[1], "the 500 closed the connection"


def test_a_500_is_problem_json(settings) -> None:
    app = create_app(settings)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("forced")

    with TestClient(app) as c:
        r = c.get("/boom")
    assert r.status_code == 500 and r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["detail"].startswith("RuntimeError")


# -- names, exports, hosts, methods ----------------------------------------------------------------
def test_key_names_are_printable_without_slash_and_keys_revocable_by_id(client, keys) -> None:
    a = h(keys["admin"])
    for name in ("ci\r\nX-Injected: 1", "a/b", "tab\there", "x" * 201, ""):
        r = client.post("/api/v1/keys", json={"name": name, "scope": "read"}, headers=a)
        assert r.status_code == 422, (name, r.text)
    made = client.post("/api/v1/keys", json={"name": "ci bot ü", "scope": "read"}, headers=a)
    assert made.status_code == 201 and isinstance(made.json()["id"], int)
    listed = client.get("/api/v1/keys", headers=a).json()["data"]
    assert all(isinstance(k["id"], int) for k in listed)
    key_id = made.json()["id"]
    assert client.delete(f"/api/v1/keys/id/{key_id}", headers=a).status_code == 204
    assert client.get("/api/v1/assets", headers=h(made.json()["key"])).status_code == 401
    assert client.delete("/api/v1/keys/id/2147483647", headers=a).status_code == 404


def test_csv_text_cells_are_neutralised_and_numbers_stay_numbers(client, keys) -> None:
    w = h(keys["write"])
    name = '=HYPERLINK("http://evil.example","x")'
    r = client.post("/api/v1/assets", json={"name": name, "preset": PRESET, "tags": ["-x", "@y"]}, headers=w)
    assert r.status_code == 201, r.text
    for got in (client.get("/fleet.csv", headers=w), client.get("/api/v1/fleet/health", headers={**w, "Accept": "text/csv"})):
        assert got.status_code == 200, got.text
        rows = list(csv.DictReader(io.StringIO(got.text)))
        assert rows[0]["name"] == "'" + name and rows[0]["tags"] == "'-x;@y"
    from service.fleet.export import csv_text

    assert csv_text(("a", "b", "c"), [(-1.5, "+1", "ok")]).splitlines()[1] == "-1.5,'+1,ok"


def test_hosts_are_checked_on_every_request(client, keys) -> None:
    evil = {"Host": "evil.example", "Origin": "http://evil.example"}
    for method, path in (("GET", "/healthz"), ("POST", "/login"), ("GET", "/api/v1/assets")):
        r = client.request(method, path, headers={**evil, **h(keys["read"])})
        assert r.status_code == 400 and r.headers["content-type"].startswith("application/problem+json"), (path, r.text)
    assert client.get("/healthz", headers={"Host": "localhost:8000"}).status_code == 200
    assert Settings(public_url="https://gw.example.com/x", bind_host="10.0.0.5").hosts >= {
        "gw.example.com", "10.0.0.5", "localhost", "127.0.0.1"}


def test_trace_and_other_undeclared_methods_are_405(client, keys) -> None:
    for method in ("TRACE", "CONNECT", "PROPFIND"):
        for path in ("/api/v1/assets", "/healthz", "/"):
            r = client.request(method, path)
            assert r.status_code == 405 and r.headers["allow"], (method, path, r.status_code)



def test_the_heavy_process_answers_its_errors_and_ends_at_its_budget() -> None:
    from twin.synthesis import SynthesisSpec

    from service.errors import InvalidInput
    from service.heavy import OverBudget, run_in_process

    with pytest.raises(InvalidInput, match="duration_s"):  # a twin input error of the child: a 422
        run_in_process(SynthesisSpec, -1.0, 100.0, budget_s=60)
    t0 = time.perf_counter()
    with pytest.raises(OverBudget):
        run_in_process(time.sleep, 60, budget_s=0.5)
    assert time.perf_counter() - t0 < 10
    assert not [p for p in multiprocessing.active_children() if p.name == "gearwatch-heavy"]
