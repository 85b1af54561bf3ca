"""Inspections (admin scope to change, read to list) and the twin prognosis of an asset."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from service import asset_prognosis
from service.fleet import inspections
from service.api.deps import MonitorDep, SessionDep, scope
from service.access.principal import Principal
from service.params import DbInt

router = APIRouter(prefix="/api/v1", tags=["prognosis"])

Admin = Annotated[Principal, scope("admin")]


class InspectionCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    inspected_at: str = Field(max_length=64, description="ISO 8601 time of the inspection, 1970 to before 2200 (UTC)")
    operating_hours: float = Field(ge=0, le=1e6, description="running hours of the gearbox at the inspection, 0 to 10^6")
    max_wear_depth_um: float = Field(ge=0, le=1000, description="the deepest wear measured on the member, um (0 to 1000)")
    uncertainty_um: float = Field(ge=0.001, le=1000, description="1-sigma uncertainty of the depth, um (0.001 to 1000)")
    member: Literal["driver", "driven"]
    method: Literal["profilometer", "replica", "visual", "other"]
    note: str | None = Field(default=None, max_length=2000)


class InspectionUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    # left out: unchanged; null is refused (422) but for the note
    inspected_at: str = Field(default=None, max_length=64)
    operating_hours: float = Field(default=None, ge=0, le=1e6)
    max_wear_depth_um: float = Field(default=None, ge=0, le=1000)
    uncertainty_um: float = Field(default=None, ge=0.001, le=1000)
    member: Literal["driver", "driven"] = None
    method: Literal["profilometer", "replica", "visual", "other"] = None
    note: str | None = Field(default=None, max_length=2000)


@router.post("/assets/{asset_id}/inspections", status_code=201, operation_id="createInspection")
def create_inspection(asset_id: DbInt, body: InspectionCreate, session: SessionDep, who: Admin) -> dict[str, Any]:
    """Record an inspection (admin scope; kept in the inspection's history)."""
    return inspections.create(session, asset_id, body.model_dump(), who.name)


@router.get("/assets/{asset_id}/inspections", operation_id="listInspections", dependencies=[scope("read")])
def list_inspections(asset_id: DbInt, session: SessionDep) -> dict[str, Any]:
    data = inspections.listing(session, asset_id)
    return {"data": data, "count": len(data)}


@router.patch("/assets/{asset_id}/inspections/{inspection_id}", operation_id="updateInspection")
def update_inspection(asset_id: DbInt, inspection_id: DbInt, body: InspectionUpdate, session: SessionDep,
                      who: Admin) -> dict[str, Any]:
    return inspections.update(session, asset_id, inspection_id, body.model_dump(exclude_unset=True), who.name)


@router.delete("/assets/{asset_id}/inspections/{inspection_id}", status_code=204, operation_id="deleteInspection")
def delete_inspection(asset_id: DbInt, inspection_id: DbInt, session: SessionDep, who: Admin) -> Response:
    inspections.delete(session, asset_id, inspection_id, who.name)
    return Response(status_code=204)


@router.get("/assets/{asset_id}/inspections/history", operation_id="listInspectionChanges",
            dependencies=[scope("read")])
def inspection_history(asset_id: DbInt, session: SessionDep, inspection_id: DbInt | None = None) -> dict[str, Any]:
    """Every change of the asset's inspections (or of one), oldest first, with who made it."""
    data = inspections.history(session, asset_id, inspection_id)
    return {"data": data, "count": len(data)}


class Preparing(BaseModel):
    """The 202 of a prognosis being prepared."""

    status: Literal["preparing"]
    detail: str
    retry_after_s: int


PREPARING = {202: {"model": Preparing, "description": "The prognosis is being prepared: the wear-rate table of the "
                   "asset's gearbox is being built in the background (once per gearbox and table settings); ask "
                   "again after Retry-After seconds",
                   "headers": {"Retry-After": {"description": "seconds to wait", "schema": {"type": "integer"}}}}}


@router.get("/assets/{asset_id}/prognosis", operation_id="getPrognosis", dependencies=[scope("read")],
            responses=PREPARING)
def get_prognosis(asset_id: DbInt, session: SessionDep, monitor: MonitorDep) -> Any:
    """The twin's wear law updated by the asset's inspections and vibration records: expected depth
    now, hours and date to the wear limit (90 % intervals), beside the data-only linear fit. 202
    with Retry-After while the wear-rate table of the asset's gearbox is being prepared: a request
    never waits for the build (seconds to minutes); ask again then."""
    body = asset_prognosis.prognosis(session, asset_id, monitor)
    if body is not None:
        return body
    wait = asset_prognosis.PREPARING_RETRY_S
    return JSONResponse(Preparing(status="preparing", retry_after_s=wait, detail=(
        "the prognosis is being prepared: the wear-rate table of the asset's gearbox is being built; "
        f"ask again in {wait} s")).model_dump(), status_code=202, headers={"Retry-After": str(wait)})
