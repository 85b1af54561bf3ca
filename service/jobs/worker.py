"""The Dramatiq broker module of ``gearwatch worker``: the broker of ``GEARWATCH_QUEUE_URL`` and the
actors, declared at import as Dramatiq's worker processes expect (``dramatiq service.jobs.worker``), and
the fork function that serves the workers' metrics.

Each worker process makes its own :class:`Runtime` (engine, monitor, metrics) on its first job,
after the fork, so no connection crosses a process boundary. Metrics (prometheus-client
multiprocess mode over ``PROMETHEUS_MULTIPROC_DIR``, which ``gearwatch worker`` sets):
``gearwatch_job_seconds{actor}``, ``gearwatch_job_failures_total{actor}``,
``gearwatch_curve_builds_total`` and ``gearwatch_queue_depth`` (records ``queued`` in the database,
read at each scrape: the work the queue owes, whatever a broker holds).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from typing import Any

import dramatiq
from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from db.models import Record
from db.migrate import upgrade
from db.session import make_engine, session_factory

from service.records.documents import service_sessions
from service.jobs import queued as jobs
from service.metrics import JOB_BUCKETS
from service.monitor import Monitor
from service.jobs.queue import ANALYSE, BUILD_CURVE, DRAIN_OUTBOX, MAKE_REPORTS, REANALYSE, make_broker, queue_name
from service.settings import Settings

log = logging.getLogger("gearwatch.worker")

#: Dramatiq retries what raises: an analysis's retries are counted in the database against
#: GEARWATCH_JOB_MAX_RETRIES; these bound a job whose very bookkeeping fails (the database down).
BROKER_RETRIES = 30
MAX_BACKOFF_S = 300.0
#: Dramatiq's default of 10 minutes per job is short for a twin-curve build on a busy core.
JOB_TIME_LIMIT_S = 3600


@dataclass
class Runtime:
    settings: Settings
    sessions: sessionmaker[Session]
    monitor: Monitor
    job_seconds: Histogram
    failures: Counter


_runtime_guard = threading.Lock()


def runtime() -> Runtime:
    """This worker process's runtime, made once per process after the fork: by :class:`Boot`
    before the worker threads start, or (a broker without the boot hook) by the first job, its
    threads waiting. Alembic's migration context is module state, so two threads migrating at once
    broke each other (``KeyError: 'config'``)."""
    with _runtime_guard:
        return _make_runtime()


@cache
def _make_runtime() -> Runtime:
    settings = Settings()
    upgrade(settings.database)
    sessions = service_sessions(settings)
    registry = CollectorRegistry()  # in multiprocess mode the values go to PROMETHEUS_MULTIPROC_DIR
    monitor = Monitor(settings, sessions)
    # counted where a curve's row is added (a build, or a curve from the disk cache): once per curve
    monitor.builds.on_built = Counter("gearwatch_curve_builds", "Twin curves this worker built", registry=registry).inc
    return Runtime(settings, sessions, monitor,
                   Histogram("gearwatch_job_seconds", "Time a queue job took", ["actor"], buckets=JOB_BUCKETS,
                             registry=registry),
                   Counter("gearwatch_job_failures", "Queue jobs that failed (each attempt)", ["actor"],
                           registry=registry))


def _timed(actor: str, fn: Any) -> Any:
    def run(*args: Any) -> Any:
        rt = runtime()
        t0 = time.perf_counter()
        try:
            return fn(rt, *args)
        except Exception:
            rt.failures.labels(actor).inc()
            raise
        finally:
            rt.job_seconds.labels(actor).observe(time.perf_counter() - t0)
    run.__name__ = actor
    return run


def analyse_record(rt: Runtime, record_id: int) -> None:
    try:
        outcome = jobs.analyse_record(rt.monitor, record_id)
    except Exception as exc:
        final = jobs.is_input_error(exc)
        if jobs.note_failure(rt.sessions, record_id, exc, rt.settings.job_max_retries, final):
            log.warning("record %d failed: %s", record_id, exc)
            rt.failures.labels(ANALYSE).inc()
            return  # failed for good: no retry by the broker
        raise  # counted; the broker retries with backoff
    log.info("record %d: %s", record_id, outcome)


def reanalyse(rt: Runtime, asset_id: int | None) -> None:
    done = rt.monitor.reanalyze(asset_id)
    log.info("re-analysed %d record(s), %d without raw file", done.reanalyzed, done.raw_missing)


def build_curve(rt: Runtime, asset_id: int, speed_rpm: float | None, torque_nm: float | None) -> None:
    """An asset's twin curve at a speed step (None: its nominal speed), built here under the build
    timeout with its state recorded (:meth:`~service.curves.builds.TwinBuilds.build_now`); the
    torque is not an input (a curve spans the asset's torque range)."""
    from db.models import Asset
    from service.curves.keys import asset_context, asset_no_twin

    with rt.sessions() as s:
        asset = s.get(Asset, asset_id)
    if asset is not None and asset_no_twin(asset) is None:  # an asset of its kinematics alone has no curve
        state = rt.monitor.builds.build_now(asset, asset_context(asset, speed_rpm), speed_rpm)
        log.info("asset %d: twin curve at speed %s: %s", asset_id, speed_rpm, state)


def make_reports(rt: Runtime) -> None:
    from service.jobs.scheduler import ReportRunner

    ReportRunner(rt.sessions, rt.settings.report_catchup_max).run_due()


def drain_outbox(rt: Runtime) -> None:
    from service.notify.channels import senders
    from service.notify.outbox import Outbox

    Outbox(rt.sessions, rt.settings.outbox_backoff_s, senders=senders(rt.settings),
           claim_lease_s=rt.settings.outbox_claim_lease_s).drain()


class Boot(dramatiq.Middleware):
    """Makes the process's runtime (migrating the database first) when a worker process has
    booted, before Dramatiq starts its worker threads; stops its curve builds with it."""

    def after_process_boot(self, broker: dramatiq.Broker) -> None:
        runtime()

    def before_worker_shutdown(self, broker: dramatiq.Broker, worker: dramatiq.Worker) -> None:
        # a curve build ended by the stop is not the asset's failure (it is started again later)
        runtime().monitor.builds.close()


def declare(broker: dramatiq.Broker, settings: Settings) -> dict[str, dramatiq.Actor]:
    """The actors on ``broker``, by name."""
    backoff_ms = int(settings.job_backoff_s * 1000)
    out = {}
    for name, fn in ((ANALYSE, analyse_record), (REANALYSE, reanalyse), (BUILD_CURVE, build_curve),
                     (MAKE_REPORTS, make_reports), (DRAIN_OUTBOX, drain_outbox)):
        out[name] = dramatiq.actor(_timed(name, fn), actor_name=name, queue_name=queue_name(settings), broker=broker,
                                   max_retries=BROKER_RETRIES, min_backoff=backoff_ms,
                                   time_limit=JOB_TIME_LIMIT_S * 1000,
                                   max_backoff=int(max(MAX_BACKOFF_S, settings.job_backoff_s) * 1000))
    return out


class QueueDepth(Collector):
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def collect(self) -> Iterator[Any]:
        depth = GaugeMetricFamily("gearwatch_queue_depth", "Records waiting for their analysis (status queued)")
        with self.sessions() as s:
            depth.add_metric([], s.scalar(select(func.count(Record.id)).where(Record.status == "queued")) or 0)
        yield depth


def serve_metrics() -> None:
    """Dramatiq fork function (``--fork-function service.jobs.worker:serve_metrics``): the metrics of
    every worker process of this ``gearwatch worker`` on ``GEARWATCH_WORKER_METRICS_HOST``:``GEARWATCH_WORKER_METRICS_PORT``."""
    from prometheus_client import start_http_server
    from prometheus_client.multiprocess import MultiProcessCollector

    settings = Settings()
    registry = CollectorRegistry()
    MultiProcessCollector(registry)
    registry.register(QueueDepth(session_factory(make_engine(settings.database))))
    start_http_server(settings.worker_metrics_port, addr=settings.worker_metrics_host, registry=registry)
    threading.Event().wait()


# Dramatiq's worker processes import this module and look for its module-level broker and actors
_settings = Settings()
broker = make_broker(_settings)
broker.add_middleware(Boot())
dramatiq.set_broker(broker)
actors = declare(broker, _settings)
