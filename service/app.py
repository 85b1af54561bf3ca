"""The REST API: ``create_app(settings)`` builds a FastAPI application; nothing is created at import.

Every error answers as RFC 9457 problem+json from one hierarchy (:class:`service.errors.ServiceError`
and the twin's and DSP's errors, which are the user's input errors). Every ``/api`` route needs an
API key of the right scope (``X-API-Key`` or ``Authorization: Bearer``). The database is created and
migrated when the app starts.
"""

from __future__ import annotations

import logging
from contextlib import asynccontextmanager
from typing import Any
from urllib.parse import quote

from fastapi import FastAPI, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import text
from starlette.exceptions import HTTPException as StarletteHTTPException

from db.migrate import upgrade
from db.session import make_engine, session_factory
from dsp.errors import DSPError
from twin.errors import TwinError

from service import assets as asset_logic
from service import routes_alarms, routes_assets, routes_dashboard, routes_records, routes_reports, web, web_alarms
from service.deps import SessionDep
from service.errors import ServiceError
from service.metrics import Metrics, RequestMetrics
from service.monitor import CODE_VERSION, Monitor
from service.settings import Settings

PROBLEM = "application/problem+json"
log = logging.getLogger("gearwatch.api")


def problem(status: int, title: str, detail: str, instance: str | None = None) -> JSONResponse:
    body: dict[str, Any] = {"type": "about:blank", "title": title, "status": status, "detail": detail}
    if instance:
        body["instance"] = instance
    return JSONResponse(body, status_code=status, media_type=PROBLEM)


def create_app(settings: Settings | None = None, *, with_scheduler: bool = False) -> FastAPI:
    """The application over ``settings``' database and data directory; ``with_scheduler`` runs the
    report scheduler inside the app's process (the single-machine default of ``gearwatch serve``)."""
    settings = settings or Settings()
    url = settings.database

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        upgrade(url)
        engine = make_engine(url)
        app.state.engine = engine
        app.state.sessions = session_factory(engine)
        app.state.monitor = Monitor(settings, app.state.sessions)
        app.state.metrics = Metrics(app.state.sessions)
        scheduler = None
        if with_scheduler:
            from service.scheduler import Scheduler

            scheduler = Scheduler(app.state.sessions, settings.scheduler_tick_s, app.state.monitor)
            scheduler.start()
        app.state.scheduler = scheduler
        try:
            yield
        finally:
            if scheduler is not None:
                scheduler.shutdown()
            app.state.monitor.close()
            engine.dispose()

    app = FastAPI(title="gearwatch", version=CODE_VERSION, lifespan=lifespan,
                  description="Gearbox condition monitoring with a physics digital twin.")

    @app.exception_handler(ServiceError)
    async def service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return problem(exc.status, exc.title, str(exc), request.url.path)

    @app.exception_handler(TwinError)
    @app.exception_handler(DSPError)
    async def input_error(request: Request, exc: Exception) -> JSONResponse:
        return problem(422, "Unprocessable content", str(exc), request.url.path)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        parts = ["{}: {}".format(".".join(str(p) for p in e["loc"]), e["msg"]) for e in exc.errors()]
        return problem(422, "Unprocessable content", "; ".join(parts), request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        title = {404: "Not found", 405: "Method not allowed"}.get(exc.status_code, "Error")
        return problem(exc.status_code, title, str(exc.detail), request.url.path)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s", request.url.path)
        return problem(500, "Internal server error", f"{type(exc).__name__}: the error is logged; please report it",
                       request.url.path)

    app.add_middleware(RequestMetrics)

    @app.get("/metrics", operation_id="metrics", tags=["health"], response_class=Response,
             responses={200: {"content": {CONTENT_TYPE_LATEST: {}}}})
    def metrics_endpoint(request: Request) -> Response:
        """Prometheus metrics (see :mod:`service.metrics`)."""
        return Response(request.app.state.metrics.render(), media_type=CONTENT_TYPE_LATEST)

    @app.get("/healthz", operation_id="healthz", tags=["health"])
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz", operation_id="readyz", tags=["health"])
    def readyz(session: SessionDep) -> dict[str, Any]:
        session.execute(text("SELECT 1"))
        return {"status": "ready", "assets": asset_logic.count_assets(session), "version": CODE_VERSION}

    @app.exception_handler(web.SignInRequired)
    async def sign_in(request: Request, exc: web.SignInRequired) -> Response:
        return RedirectResponse(f"/login?next={quote(exc.next_url)}&message={quote(exc.message)}", status_code=303)

    for module in (routes_assets, routes_records, routes_dashboard, routes_reports, routes_alarms, web, web_alarms):
        app.include_router(module.router)
    app.mount("/static", StaticFiles(packages=[("service", "static")]), name="static")
    return app
