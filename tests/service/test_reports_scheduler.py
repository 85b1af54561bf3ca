"""Report schedules and reports: periods, idempotence across restarts and racing schedulers,
content negotiation, the scheduler in the app and as its own command (webhooks: test_outbox.py)."""

from __future__ import annotations

import threading
import time
from datetime import datetime, timedelta, timezone

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from db.models import Report
from service.records.documents import service_sessions
from db.session import make_engine
from service.app import create_app
from service.reports.health import build_report
from service.api.reports import negotiate
from service.jobs.scheduler import ReportRunner, periods
from tests.service.helpers import h, synthetic_wav, upload

T0 = datetime(2026, 6, 1, tzinfo=timezone.utc)


class _Sched:
    def __init__(self, anchor, interval_s=None, cron=None):
        self.anchor, self.interval_s, self.cron = anchor, interval_s, cron


def test_periods_interval_and_cron() -> None:
    day = _Sched(T0, interval_s=86400)
    got = periods(day, None, T0 + timedelta(days=3, hours=1), 50).periods
    assert got == [(T0 + timedelta(days=k), T0 + timedelta(days=k + 1)) for k in range(3)]
    assert periods(day, T0 + timedelta(days=2), T0 + timedelta(days=3, hours=1), 50).periods == [got[2]]
    assert periods(day, None, T0 + timedelta(hours=23), 50).periods == []
    weekly = _Sched(T0, cron="0 6 * * 1")  # 2026-06-01 is a Monday
    got = periods(weekly, None, datetime(2026, 6, 16, tzinfo=timezone.utc), 50).periods
    assert got == [(T0, datetime(2026, 6, 1, 6, tzinfo=timezone.utc)),
                   (datetime(2026, 6, 1, 6, tzinfo=timezone.utc), datetime(2026, 6, 8, 6, tzinfo=timezone.utc)),
                   (datetime(2026, 6, 8, 6, tzinfo=timezone.utc), datetime(2026, 6, 15, 6, tzinfo=timezone.utc))]


def test_negotiate() -> None:
    offered = ["application/json", "text/html"]
    assert negotiate("", offered) == "application/json"
    assert negotiate("text/html,application/xhtml+xml;q=0.9,*/*;q=0.8", offered) == "text/html"
    assert negotiate("application/json;q=0.5, text/html;q=0.9", offered) == "text/html"
    assert negotiate("application/pdf", offered) is None
    assert negotiate("text/*", offered) == "text/html"


def test_schedule_api_and_validation(client, keys, asset) -> None:
    w = h(keys["write"])
    ok = client.post("/api/v1/report-schedules", json={"name": "weekly", "asset_id": asset["id"], "cron": "0 6 * * 1"},
                     headers=w)
    assert ok.status_code == 201 and ok.json()["cron"] == "0 6 * * 1"
    for body, words in [({"name": "x", "cron": "every day"}, "crontab"),
                        ({"name": "x", "interval_s": 5}, "greater than or equal to 60"),
                        ({"name": "x"}, "either"), ({"name": "x", "cron": "0 6 * * 1", "interval_s": 3600}, "either"),
                        ({"name": "x", "asset_id": 999, "interval_s": 3600}, "no asset")]:
        r = client.post("/api/v1/report-schedules", json=body, headers=w)
        assert r.status_code in (400, 404, 422) and words in r.json()["detail"], (body, r.text)
    assert client.post("/api/v1/report-schedules", json={"name": "weekly", "interval_s": 3600},
                       headers=w).status_code == 409
    sid = ok.json()["id"]
    assert client.patch(f"/api/v1/report-schedules/{sid}", json={"enabled": False}, headers=w).json()["enabled"] is False
    assert client.get("/api/v1/report-schedules", headers=h(keys["read"])).json()["count"] == 1
    assert client.delete(f"/api/v1/report-schedules/{sid}", headers=w).status_code == 403  # needs admin
    assert client.delete(f"/api/v1/report-schedules/{sid}", headers=h(keys["admin"])).status_code == 204
    assert client.get(f"/api/v1/report-schedules/{sid}", headers=h(keys["read"])).status_code == 404


@pytest.mark.contract
def test_report_on_demand_by_accept(client, keys, asset) -> None:
    upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0,
           recorded_at="2026-06-01T00:00:00Z")
    upload(client, keys["write"], asset["id"], synthetic_wav(6.0, 1), recorded_at="2026-06-02T00:00:00Z")
    r = client.post(f"/api/v1/assets/{asset['id']}/reports", json={"from": "2026-06-01T00:00:00Z",
                                                                   "to": "2026-06-03T00:00:00Z"}, headers=h(keys["write"]))
    assert r.status_code == 201 and isinstance(r.json()["id"], int)
    rid = r.json()["id"]
    as_json = client.get(f"/api/v1/reports/{rid}", headers=h(keys["read"]))
    assert as_json.headers["content-type"].startswith("application/json")
    summary = as_json.json()["summary"]
    assert summary["asset"]["name"] == "gb2" and summary["records_in_period"] == 2
    assert abs(summary["wear"]["depth_um"] - 6.0) < 1.5 and summary["provenance"]["curve_hashes"]
    html = client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "text/html"})
    assert html.headers["content-type"].startswith("text/html") and "gb2" in html.text and summary["state"] in html.text
    assert client.get(f"/api/v1/reports/{rid}", headers={**h(keys["read"]), "Accept": "image/png"}).status_code == 406
    fleet = client.post("/api/v1/fleet/reports", headers=h(keys["write"]))
    assert fleet.status_code == 201
    listed = client.get("/api/v1/reports", params={"asset_id": asset["id"]}, headers=h(keys["read"])).json()
    assert listed["count"] == 1 and listed["data"][0]["id"] == rid
    bad = client.post(f"/api/v1/assets/{asset['id']}/reports", json={"from": "2026-06-03T00:00:00Z",
                                                                     "to": "2026-06-01T00:00:00Z"}, headers=h(keys["write"]))
    assert bad.status_code == 400 and "before" in bad.json()["detail"]


@pytest.mark.contract
def test_scheduled_reports_on_time_once_across_restarts(client, keys, asset, settings) -> None:
    """Due periods are built once: a second tick, a restarted runner and a racing runner add none;
    what came due while stopped is built on the next start; the API lists them."""
    upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), baseline_depth_um=0,
           recorded_at="2026-06-01T12:00:00Z")
    anchor = datetime.now(timezone.utc).replace(microsecond=0) - timedelta(hours=3, minutes=30)
    r = client.post("/api/v1/report-schedules", json={"name": "hourly", "asset_id": asset["id"], "interval_s": 3600,
                                                      "anchor": anchor.isoformat()}, headers=h(keys["write"]))
    sid = r.json()["id"]
    engine = make_engine(settings.database)
    sessions = service_sessions(settings, engine)
    now = datetime.now(timezone.utc)
    first = ReportRunner(sessions)
    made = first.run_due(now)
    assert len(made) == 3
    assert first.run_due(now) == []
    restarted = ReportRunner(sessions)
    assert restarted.run_due(now) == []
    # two hours later, after a stop: both due periods, once, even with two runners racing
    later = now + timedelta(hours=2)
    racer = ReportRunner(sessions)
    results: list[list[int]] = []
    threads = [threading.Thread(target=lambda r=r: results.append(r.run_due(later))) for r in (restarted, racer)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(len(x) for x in results) in ([0, 2], [1, 1])
    with sessions() as s:
        rows = s.scalars(select(Report).where(Report.schedule_id == sid).order_by(Report.period_start)).all()
        starts = [r.period_start for r in rows]
        assert starts == [anchor + timedelta(hours=k) for k in range(5)]
        assert all(r.period_end - r.period_start == timedelta(hours=1) for r in rows)
        assert all(r.created_at >= r.period_end or r.period_end > now for r in rows[:3])
    listed = client.get("/api/v1/reports", params={"schedule_id": sid}, headers=h(keys["read"])).json()
    assert listed["count"] == 5
    engine.dispose()


def test_scheduler_in_the_app_builds_due_reports(settings, keys) -> None:
    fast = settings.model_copy(update={"scheduler_tick_s": 0.2})
    with TestClient(create_app(fast, with_scheduler=True)) as c:
        anchor = datetime.now(timezone.utc) - timedelta(minutes=2, seconds=30)
        c.post("/api/v1/report-schedules", json={"name": "fleet-minutely", "interval_s": 60,
                                                 "anchor": anchor.isoformat()}, headers=h(keys["write"]))
        deadline = time.monotonic() + 20
        count = 0
        while time.monotonic() < deadline:
            count = c.get("/api/v1/reports", headers=h(keys["read"])).json()["count"]
            if count >= 2:
                break
            time.sleep(0.2)
        assert count == 2
        report = c.get("/api/v1/reports", headers=h(keys["read"])).json()["data"][0]
        assert report["asset_id"] is None
        assert c.get(f"/api/v1/reports/{report['id']}", headers=h(keys["read"])).json()["summary"]["kind"] == "fleet"


def test_scheduler_command_once(settings, keys, cli, monkeypatch) -> None:
    monkeypatch.setenv("GEARWATCH_DATABASE_URL", settings.database)
    monkeypatch.setenv("GEARWATCH_DATA_DIR", str(settings.data_dir))
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        from db.models import ReportSchedule

        # an hour before the midnight before last: two periods due at any time of day
        midnight = datetime.now(timezone.utc).replace(hour=0, minute=0, second=0, microsecond=0)
        s.add(ReportSchedule(name="daily", cron="0 0 * * *", anchor=midnight - timedelta(days=1, hours=1),
                             format="html", enabled=True))
        s.commit()
    code, out, err = cli("scheduler", "--once")
    assert code == 0 and "2 report(s)" in out, err
    assert cli("scheduler", "--once")[1].startswith("0 report(s)")
    with service_sessions(settings, engine)() as s:
        assert s.scalar(select(func.count(Report.id))) == 2
    engine.dispose()


def test_build_report_rejects_empty_period(settings, keys) -> None:
    from service.errors import ServiceError

    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s, pytest.raises(ServiceError, match="before"):
        build_report(s, None, T0, T0)
    engine.dispose()
