"""Managing assets from the dashboard (write scope, as the API's routes they mirror): create an asset
from a preset or an uploaded gear file, change its thresholds, wear limit, path, sensor unit and
ISO 20816 zone boundaries, record an inspection (admin scope), and mark a record as a calibration
baseline (after a page that says what it recalibrates). Every form carries the page's CSRF token
(checked with the Origin by :mod:`service.web.guard` before the route runs); each answers with a
redirect to the page, saying what was done or why not."""

from __future__ import annotations

import math
from typing import Annotated
from urllib.parse import quote

from fastapi import APIRouter, Form, Request
from sqlalchemy import func, select
from fastapi.responses import RedirectResponse, Response
from starlette.datastructures import UploadFile

from db.models import Analysis, Baseline, Record
from twin.errors import TwinError
from twin.gear_file import description_from_dict

from service.audit.trail import about
from service.analysis.gearfile import MAX_GEAR_FILE_BYTES, parse_gear_file
from service.curves.feasibility import check_asset
from service.errors import InvalidInput, ServiceError, public_text
from service.fleet import assets as asset_logic
from service.fleet import inspections
from service.params import DbInt, parse_float
from service.records.calibration import asset_changed, asset_settings
from service.storage import get_or_404
from service.web.pages import render
from service.fleet.hierarchy import check_path
from service.web.signin import signed_in, user

router = APIRouter(include_in_schema=False)


def _back(url: str, *, message: str = "", error: str = "", anchor: str = "") -> Response:
    said = f"message={quote(message)}" if message else f"error={quote(error)}"
    return RedirectResponse(f"{url}{'&' if '?' in url else '?'}{said}{anchor}", status_code=303)


def _gear_file(name: str, data: bytes) -> dict:
    """A gear file's contents, checked as a machine description (a full gearbox, or tooth counts or
    bearings alone: :class:`twin.errors.SpecError` naming the field)."""
    parsed = parse_gear_file(name, data)
    description_from_dict(parsed)
    return parsed


@router.post("/assets/new", name="createAsset")
async def create_asset_form(request: Request) -> Response:
    """A multipart form (``csrf_token`` first): ``name``, ``preset`` or a ``gear_file``, ``path``."""
    try:
        user(request, "write")
        form = await request.form(max_files=1, max_fields=10)
        name = str(form.get("name") or "").strip()
        preset = str(form.get("preset") or "") or None
        upload = form.get("gear_file")
        gearbox = None
        if isinstance(upload, UploadFile) and upload.filename:
            gearbox = _gear_file(upload.filename, await upload.read(MAX_GEAR_FILE_BYTES + 1))
            preset = None
        if not name:
            raise InvalidInput("name='': give the asset a name")
        if preset is None and gearbox is None:
            raise InvalidInput("choose a preset or upload a gear file")
        path = check_path(str(form.get("path") or ""))
        signed_in(request).require_at(path, "write")
        monitor = request.app.state.monitor
        with request.app.state.sessions() as s:
            # as the API: the twin's feasibility first, then the curve built in the background
            asset = asset_logic.create_asset(s, name=name, preset=preset, gearbox=gearbox, path=path,
                                             check=lambda a: check_asset(a, monitor.settings))
            monitor.builds.request_nominal(asset)
            asset_id = asset.id
    except (ServiceError, TwinError) as exc:
        return _back("/", error="Asset not created: " + public_text(str(exc)), anchor="#new-asset")
    return _back(f"/assets/{asset_id}", message=f"asset {name!r} created")


def _numbers(field: str, text: str, count: int) -> list[float] | None:
    """``count`` numbers from a form field (commas or spaces between), None for an empty field."""
    if not text.strip():
        return None
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise InvalidInput(f"{field}={text!r}: give {count} numbers") from None
    if len(values) != count or not all(math.isfinite(v) and v > 0 for v in values):
        raise InvalidInput(f"{field}={text!r}: give {count} positive numbers")
    return values


@router.post("/assets/{asset_id}/settings", name="updateAsset")
def settings_form(request: Request, asset_id: DbInt, thresholds_um: Annotated[str, Form(max_length=200)],
                  wear_limit_um: Annotated[str, Form(max_length=50)], path: Annotated[str, Form(max_length=500)] = "",
                  unit: Annotated[str, Form(max_length=20)] = "m/s^2",
                  sensitivity_v_per_m_s2: Annotated[str, Form(max_length=50)] = "",
                  iso20816_boundaries_mm_s: Annotated[str, Form(max_length=200)] = "") -> Response:
    """Thresholds (mild, moderate, severe, µm), the wear limit, the path, the sensor's unit (and its
    sensitivity for volts) and the ISO 20816 zone boundaries (A/B, B/C, C/D in mm/s; empty: the
    standard's for group 2 on a rigid foundation): as ``PATCH /api/v1/assets/{id}``."""
    page = f"/assets/{asset_id}"
    try:
        user(request, "write")
        thresholds = _numbers("thresholds_um", thresholds_um, 3)
        limit = _numbers("wear_limit_um", wear_limit_um, 1)
        bounds = _numbers("iso20816_boundaries_mm_s", iso20816_boundaries_mm_s, 3)
        if bounds is not None and not bounds[0] < bounds[1] < bounds[2]:
            raise InvalidInput(f"iso20816_boundaries_mm_s={iso20816_boundaries_mm_s!r}: give three increasing values")
        with request.app.state.sessions() as s:
            asset = asset_logic.get_asset(s, asset_id)
            sensor = {k: v for k, v in (asset.sensor or {}).items()
                      if k not in ("unit", "sensitivity_v_per_m_s2", "iso20816_boundaries_mm_s")}
            sensor["unit"] = unit
            if sensitivity_v_per_m_s2.strip():
                sensor["sensitivity_v_per_m_s2"] = _numbers("sensitivity_v_per_m_s2", sensitivity_v_per_m_s2, 1)[0]
            if bounds is not None:
                sensor["iso20816_boundaries_mm_s"] = bounds
            changes = {"path": check_path(path.strip()), "sensor": sensor}
            signed_in(request).require_at(changes["path"], "write")  # moved: a writer where it goes too
            if thresholds is not None:
                changes["thresholds_um"] = thresholds
            if limit is not None:
                changes["wear_limit_um"] = limit[0]
            before = asset_settings(asset)
            asset = asset_logic.update_asset(s, asset_id, changes)
            monitor = request.app.state.monitor
            monitor.builds.request_nominal(asset)
            asset_changed(monitor.sessions, monitor.curves, s, asset, before, builds=monitor.builds)  # as the API
    except (ServiceError, TwinError) as exc:
        return _back(page, error="Settings not saved: " + public_text(str(exc)), anchor="#settings")
    return _back(page, message="settings saved", anchor="#settings")


@router.post("/assets/{asset_id}/inspections", name="createInspection")
def inspection_form(request: Request, asset_id: DbInt, inspected_at: Annotated[str, Form(max_length=64)],
                    operating_hours: Annotated[str, Form(max_length=50)],
                    max_wear_depth_um: Annotated[str, Form(max_length=50)],
                    uncertainty_um: Annotated[str, Form(max_length=50)], member: Annotated[str, Form(max_length=20)],
                    method: Annotated[str, Form(max_length=20)], note: Annotated[str, Form(max_length=2000)] = "") -> Response:
    """Record an inspection (admin scope, as ``POST /api/v1/assets/{id}/inspections``): the deepest
    wear measured at a stop, which the prognosis weighs above every vibration estimate."""
    page = f"/assets/{asset_id}"
    try:
        name = user(request, "admin")
        values = {"inspected_at": inspected_at.strip(), "member": member, "method": method, "note": note.strip() or None}
        for field, text in (("operating_hours", operating_hours), ("max_wear_depth_um", max_wear_depth_um),
                            ("uncertainty_um", uncertainty_um)):
            values[field] = parse_float(field, text)
        with request.app.state.sessions() as s:
            made = inspections.create(s, asset_id, values, name)
    except ServiceError as exc:
        return _back(page, error="Inspection not recorded: " + public_text(str(exc)), anchor="#inspections")
    return _back(page, message=f"inspection {made['id']} recorded: {made['max_wear_depth_um']:g} µm on the "
                 f"{made['member']} at {made['operating_hours']:g} h", anchor="#inspections")


@router.post("/records/{record_id}/baseline", name="setBaseline", dependencies=[about("baseline")])
def baseline_form(request: Request, record_id: DbInt, depth_um: Annotated[str, Form(max_length=50)] = "0",
                  confirm: Annotated[str, Form(max_length=10)] = "") -> Response:
    """Mark the record as a calibration baseline at ``depth_um`` (as ``PUT /api/v1/records/{id}/baseline``).
    A baseline recalibrates every wear estimate of the asset, so the first submit answers with a
    page saying what it changes (how many estimates, the baselines now) and a second form that
    sends ``confirm=yes``; only that one changes anything."""
    with request.app.state.sessions() as s:
        asset_id = get_or_404(s, Record, record_id).asset_id
    page = f"/assets/{asset_id}"
    try:
        name = user(request, "write")
        try:
            depth = float(depth_um or "0")
        except ValueError:
            raise InvalidInput(f"depth_um={depth_um!r}: give the record's known wear depth in µm (0 for a new gear)") from None
        if not (math.isfinite(depth) and depth >= 0):
            raise InvalidInput(f"depth_um={depth_um!r}: give the record's known wear depth in µm, 0 or more")
        if confirm != "yes":
            return _confirm_baseline(request, name, asset_id, record_id, depth)
        n = request.app.state.monitor.set_baseline(asset_id, record_id, depth)
    except (ServiceError, TwinError) as exc:
        return _back(page, error="Baseline not set: " + public_text(str(exc)), anchor="#records")
    said = f"{n} estimate{'' if n == 1 else 's'} recomputed"
    return _back(page, message=f"record {record_id} is a baseline at {depth:g} µm; {said}", anchor="#records")


def _confirm_baseline(request: Request, name: str, asset_id: int, record_id: int, depth_um: float) -> Response:
    """The page that asks before a baseline is set: the record, the asset's estimates that the new
    calibration recomputes, the baselines it joins."""
    with request.app.state.sessions() as s:
        asset = asset_logic.get_asset(s, asset_id)
        record = get_or_404(s, Record, record_id)
        estimates = s.scalar(select(func.count(Analysis.id)).where(Analysis.asset_id == asset_id)) or 0
        baselines = s.execute(select(Baseline.record_id, Baseline.depth_um).where(Baseline.asset_id == asset_id)
                              .order_by(Baseline.record_id)).all()
        return render(request, "baseline.html.j2", user=name, asset=asset, record=record, depth_um=depth_um,
                      estimates=estimates, baselines=baselines)
