"""Scheduled health reports.

A schedule's periods follow from its definition alone: an interval schedule's periods are
``[anchor + k T, anchor + (k+1) T)``; a cron schedule's end at its fire times, each starting at the
previous fire time (the first at the anchor). A period's report is due once the period has ended.
Each tick (APScheduler, in its in-process thread pool) builds every due report that is not in the
database yet, oldest first. The unique constraint on (schedule, period start) makes this idempotent:
after a restart the first tick builds what came due while it was down (nothing skipped), and a
second scheduler racing this one loses the insert instead of making a second report.
"""

from __future__ import annotations

import json
import logging
import re
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timedelta, timezone
from typing import Any

from apscheduler.schedulers.background import BackgroundScheduler
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import ReportSchedule, Report

from service import alarm_store
from service.errors import ServiceError
from service.reports import build_report

log = logging.getLogger("gearwatch.scheduler")

#: Reports one tick builds per schedule at most; the next tick goes on (a long outage of a
#: minute-interval schedule is caught up over several ticks, not in one).
MAX_CATCH_UP = 50
MIN_INTERVAL_S = 60
WEBHOOK_ATTEMPTS = 4
WEBHOOK_TIMEOUT_S = 10.0


_DOW = ("sun", "mon", "tue", "wed", "thu", "fri", "sat", "sun")


def cron_trigger(expr: str) -> CronTrigger:
    """A trigger for a standard 5-field crontab expression in UTC. APScheduler counts numeric days of
    the week from Monday = 0; crontab from Sunday = 0 (or 7), so numbers in that field become names."""
    fields = expr.split()
    if len(fields) != 5:
        raise ServiceError(f"cron={expr!r} is not a crontab expression (5 fields: minute hour day month weekday); "
                           "e.g. '0 6 * * 1' for Mondays 06:00 UTC")
    minute, hour, day, month, dow = fields
    if dow in ("0-6", "0-7", "1-7"):
        dow = "*"
    dow = re.sub(r"(?<![/\w])([0-7])(?![\w])", lambda m: _DOW[int(m.group(1))], dow)
    try:
        return CronTrigger(minute=minute, hour=hour, day=day, month=month, day_of_week=dow, timezone=timezone.utc)
    except ValueError as exc:
        raise ServiceError(f"cron={expr!r} is not a crontab expression ({exc}); e.g. '0 6 * * 1' for Mondays 06:00 UTC") from None


def check_schedule(cron: str | None, interval_s: int | None) -> None:
    if (cron is None) == (interval_s is None):
        raise ServiceError("give either cron (a crontab expression) or interval_s (seconds), not both")
    if cron is not None:
        cron_trigger(cron)
    elif interval_s < MIN_INTERVAL_S:
        raise ServiceError(f"interval_s={interval_s!r} must be >= {MIN_INTERVAL_S}")


def periods(schedule: ReportSchedule, after: datetime | None, now: datetime) -> Iterator[tuple[datetime, datetime]]:
    """Periods of ``schedule`` that ended by ``now`` and start at or after ``after`` (the end of the
    last report), oldest first."""
    anchor = schedule.anchor
    if schedule.interval_s is not None:
        step = timedelta(seconds=schedule.interval_s)
        k = 0 if after is None or after <= anchor else int((after - anchor) / step)
        while True:
            start = anchor + k * step
            end = start + step
            if end > now:
                return
            if after is None or start >= after:
                yield start, end
            k += 1
    trigger = cron_trigger(schedule.cron or "")
    prev = after or anchor
    while True:
        fire = trigger.get_next_fire_time(None, prev + timedelta(microseconds=1))
        if fire is None or fire > now:
            return
        yield prev, fire
        prev = fire


class ReportRunner:
    """Builds due reports and delivers their webhooks; one per process."""

    def __init__(self, sessions: sessionmaker[Session], monitor: Any = None) -> None:
        self.sessions = sessions
        self.monitor = monitor
        self._webhooks = ThreadPoolExecutor(max_workers=2, thread_name_prefix="gearwatch-webhook")

    def run_due(self, now: datetime | None = None) -> list[int]:
        """Build every due report; the ids of those this call made."""
        now = now or datetime.now(timezone.utc)
        made: list[int] = []
        with self.sessions() as s:
            schedules = s.scalars(select(ReportSchedule).where(ReportSchedule.enabled.is_(True))
                                  .order_by(ReportSchedule.id)).all()
        for sched in schedules:
            with self.sessions() as s:
                last = s.scalar(select(func.max(Report.period_end)).where(Report.schedule_id == sched.id))
            for i, (start, end) in enumerate(periods(sched, last, now)):
                if i >= MAX_CATCH_UP:
                    break
                report_id = self._build(sched, start, end)
                if report_id is not None:
                    made.append(report_id)
        return made

    def _build(self, sched: ReportSchedule, start: datetime, end: datetime) -> int | None:
        with self.sessions() as s:
            try:
                report = build_report(s, sched.asset_id, start, end, schedule_id=sched.id, monitor=self.monitor)
                s.commit()
            except IntegrityError:
                s.rollback()  # made by another scheduler: idempotent
                return None
            except ServiceError as exc:
                s.rollback()
                log.warning("schedule %s: report for %s-%s failed: %s", sched.name, start, end, exc)
                return None
            log.info("schedule %s: report %s for %s-%s", sched.name, report.id, start, end)
            if sched.webhook_url:
                self._webhooks.submit(deliver, sched.webhook_url, {"report_id": report.id, "schedule": sched.name,
                                                                   **report.summary})
            return report.id

    def close(self) -> None:
        self._webhooks.shutdown(wait=False, cancel_futures=True)


def deliver(url: str, body: dict[str, Any], attempts: int = WEBHOOK_ATTEMPTS, backoff_s: float = 1.0) -> bool:
    """POST ``body`` as JSON to ``url``, retried with exponential backoff; True when delivered."""
    data = json.dumps(body, default=str).encode()
    for attempt in range(attempts):
        req = urllib.request.Request(url, data=data, method="POST", headers={"Content-Type": "application/json",
                                                                             "User-Agent": "gearwatch"})
        try:
            with urllib.request.urlopen(req, timeout=WEBHOOK_TIMEOUT_S) as resp:
                if 200 <= resp.status < 300:
                    return True
        except (urllib.error.URLError, OSError) as exc:
            log.warning("webhook %s attempt %d failed: %s", url, attempt + 1, exc)
        time.sleep(backoff_s * 2**attempt)
    return False


class Scheduler:
    """APScheduler in the background: two jobs every ``tick_s``, first right at start: one ticks
    ``runner.run_due`` (catching up what came due while stopped), one steps the asset alarm rules
    (``alarm_store.tick``: wear rate, hours to the limit, data age)."""

    def __init__(self, sessions: sessionmaker[Session], tick_s: float, monitor: Any = None) -> None:
        self.runner = ReportRunner(sessions, monitor)
        self.sessions = sessions
        self._aps = BackgroundScheduler(timezone=timezone.utc)
        self._aps.add_job(self._tick, IntervalTrigger(seconds=tick_s), id="reports", max_instances=1,
                          coalesce=True, next_run_time=datetime.now(timezone.utc))
        self._aps.add_job(self._alarm_tick, IntervalTrigger(seconds=tick_s), id="alarms", max_instances=1,
                          coalesce=True, next_run_time=datetime.now(timezone.utc))

    def _tick(self) -> None:
        try:
            self.runner.run_due()
        except Exception:  # a failing tick must not stop the scheduler; the next tick retries
            log.exception("report tick failed")

    def _alarm_tick(self) -> None:
        try:
            with self.sessions() as s:
                alarm_store.tick(s)
        except Exception:  # as for reports: the next tick retries
            log.exception("alarm tick failed")

    def start(self) -> None:
        self._aps.start()

    def shutdown(self) -> None:
        self._aps.shutdown(wait=True)
        self.runner.close()
