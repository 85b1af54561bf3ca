"""The REST API: ``create_app(settings)`` builds a FastAPI application; nothing is created at import.

Every error answers as RFC 9457 problem+json from one hierarchy (:class:`service.errors.ServiceError`
and the twin's and DSP's errors, which are the user's input errors). Every ``/api`` route needs an
API key of the right scope (``X-API-Key`` or ``Authorization: Bearer``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import asynccontextmanager
from datetime import datetime
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Header, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import text
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException as StarletteHTTPException

from db.migrate import upgrade
from db.session import make_engine, session_factory
from dsp.errors import DSPError
from twin.errors import TwinError

from service import assets as asset_logic
from service.errors import ServiceError
from service.keys import authorize
from service.settings import Settings

PROBLEM = "application/problem+json"


def problem(status: int, title: str, detail: str, instance: str | None = None) -> JSONResponse:
    body: dict[str, Any] = {"type": "about:blank", "title": title, "status": status, "detail": detail}
    if instance:
        body["instance"] = instance
    return JSONResponse(body, status_code=status, media_type=PROBLEM)


class AssetCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=200)
    preset: str | None = None
    gearbox: dict[str, Any] | None = None
    stage: int | None = Field(default=None, ge=1)
    tags: list[str] = Field(default_factory=list)
    thresholds_um: list[float] | None = None
    wear_limit_um: float = asset_logic.DEFAULT_WEAR_LIMIT_UM
    sensor: dict[str, Any] | None = None


class AssetUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(default=None, min_length=1, max_length=200)
    tags: list[str] | None = None
    thresholds_um: list[float] | None = None
    wear_limit_um: float | None = None
    sensor: dict[str, Any] | None = None


class AssetPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    preset: str | None
    gearbox: dict[str, Any] | None
    stage: int | None
    tags: list[str]
    thresholds_um: list[float]
    wear_limit_um: float
    sensor: dict[str, Any] | None
    created_at: datetime
    updated_at: datetime


class AssetsPublic(BaseModel):
    data: list[AssetPublic]
    count: int


def get_session(request: Request) -> Iterator[Session]:
    """A session of the app's own database (each app has its own engine: nothing global)."""
    with request.app.state.sessions() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session)]


def _key(x_api_key: str | None, authorization: str | None) -> str | None:
    if x_api_key:
        return x_api_key
    if authorization and authorization.lower().startswith("bearer "):
        return authorization[7:].strip()
    return None


def scope(needed: str) -> Any:
    """A dependency that admits keys whose scope covers ``needed``."""

    def dependency(session: SessionDep, x_api_key: Annotated[str | None, Header()] = None,
                   authorization: Annotated[str | None, Header()] = None) -> str:
        return authorize(session, _key(x_api_key, authorization), needed)

    return Depends(dependency)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    url = settings.database

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        upgrade(url)
        engine = make_engine(url)
        app.state.engine = engine
        app.state.sessions = session_factory(engine)
        yield
        engine.dispose()

    app = FastAPI(title="gearwatch", version="0.1.0", lifespan=lifespan,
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
        return problem(exc.status_code, "Not found" if exc.status_code == 404 else "Error", str(exc.detail),
                       request.url.path)

    @app.get("/healthz", operation_id="healthz", tags=["health"])
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/readyz", operation_id="readyz", tags=["health"])
    def readyz(session: SessionDep) -> dict[str, Any]:
        session.execute(text("SELECT 1"))
        return {"status": "ready", "assets": asset_logic.count_assets(session)}

    @app.post("/api/v1/assets", status_code=201, response_model=AssetPublic, operation_id="createAsset",
              tags=["assets"], dependencies=[scope("write")])
    def create_asset(body: AssetCreate, session: SessionDep) -> Any:
        return asset_logic.create_asset(session, **body.model_dump())

    @app.get("/api/v1/assets", response_model=AssetsPublic, operation_id="listAssets", tags=["assets"],
             dependencies=[scope("read")])
    def list_assets(session: SessionDep, limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                    offset: Annotated[int, Query(ge=0)] = 0, tag: str | None = None) -> Any:
        rows, count = asset_logic.list_assets(session, limit=limit, offset=offset, tag=tag)
        return {"data": rows, "count": count}

    @app.get("/api/v1/assets/{asset_id}", response_model=AssetPublic, operation_id="getAsset", tags=["assets"],
             dependencies=[scope("read")])
    def get_asset(asset_id: int, session: SessionDep) -> Any:
        return asset_logic.get_asset(session, asset_id)

    @app.patch("/api/v1/assets/{asset_id}", response_model=AssetPublic, operation_id="updateAsset",
               tags=["assets"], dependencies=[scope("write")])
    def update_asset(asset_id: int, body: AssetUpdate, session: SessionDep) -> Any:
        return asset_logic.update_asset(session, asset_id, body.model_dump(exclude_unset=True))

    @app.delete("/api/v1/assets/{asset_id}", status_code=204, operation_id="deleteAsset", tags=["assets"],
                dependencies=[scope("write")])
    def delete_asset(asset_id: int, session: SessionDep) -> Response:
        asset_logic.delete_asset(session, asset_id)
        return Response(status_code=204)

    return app
