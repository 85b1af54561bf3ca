"""Scheduled health reports.

A schedule's periods follow from its definition alone: an interval schedule's periods are
``[anchor + k T, anchor + (k+1) T)``; a cron schedule's end at its fire times, each starting at the
previous fire time (the first at the anchor). A period's report is due once the period has ended.
Each tick (APScheduler, in its in-process thread pool) builds every due report that is not in the
database yet, oldest first. The unique constraint on (schedule, period start) makes this idempotent:
after a restart the first tick builds what came due while it was down (nothing skipped), and a
second scheduler racing this one loses the insert instead of making a second report. A schedule's
webhook is an outbox message written in the report's transaction (``service.notify.outbox``), which the
scheduler delivers on its own tick through the outbound policy (``service.notify.outbound``), signed
with the schedule's secret when it has one, with retries that survive restarts. The scheduler also runs
the blob store's housekeeping (``service.jobs.housekeeping``) every ``GEARWATCH_HOUSEKEEPING_INTERVAL_S``.
In queued mode (a :class:`service.jobs.queue.Queue`) the reports and the outbox are jobs for the workers,
and a sweeper puts records left ``queued`` past ``GEARWATCH_QUEUE_SWEEP_S`` on the queue again.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterator
from datetime import datetime, timedelta, timezone
from typing import TYPE_CHECKING

from apscheduler.schedulers.background import BackgroundScheduler
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import ReportSchedule, Report

from service.alarms import store as alarm_store
from service.ingest.blobs import open_blob_store
from service.notify.channels import senders
from service.errors import ServiceError
from service.jobs.housekeeping import housekeep
from service.notify.outbox import Outbox, enqueue
from service.reports.health import build_report
from service.settings import Settings

if TYPE_CHECKING:
    from service.jobs.queue import Queue

log = logging.getLogger("gearwatch.scheduler")

#: Reports one tick builds per schedule at most; the next tick goes on (a long outage of a
#: minute-interval schedule is caught up over several ticks, not in one).
MAX_CATCH_UP = 50
MIN_INTERVAL_S = 60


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
    """Builds due reports (and their webhooks' outbox messages)."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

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
                report = build_report(s, sched.asset_id, start, end, schedule_id=sched.id)
                s.flush()  # the report's id, for its webhook
                if sched.webhook_url:
                    enqueue(s, "webhook", sched.webhook_url, {"report_id": report.id, "schedule": sched.name,
                                                              **report.summary}, schedule_id=sched.id)
                s.commit()
            except IntegrityError:
                s.rollback()  # made by another scheduler: idempotent
                return None
            except ServiceError as exc:
                s.rollback()
                log.warning("schedule %s: report for %s-%s failed: %s", sched.name, start, end, exc)
                return None
            log.info("schedule %s: report %s for %s-%s", sched.name, report.id, start, end)
            return report.id


class Scheduler:
    """APScheduler in the background, four jobs: due reports every ``scheduler_tick_s``, the asset
    alarm rules (``alarm_store.tick``: wear rate, hours to the limit, data age) on the same tick,
    and due outbox messages every ``outbox_tick_s``, all first right at start (catching up what came
    due while stopped), and housekeeping every ``housekeeping_interval_s`` (the service runs it at
    its start already)."""

    def __init__(self, sessions: sessionmaker[Session], settings: Settings, queue: Queue | None = None) -> None:
        self.runner = ReportRunner(sessions)
        self.outbox = Outbox(sessions, settings.outbox_backoff_s, senders=senders(settings),
                             claim_lease_s=settings.outbox_claim_lease_s)
        blobs = open_blob_store(settings)

        def alarm_tick() -> None:
            with sessions() as s:
                alarm_store.tick(s)

        reports, outbox = self.runner.run_due, self.outbox.drain
        now = datetime.now(timezone.utc)
        jobs: list[tuple[str, Callable[[], object], float, datetime]] = []
        if queue is not None:
            from service.jobs.queued import sweep
            from service.jobs.queue import DRAIN_OUTBOX, MAKE_REPORTS

            def reports() -> None:
                queue.enqueue(MAKE_REPORTS)

            def outbox() -> None:
                queue.enqueue(DRAIN_OUTBOX)

            every = min(max(settings.queue_sweep_s / 4, 0.5), 60.0)
            jobs.append(("sweeper", lambda: sweep(sessions, queue, settings.queue_sweep_s), every, now))
        self._aps = BackgroundScheduler(timezone=timezone.utc)
        for name, fn, every, first in (
                ("reports", reports, settings.scheduler_tick_s, now),
                ("alarms", alarm_tick, settings.scheduler_tick_s, now),
                ("outbox", outbox, settings.outbox_tick_s, now),
                ("housekeeping", lambda: housekeep(blobs, sessions, settings.housekeeping_grace_s,
                                                   retention_days=settings.raw_retention_days),
                 settings.housekeeping_interval_s, now + timedelta(seconds=settings.housekeeping_interval_s)),
                *jobs):
            self._aps.add_job(_logged(name, fn), IntervalTrigger(seconds=every), id=name, max_instances=1,
                              coalesce=True, next_run_time=first)

    def start(self) -> None:
        self._aps.start()

    def shutdown(self) -> None:
        self._aps.shutdown(wait=True)


def _logged(name: str, fn: Callable[[], object]) -> Callable[[], None]:
    def job() -> None:
        try:
            fn()
        except Exception:  # a failing tick must not stop the scheduler; the next tick retries
            log.exception("%s tick failed", name)

    return job
