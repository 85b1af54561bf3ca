"""Prometheus metrics of one app (its own registry: nothing global).

- ``gearwatch_http_request_duration_seconds{method, route, status}``: latency histogram by route
  template (``/api/v1/records/{record_id}``, never the concrete path, so labels stay bounded);
- ``gearwatch_analyses_total{outcome}`` and ``gearwatch_analysis_duration_seconds``: uploads
  analysed (``stored``, ``rejected``) and how long an analysis took;
- ``gearwatch_duplicate_uploads_total``: uploads of bytes the asset has already, answered with
  that record and not analysed (also those that waited for an identical upload's analysis);
- ``gearwatch_errors_total{status}``: error answers (4xx and 5xx);
- ``gearwatch_wear_depth_um{asset}``, ``gearwatch_wear_ci95_low_um{asset}``,
  ``gearwatch_wear_ci95_high_um{asset}``, ``gearwatch_asset_state{asset, state}`` (1 for the latest
  state) and ``gearwatch_asset_last_record_timestamp_seconds{asset}``: read from the database at
  each scrape, one series per asset, never per record;
- ``gearwatch_alarms_active{level="alert|danger"}``: standing alarms (active or acknowledged, not
  shelved), read at each scrape.

With ``PROMETHEUS_MULTIPROC_DIR`` set (``gearwatch serve --workers N`` sets it), the counters and
histograms of every process on that directory are added up at each scrape (prometheus-client's
multiprocess mode), so any uvicorn worker answering ``/metrics`` tells the whole server's story.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from db.models import Asset

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
#: Queue jobs run from milliseconds (a no-op) to minutes (a twin-curve build on a busy core).
JOB_BUCKETS = (0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0)


class AssetCollector(Collector):
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def collect(self) -> Iterator[Any]:
        from service.fleet.trends import latest_states, state_of

        depth = GaugeMetricFamily("gearwatch_wear_depth_um", "Latest wear depth estimate per asset, um", labels=["asset"])
        lo = GaugeMetricFamily("gearwatch_wear_ci95_low_um", "Lower end of its 95 % interval, um", labels=["asset"])
        hi = GaugeMetricFamily("gearwatch_wear_ci95_high_um", "Upper end of its 95 % interval, um", labels=["asset"])
        state = GaugeMetricFamily("gearwatch_asset_state", "1 for the asset's latest state", labels=["asset", "state"])
        last = GaugeMetricFamily("gearwatch_asset_last_record_timestamp_seconds", "Time of the latest record",
                                 labels=["asset"])
        with self.sessions() as s:
            names = dict(s.execute(select(Asset.id, Asset.name)).all())
            latest = latest_states(s)
        for asset_id, name in sorted(names.items()):
            row = latest.get(asset_id)
            state.add_metric([name, state_of(row)], 1.0)
            if row is None:
                continue
            last.add_metric([name], row.recorded_at.timestamp())
            if row.wear_depth_um is not None:
                depth.add_metric([name], row.wear_depth_um)
                lo.add_metric([name], row.wear_lo_um)
                hi.add_metric([name], row.wear_hi_um)
        yield from (depth, lo, hi, state, last)


class AlarmCollector(Collector):
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def collect(self) -> Iterator[Any]:
        from service.alarms.store import standing_counts

        active = GaugeMetricFamily("gearwatch_alarms_active", "Standing alarms (active or acknowledged, not shelved)",
                                   labels=["level"])
        with self.sessions() as s:
            for level, n in sorted(standing_counts(s).items()):
                active.add_metric([level], n)
        yield active


class Metrics:
    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.registry = CollectorRegistry()
        self.latency = Histogram("gearwatch_http_request_duration_seconds", "Request latency by route",
                                 ["method", "route", "status"], buckets=LATENCY_BUCKETS, registry=self.registry)
        self.errors = Counter("gearwatch_errors_total", "Error answers", ["status"], registry=self.registry)
        self.analyses = Counter("gearwatch_analyses_total", "Uploads analysed", ["outcome"], registry=self.registry)
        self.duplicates = Counter("gearwatch_duplicate_uploads", "Uploads of stored bytes, answered without an analysis",
                                  registry=self.registry)
        self.analysis_seconds = Histogram("gearwatch_analysis_duration_seconds", "Time to read, analyse and store an upload",
                                          buckets=LATENCY_BUCKETS, registry=self.registry)
        self.registry.register(AssetCollector(sessions))
        self.registry.register(AlarmCollector(sessions))
        self._sessions = sessions

    def observe_request(self, method: str, route: str, status: int, seconds: float) -> None:
        self.latency.labels(method, route, str(status)).observe(seconds)
        if status >= 400:
            self.errors.labels(str(status)).inc()

    def render(self) -> bytes:
        if not os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
            return generate_latest(self.registry)
        from prometheus_client.multiprocess import MultiProcessCollector

        # the process's own values are in the directory too; the database gauges are read once
        registry = CollectorRegistry()
        MultiProcessCollector(registry)
        registry.register(AssetCollector(self._sessions))
        registry.register(AlarmCollector(self._sessions))
        return generate_latest(registry)


class RequestMetrics:
    """ASGI middleware: every HTTP request's latency and status into the app's :class:`Metrics`,
    by route template. Plain ASGI rather than Starlette's ``BaseHTTPMiddleware``, which passes each
    chunk of a request body (a 6 MB upload: ~100) through an extra task and memory stream."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = 500  # what the client gets when the app raises before it answers

        async def sending(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, sending)
        finally:
            metrics = getattr(scope["app"].state, "metrics", None) if "app" in scope else None
            if metrics is not None:
                route = scope.get("route")
                metrics.observe_request(scope["method"], getattr(route, "path", "unmatched"), status,
                                        time.perf_counter() - t0)
