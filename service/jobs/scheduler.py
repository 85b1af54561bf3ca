"""Scheduled health reports.

A schedule's periods follow from its definition alone: an interval schedule's periods are
``[anchor + k T, anchor + (k+1) T)``; a cron schedule's end at its fire times, each starting at the
previous fire time (the first at the anchor). A period's report is due once the period has ended.
Each tick (APScheduler, in its in-process thread pool) builds every due report that is not in the
database yet, oldest first, at most the ``GEARWATCH_REPORT_CATCHUP_MAX`` most recent of a schedule:
after a long stop (or for an anchor far back) the older due periods are skipped, logged and counted
in the schedule's ``skipped_periods``, so a catch-up costs a few reports, not one per period since
the anchor. The unique constraint on (schedule, period start) makes this idempotent: after a short
restart the first tick builds what came due while it was down, and a second scheduler racing this
one loses the insert instead of making a second report. A schedule's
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
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import TYPE_CHECKING

from apscheduler.schedulers.background import BackgroundScheduler
from apscheduler.triggers.cron import CronTrigger
from apscheduler.triggers.interval import IntervalTrigger
from sqlalchemy import func, select, update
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

MIN_INTERVAL_S = 60
#: The first span of a cron schedule's catch-up searched for its recent fire times (doubled until
#: it holds enough), and the older fire times counted one by one at most.
CRON_WINDOW = timedelta(days=1)
MAX_COUNTED = 10_000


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


@dataclass(frozen=True, slots=True)
class Due:
    """The periods of a schedule to make now, oldest first, and how many older due ones are skipped
    (``about``: counted from the mean gap of the fire times, past :data:`MAX_COUNTED` of them)."""

    periods: list[tuple[datetime, datetime]]
    skipped: int
    about: bool = False


def periods(schedule: ReportSchedule, after: datetime | None, now: datetime, most: int) -> Due:
    """The most recent ``most`` periods of ``schedule`` that ended by ``now`` and start at or after
    ``after`` (the end of the last report), and the count of the older ones: a catch-up after a
    long stop makes the recent reports, not one per period since the anchor. The work is bounded by
    ``most``, not by the time since the anchor."""
    anchor = schedule.anchor
    if schedule.interval_s is not None:
        step = timedelta(seconds=schedule.interval_s)
        first = 0 if after is None or after <= anchor else -((anchor - after) // step)  # ceil
        last = (now - anchor) // step - 1  # the last period that ended by now
        if last < first:
            return Due([], 0)
        keep = range(max(first, last - most + 1), last + 1)
        return Due([(anchor + k * step, anchor + (k + 1) * step) for k in keep], keep.start - first)
    trigger = cron_trigger(schedule.cron or "")
    start = after or anchor
    window = CRON_WINDOW
    while True:  # widened until it holds most + 1 fire times (each kept period starts at a fire) or the start
        lo = max(start, now - window)
        fires = _fires(trigger, lo, now)
        if len(fires) > most or lo == start:
            break
        window *= 2
    if lo == start:
        bounds = [start, *fires]
        skipped, about = max(len(fires) - most, 0), False
    else:
        bounds = fires
        older = _fires(trigger, start, lo, MAX_COUNTED)
        about = len(older) >= MAX_COUNTED
        if about:  # at the fires' mean gap: a minute's cron over decades is millions of fire times
            gap = (fires[-1] - fires[0]) / (len(fires) - 1)
            older_count = int((lo - start) / gap)
        else:
            older_count = len(older)
        skipped = older_count + len(fires) - most
    pairs = list(zip(bounds[:-1], bounds[1:]))[-most:]
    return Due(pairs, skipped, about)


def _fires(trigger: CronTrigger, after: datetime, until: datetime, most: int | None = None) -> list[datetime]:
    """Fire times in (after, until], at most ``most`` of them."""
    out: list[datetime] = []
    prev = after
    while most is None or len(out) < most:
        fire = trigger.get_next_fire_time(None, prev + timedelta(microseconds=1))
        if fire is None or fire > until:
            break
        out.append(fire)
        prev = fire
    return out


class ReportRunner:
    """Builds due reports (and their webhooks' outbox messages): of each schedule at most the
    ``catchup_max`` most recent due periods (``GEARWATCH_REPORT_CATCHUP_MAX``); the older ones are
    skipped, logged and added to the schedule's ``skipped_periods``."""

    def __init__(self, sessions: sessionmaker[Session],
                 catchup_max: int = Settings.model_fields["report_catchup_max"].default) -> None:
        self.sessions = sessions
        self.catchup_max = catchup_max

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
            due = periods(sched, last, now, self.catchup_max)
            for i, (start, end) in enumerate(due.periods):
                report_id = self._build(sched, start, end)
                if report_id is not None:
                    made.append(report_id)
                    if i == 0 and due.skipped:  # counted by the runner that made the first kept one
                        self._skipped(sched, due, start)
        return made

    def _skipped(self, sched: ReportSchedule, due: Due, first: datetime) -> None:
        log.warning("schedule %s: catch-up skipped %s%d period(s) before %s (GEARWATCH_REPORT_CATCHUP_MAX=%d)",
                    sched.name, "about " if due.about else "", due.skipped, first.isoformat(), self.catchup_max)
        with self.sessions() as s:
            s.execute(update(ReportSchedule).where(ReportSchedule.id == sched.id)
                      .values(skipped_periods=ReportSchedule.skipped_periods + due.skipped))
            s.commit()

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
        self.runner = ReportRunner(sessions, settings.report_catchup_max)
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
                                                   retention_days=settings.raw_retention_days,
                                                   audit_retention_days=settings.audit_retention_days,
                                                   doc_retention_days=settings.analysis_doc_retention_days),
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
