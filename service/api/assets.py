"""Assets: create (preset or full gearbox), list (paged, by tag or state), get, update, delete."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, ConfigDict, Field, model_validator

from db.models import Asset

from service import asset_prognosis
from service.fleet import assets as asset_logic
from service.api.deps import CallerDep, MonitorDep, SessionDep, scope
from service.fleet.hierarchy import check_path
from service.curves.feasibility import check_asset
from service.monitor import Monitor
from service.params import DbInt
from service.records.calibration import asset_changed, asset_settings

router = APIRouter(prefix="/api/v1", tags=["assets"])


#: a wear depth of the asset's thresholds and limit, um (the upload table's depth bound)
Depth = Annotated[float, Field(gt=0, le=1000)]


#: The asset's ``sensor`` object, as the API documents it.
SENSOR_DOC = ("unit, sensitivity_v_per_m_s2, iso20816_boundaries_mm_s, and channels: a list of {channel (the file's "
              "name or index), position (a twin coordinate such as driven_y, driver_z, or a weighted sum "
              "'0.98*driven_y + 0.17*driven_z'), unit, sensitivity_v_per_m_s2}; without channels one sensor at "
              "driven_y on the record's vibration channel")

class OperatingRange(BaseModel):
    """The asset's operating band: each ``[lo, hi]`` within the upload table's bounds."""

    model_config = ConfigDict(extra="forbid")
    speed_rpm: list[Annotated[float, Field(ge=1, le=1e5)]] | None = Field(
        default=None, min_length=2, max_length=2, description="[lo, hi], 1 to 100,000 rpm")
    torque_nm: list[Annotated[float, Field(ge=0, le=1e7)]] | None = Field(
        default=None, min_length=2, max_length=2, description="[lo, hi], 0 to 10^7 N m")


class AssetCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(min_length=1, max_length=200)
    preset: str | None = None
    gearbox: dict[str, Any] | None = None
    stage: DbInt | None = Field(default=None, ge=1)
    tags: list[str] = Field(default_factory=list)
    thresholds_um: list[Depth] | None = Field(default=None, min_length=3, max_length=3, description=(
        "mild, moderate, severe: three increasing depths over 0 to 1000 um"))
    wear_limit_um: Depth = Field(default=asset_logic.DEFAULT_WEAR_LIMIT_UM, description="over 0 to 1000 um")
    sensor: dict[str, Any] | None = Field(default=None, description=SENSOR_DOC)
    #: {"speed_rpm": [lo, hi], "torque_nm": [lo, hi]}; a key left out is nominal x [0.5, 1.5].
    operating_range: OperatingRange | None = None
    #: "site/area/machine" ("" is the root): where alarm rules attach and the fleet tree groups.
    path: str = Field(default="", max_length=500)
    raw_retention_days: float | None = Field(default=None, gt=0, le=36500, description=(
        "Days after which housekeeping removes the raw files of this asset's records (by recording time), "
        "keeping their analyses; null: GEARWATCH_RAW_RETENTION_DAYS applies (unset there: kept forever)."))


class AssetUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(default=None, min_length=1, max_length=200)
    tags: list[str] | None = None
    thresholds_um: list[Depth] | None = Field(default=None, min_length=3, max_length=3)
    wear_limit_um: Depth = Field(default=None, description="over 0 to 1000 um (null refused: an asset has a limit)")
    sensor: dict[str, Any] | None = Field(default=None, description=SENSOR_DOC)
    operating_range: OperatingRange | None = None
    path: str | None = Field(default=None, max_length=500)
    raw_retention_days: float | None = Field(default=None, gt=0, le=36500, description=(
        "Days after which housekeeping removes the raw files of this asset's records (by recording time), "
        "keeping their analyses; null: GEARWATCH_RAW_RETENTION_DAYS applies (unset there: kept forever)."))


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
    #: The effective range: what the asset sets, the default (nominal x [0.5, 1.5]) elsewhere.
    operating_range: dict[str, list[float]]
    path: str
    raw_retention_days: float | None = None
    created_at: datetime
    updated_at: datetime
    #: The twin curve at the nominal speed: ``status`` (building | ready | failed; none before any
    #: build was asked for), ``reason``, ``at``; ``curves``: the other speed steps' curves and states.
    twin: dict[str, Any] | None = None

    @model_validator(mode="before")
    @classmethod
    def _effective_range(cls, value: Any) -> Any:
        if isinstance(value, Asset):
            fields = {name: getattr(value, name) for name in cls.model_fields if name not in ("operating_range", "twin")}
            return {**fields, "operating_range": asset_logic.operating_range_of(value)}
        return value


class AssetsPublic(BaseModel):
    data: list[AssetPublic]
    count: int


def _range_of(rng: OperatingRange | None) -> dict[str, list[float]] | None:
    return None if rng is None else rng.model_dump(exclude_none=True)


def _with_twin(session: Any, monitor: Monitor, asset: Asset) -> AssetPublic:
    return AssetPublic.model_validate(asset).model_copy(update={"twin": monitor.builds.status(session, asset)})


def _check(monitor: Monitor) -> Any:
    return lambda asset: check_asset(asset, monitor.settings)


@router.post("/assets", status_code=201, response_model=AssetPublic, operation_id="createAsset",
             dependencies=[scope("write")])
def create_asset(body: AssetCreate, session: SessionDep, monitor: MonitorDep, who: CallerDep) -> Any:
    """A new asset, its gearbox checked at once (the twin's feasibility over the operating range: 422
    naming the parameter and the bound) and its twin curve at the nominal speed built in the background."""
    who.require_at(check_path(body.path), "write")
    asset = asset_logic.create_asset(session, **body.model_dump(exclude={"operating_range"}),
                                     operating_range=_range_of(body.operating_range), check=_check(monitor))
    monitor.builds.request_nominal(asset)
    return _with_twin(session, monitor, asset)


@router.get("/assets", response_model=AssetsPublic, operation_id="listAssets", dependencies=[scope("read")])
def list_assets(session: SessionDep, monitor: MonitorDep, who: CallerDep,
                limit: Annotated[int, Query(ge=1, le=1000)] = 50,
                offset: Annotated[DbInt, Query(ge=0)] = 0, tag: str | None = None, state: str | None = None,
                path: Annotated[str | None, Query(description="a subtree: 'site/' matches site and below")] = None) -> Any:
    rows, count = asset_logic.list_assets(session, limit=limit, offset=offset, tag=tag, state=state, path=path,
                                          within=who.within(Asset.path))
    twins = monitor.builds.statuses(session, rows)
    return {"data": [AssetPublic.model_validate(a).model_copy(update={"twin": twins[a.id]}) for a in rows],
            "count": count}


@router.get("/assets/{asset_id}", response_model=AssetPublic, operation_id="getAsset", dependencies=[scope("read")])
def get_asset(asset_id: DbInt, session: SessionDep, monitor: MonitorDep) -> Any:
    return _with_twin(session, monitor, asset_logic.get_asset(session, asset_id))


@router.post("/assets/{asset_id}/twin/rebuild", status_code=202, response_model=AssetPublic,
             operation_id="rebuildAssetTwin", dependencies=[scope("admin")])
def rebuild_twin(asset_id: DbInt, session: SessionDep, monitor: MonitorDep) -> Any:
    """Forget the asset's failed curve builds and build its nominal curve again in the background
    (after a failure: a longer GEARWATCH_CURVE_BUILD_TIMEOUT_S, a new twin)."""
    asset = asset_logic.get_asset(session, asset_id)
    monitor.builds.forget_failures(asset_id)
    monitor.builds.request_nominal(asset)
    return _with_twin(session, monitor, asset)


@router.patch("/assets/{asset_id}", response_model=AssetPublic, operation_id="updateAsset",
              dependencies=[scope("write")])
def update_asset(asset_id: DbInt, body: AssetUpdate, session: SessionDep, monitor: MonitorDep, who: CallerDep) -> Any:
    """Changed thresholds or wear limit re-estimate the asset's wear (a limit past its curve's reach
    builds a longer curve in the background, whose re-estimate gives the depths); a changed path
    re-evaluates its alarms; a changed operating range is checked as at creation."""
    asset = asset_logic.get_asset(session, asset_id)
    before = asset_settings(asset)
    changes = body.model_dump(exclude_unset=True)
    if changes.get("path") is not None:  # moved: the caller must be a writer where it goes too
        who.require_at(check_path(changes["path"]), "write")
    if "operating_range" in changes:
        changes["operating_range"] = _range_of(body.operating_range)
    asset = asset_logic.update_asset(session, asset_id, changes, check=_check(monitor))
    # a changed asset may build where it failed before (its range, the curve's torque axis)
    monitor.builds.forget_failures(asset_id)
    monitor.builds.request_nominal(asset)
    asset_changed(monitor.sessions, monitor.curves, session, asset, before, builds=monitor.builds)
    session.refresh(asset)
    return _with_twin(session, monitor, asset)


@router.delete("/assets/{asset_id}", status_code=204, operation_id="deleteAsset", dependencies=[scope("admin")])
def delete_asset(asset_id: DbInt, session: SessionDep) -> Response:
    asset_prognosis.forget_asset(session, asset_id)
    asset_logic.delete_asset(session, asset_id)
    return Response(status_code=204)
