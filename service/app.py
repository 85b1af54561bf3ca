"""The REST API: ``create_app(settings)`` builds a FastAPI application; nothing is created at import.

Every error answers as RFC 9457 problem+json from one hierarchy (:class:`service.errors.ServiceError`
and the twin's and DSP's errors, which are the user's input errors). Every ``/api`` route needs an
API key of the right scope (``X-API-Key`` or ``Authorization: Bearer``). The database is created and
migrated when the app starts, and the blob store's housekeeping runs then in a thread of its own
(it is safe beside uploads, also of other processes: ``service.jobs.housekeeping``); the stored
webhook targets are checked against the outbound policy then (``service.notify.stored_targets``).
"""

from __future__ import annotations

import gc
import logging
import threading
from contextlib import asynccontextmanager
from collections.abc import Mapping
from typing import Any
from urllib.parse import quote

from fastapi import Depends, FastAPI, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import text
from sqlalchemy.exc import InterfaceError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match, Mount

from db.migrate import upgrade
from db.session import make_engine
from dsp.errors import DSPError
from twin.errors import TwinError

from service.ingest.blobs import open_blob_store
from service.records.documents import service_sessions
from service.fleet import assets as asset_logic
from service.api import docs_page
from service.api import openapi as api_document
from service.api import agents as routes_agents
from service.api import alarms as routes_alarms
from service.api import audit as routes_audit
from service.api import assets as routes_assets
from service.api import dashboard as routes_dashboard
from service.api import keys as routes_keys
from service.api import prognosis as routes_prognosis
from service.api import records as routes_records
from service.api import reports as routes_reports
from service.api import subscriptions as routes_subscriptions
from service.web import pages as web
from service.web import agents as web_agents
from service.web import alarms as web_alarms
from service.web import audit as web_audit
from service.web import manage as web_manage
from service.web import oidc as web_oidc
from service.access.front import METHODS, FrontDoor
from service.access.gate import ApiGate, check_metrics_access
from service.api.deps import SessionDep
from service.audit import trail as audit_trail
from service.errors import ServiceError, database_unavailable, problem, validation_detail
from service.heavy import HeavyWork
from service.jobs.housekeeping import housekeep
from service.notify.outbound import OutboundPolicy
from service.notify.stored_targets import recheck as recheck_stored_targets
from service.slots import Slots
from service.metrics import Metrics, RequestMetrics
from service.monitor import Monitor
from service.records.rows import CODE_VERSION
from service.web.sessions import WebSessions, load_secret
from service.web.signin import SignInRequired, reach_objects
from service.settings import Settings
from service.web.guard import WebGuard

log = logging.getLogger("gearwatch.api")


def allowed_methods(app: FastAPI, scope: Mapping[str, Any]) -> str:
    """The ``Allow`` of a 405 (RFC 9110 section 15.5.6): every method some route takes at the path
    (mounts, which take any path below them, answer their own 405s)."""
    routes = [r for r in app.router.routes if not isinstance(r, Mount)]
    return ", ".join(m for m in METHODS
                     if any(r.matches({**scope, "method": m})[0] == Match.FULL for r in routes))


def _housekeeping(monitor: Monitor, grace_s: float) -> None:
    try:
        housekeep(monitor.blobs, monitor.sessions, grace_s, retention_days=monitor.settings.raw_retention_days,
                  audit_retention_days=monitor.settings.audit_retention_days)
    except Exception:  # the start of the service must not depend on it; the scheduler runs it again
        log.exception("housekeeping at start failed")


def create_app(settings: Settings | None = None, *, with_scheduler: bool = False) -> FastAPI:
    """The application over ``settings``' database and data directory; ``with_scheduler`` runs the
    report scheduler inside the app's process (the single-machine default of ``gearwatch serve``)."""
    settings = settings or Settings()
    url = settings.database

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        upgrade(url, blobs=open_blob_store(settings))
        engine = make_engine(url)
        app.state.engine = engine
        app.state.sessions = service_sessions(settings, engine)
        audit_trail.install(app.state.sessions)
        app.state.monitor = Monitor(settings, app.state.sessions)
        app.state.metrics = Metrics(app.state.sessions)
        app.state.heavy = HeavyWork(Slots(settings.data_dir / "locks" / "heavy", settings.max_heavy_per_key),
                                    app.state.monitor.curves.builds, settings.heavy_budget_s)
        app.state.web_sessions = WebSessions(app.state.sessions, load_secret(settings), settings.session_ttl_s)
        app.state.oidc = None
        if settings.oidc_issuer:
            from service.access.oidc import OidcClient

            app.state.oidc = OidcClient(settings)
        app.state.outbound = OutboundPolicy.parse(settings.outbound_allow)
        with app.state.sessions() as s:
            recheck_stored_targets(s, app.state.outbound)
        app.state.queue = None
        if settings.queue_url:
            from service.jobs.queue import Queue

            app.state.queue = Queue.of(settings)
            from service.jobs.queue import BUILD_CURVE

            # twin curves are the workers' CPU, as the analyses are
            queue = app.state.queue
            app.state.monitor.builds.dispatch = lambda asset_id, speed_rpm: queue.enqueue(BUILD_CURVE, asset_id,
                                                                                         speed_rpm, None)
        cleaning = threading.Thread(target=_housekeeping, args=(app.state.monitor, settings.housekeeping_grace_s),
                                    name="gearwatch-housekeeping", daemon=True)
        cleaning.start()
        scheduler = None
        if with_scheduler:
            from service.jobs.scheduler import Scheduler

            scheduler = Scheduler(app.state.sessions, settings, app.state.queue)
            scheduler.start()
        app.state.scheduler = scheduler
        try:
            yield
        finally:
            if scheduler is not None:
                scheduler.shutdown()
            cleaning.join(timeout=30)  # a run over a large store goes on in the background; the next one redoes it
            app.state.monitor.close()
            if app.state.queue is not None:
                app.state.queue.close()
            engine.dispose()

    app = FastAPI(title="gearwatch", version=CODE_VERSION, lifespan=lifespan, docs_url=None, redoc_url=None,
                  dependencies=[Depends(reach_objects)],  # authorisation by path: service/access/paths.py
                  description="Gearbox condition monitoring with a physics digital twin.")

    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return problem(exc.status, detail=str(exc), instance=request.url.path, headers=exc.headers)

    @app.exception_handler(TwinError)
    @app.exception_handler(DSPError)
    async def input_error(request: Request, exc: Exception) -> JSONResponse:
        return problem(422, detail=str(exc), instance=request.url.path)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return problem(422, detail=validation_detail(exc.errors()), instance=request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            # Starlette's Allow names the methods of the first route of the path only
            headers["Allow"] = allowed_methods(request.app, request.scope) or headers.get("Allow", "")
        return problem(exc.status_code, detail=str(exc.detail), instance=request.url.path, headers=headers)

    @app.exception_handler(OperationalError)
    @app.exception_handler(InterfaceError)
    async def database_down(request: Request, exc: Exception) -> JSONResponse:
        log.warning("database unavailable on %s: %s", request.url.path, exc)
        unavailable = database_unavailable()
        return problem(503, detail=str(unavailable), instance=request.url.path, headers=unavailable.headers)

    # innermost: a request's recording of its changes, read by the app's sessions (service/audit/trail.py)
    app.add_middleware(audit_trail.AuditTrail)
    # the gate inside the metrics, so its refusals are counted too
    app.add_middleware(ApiGate, max_json_bytes=settings.max_json_bytes)
    app.add_middleware(RequestMetrics)
    app.add_middleware(WebGuard)
    # outermost: its 500s end with their answer, its refusals come before anything else
    app.add_middleware(FrontDoor, hosts=settings.hosts, allow_of=lambda scope: allowed_methods(app, scope))

    @app.get("/metrics", operation_id="metrics", tags=["health"], response_class=Response,
             responses={200: {"content": {CONTENT_TYPE_LATEST: {}}}})
    def metrics_endpoint(request: Request) -> Response:
        """Prometheus metrics (see :mod:`service.metrics`): for an API key with a role on the whole
        tree; with ``GEARWATCH_METRICS_TOKEN`` set, for ``Authorization: Bearer TOKEN``; unset, for
        loopback clients."""
        check_metrics_access(request, settings.metrics_token, request.app.state.sessions)
        return Response(request.app.state.metrics.render(), media_type=CONTENT_TYPE_LATEST)

    @app.get("/healthz", operation_id="healthz", tags=["health"])
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz", operation_id="readyz", tags=["health"])
    def readyz(session: SessionDep) -> dict[str, Any]:
        session.execute(text("SELECT 1"))
        return {"status": "ready", "assets": asset_logic.count_assets(session), "version": CODE_VERSION}

    @app.exception_handler(SignInRequired)
    async def sign_in(request: Request, exc: SignInRequired) -> Response:
        return RedirectResponse(f"/login?next={quote(exc.next_url)}&message={quote(exc.message)}", status_code=303)

    for module in (routes_assets, routes_records, routes_dashboard, routes_reports, routes_keys, routes_alarms,
                   routes_prognosis, routes_subscriptions, routes_agents, routes_audit, web, web_alarms, web_manage, web_agents,
                   web_audit, web_oidc):
        app.include_router(module.router)
    app.mount("/static", StaticFiles(packages=[("service", "static")]), name="static")
    api_document.install(app)
    docs_page.install(app)
    return app


def create_served_app(settings: Settings | None = None, *, with_scheduler: bool = False) -> FastAPI:
    """The app of ``gearwatch serve`` (each uvicorn worker's factory): :func:`create_app`, then what
    startup made (modules, routes, templates: most of the process's objects) moved out of the
    garbage collector's way. Every full collection walked them all, ~100-150 ms each, and a page
    that builds many objects (the fleet page of 1,000 assets) triggered one every few requests: its
    p95. Only a long-lived server process does this; tests build many apps in one process."""
    app = create_app(settings, with_scheduler=with_scheduler)
    gc.collect()
    gc.freeze()
    return app


def serve_workers(settings: Settings, host: str, port: int, workers: int, with_scheduler: bool) -> None:
    """``gearwatch serve --workers N``: uvicorn's worker processes over one port, each building the
    app from the environment; their metrics add up (prometheus-client multiprocess mode over a
    fresh ``PROMETHEUS_MULTIPROC_DIR`` unless one is given)."""
    import os
    import tempfile

    import uvicorn

    if with_scheduler:
        raise ServiceError("--with-scheduler runs in one process: with --workers, run `gearwatch scheduler` beside")
    upgrade(settings.database, blobs=open_blob_store(settings))  # once, before the workers race to
    os.environ.setdefault("PROMETHEUS_MULTIPROC_DIR", tempfile.mkdtemp(prefix="gearwatch-api-metrics-"))
    os.environ["GEARWATCH_BIND_HOST"] = host  # each worker's app answers the Host names of this address
    uvicorn.run("service.app:create_served_app", factory=True, host=host, port=port, workers=workers,
                http="service.server:EnvironmentGuardedH11Protocol")
