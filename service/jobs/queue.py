"""The job queue of queued mode: a Dramatiq broker on Redis or RabbitMQ, chosen by the scheme of
``GEARWATCH_QUEUE_URL`` (``redis://``, ``amqp://``); nothing else in gearwatch knows which.

The database is the source of truth and the queue a doorbell: a job carries only an id (a
record's, an asset's), the worker reads everything else from the database, and a job is
idempotent, so a message lost (a flushed Redis) or delivered twice (a worker killed before its
acknowledgement) costs nothing but the sweeper's delay or a no-op. The API enqueues by actor name
(:func:`enqueue`) without importing the actors, which live in :mod:`service.jobs.worker`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import dramatiq
from dramatiq.brokers.rabbitmq import RabbitmqBroker
from dramatiq.brokers.redis import RedisBroker

from service.errors import ServiceError
from service.settings import Settings

log = logging.getLogger("gearwatch.queue")

#: The actors of :mod:`service.jobs.worker`, by name.
ANALYSE = "analyse_record"
REANALYSE = "reanalyse"
BUILD_CURVE = "build_curve"
MAKE_REPORTS = "make_reports"
DRAIN_OUTBOX = "drain_outbox"
#: In each Redis ``maintenance_chance`` out of a million fetches a worker requeues the jobs of
#: workers silent past the heartbeat timeout: every fetch here, so a killed worker's job moves on
#: one heartbeat timeout after its death (the fetch is cheap next to an analysis).
REDIS_MAINTENANCE_CHANCE = 1_000_000


class QueueError(ServiceError):
    """The queue's broker cannot be reached or refused a job."""

    status = 503


def queue_name(settings: Settings) -> str:
    """The one queue every gearwatch job goes through (the namespace keeps installations apart)."""
    return f"{settings.queue_namespace}.jobs"


def make_broker(settings: Settings, middleware: list[Any] | None = None) -> dramatiq.Broker:
    """A Dramatiq broker for ``GEARWATCH_QUEUE_URL`` with the queue declared."""
    url = settings.queue_url
    if url is None:
        raise QueueError("GEARWATCH_QUEUE_URL is not set: embedded mode has no job queue")
    if url.startswith(("redis://", "rediss://")):
        broker: dramatiq.Broker = RedisBroker(url=url, namespace=settings.queue_namespace, middleware=middleware,
                                              heartbeat_timeout=int(settings.queue_heartbeat_s * 1000),
                                              maintenance_chance=REDIS_MAINTENANCE_CHANCE)
    else:
        # heartbeats of the AMQP connection find a dead worker; its unacknowledged jobs are redelivered
        # (pika takes the heartbeat from the URL; one the URL sets is kept)
        if "heartbeat=" not in url:
            url += ("&" if "?" in url else "?") + f"heartbeat={max(1, int(settings.queue_heartbeat_s))}"
        broker = RabbitmqBroker(url=url, middleware=middleware)
    broker.declare_queue(queue_name(settings))
    return broker


@dataclass
class Queue:
    """What the API, the scheduler and the CLI need of the queue: put jobs on it by actor name."""

    settings: Settings
    broker: dramatiq.Broker

    @classmethod
    def of(cls, settings: Settings) -> Queue:
        return cls(settings, make_broker(settings))

    def enqueue(self, actor: str, *args: Any) -> None:
        """Put one job on the queue; :class:`QueueError` when the broker cannot take it (the caller's
        record stays ``queued`` in the database, and the sweeper enqueues it again)."""
        message = dramatiq.Message(queue_name=queue_name(self.settings), actor_name=actor, args=args, kwargs={},
                                   options={})
        try:
            self.broker.enqueue(message)
        except Exception as exc:  # redis and pika raise their own connection errors
            raise QueueError(f"the job queue at {redact(self.settings.queue_url)} did not take the job "
                             f"({type(exc).__name__}: {exc})") from None

    def close(self) -> None:
        self.broker.close()


def redact(url: str | None) -> str:
    """``url`` without its password, for messages."""
    if not url or "@" not in url:
        return url or ""
    scheme, rest = url.split("://", 1)
    return f"{scheme}://***@{rest.rsplit('@', 1)[1]}"


def exec_worker(settings: Settings, processes: int, threads: int) -> None:
    """Become ``gearwatch worker``: Dramatiq's worker over :mod:`service.jobs.worker` (``processes`` ×
    ``threads`` jobs at once), its metrics from every process on one port. Does not return."""
    import os
    import sys
    import tempfile

    if settings.queue_url is None:
        raise QueueError("gearwatch worker needs GEARWATCH_QUEUE_URL (redis://... or amqp://...)")
    env = dict(os.environ)
    # a fresh directory per start: files of a previous run's processes would count again
    metrics_dir = tempfile.mkdtemp(prefix="gearwatch-worker-metrics-")
    env["PROMETHEUS_MULTIPROC_DIR"] = metrics_dir
    # a worker takes from the queue only what its threads run, so jobs spread over the workers and
    # a killed worker holds few
    env.setdefault("dramatiq_queue_prefetch", str(threads))
    args = [sys.executable, "-m", "dramatiq", "service.jobs.worker", "--processes", str(processes),
            "--threads", str(threads), "--queues", queue_name(settings)]
    if settings.worker_metrics_port:
        args += ["--fork-function", "service.jobs.worker:serve_metrics"]
    os.execve(sys.executable, args, env)
