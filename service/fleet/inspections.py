"""Inspections: direct wear measurements of an asset at a stop (profilometer, replica, borescope),
the prognosis's strongest observation. Every change (create, update, delete) is kept in
``inspection_changes`` with the values and the key that made it, and points to the audit row of the
request that made it (``audit_id``)."""

from __future__ import annotations

import math
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import Asset, Inspection, InspectionChange

from service.errors import InvalidInput, NotFound
from service.params import check_time, parse_time
from service.storage import get_or_404

MEMBERS = ("driver", "driven")
METHODS = ("profilometer", "replica", "visual", "other")
FIELDS = ("inspected_at", "operating_hours", "max_wear_depth_um", "uncertainty_um", "member", "method", "note")
#: (low, high) of the numbers, as the upload fields bound theirs
BOUNDS = {"operating_hours": (0.0, 1e6), "max_wear_depth_um": (0.0, 1000.0), "uncertainty_um": (0.001, 1000.0)}


def _checked(values: dict[str, Any]) -> dict[str, Any]:
    out = dict(values)
    if "inspected_at" in out:
        out["inspected_at"] = parse_time("inspected_at", out["inspected_at"])
        if out["inspected_at"] is None:
            raise InvalidInput("inspected_at is required: an ISO 8601 time, e.g. 2026-12-01T08:00:00Z")
        check_time("inspected_at", out["inspected_at"])
    for name, (lo, hi) in BOUNDS.items():
        if name in out:
            v = out[name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise InvalidInput(f"{name}={v!r} must be a number from {lo:g} to {hi:g}")
            out[name] = float(v)
    if "member" in out and out["member"] not in MEMBERS:
        raise InvalidInput(f"member={out['member']!r} must be one of {', '.join(MEMBERS)}")
    if "method" in out and out["method"] not in METHODS:
        raise InvalidInput(f"method={out['method']!r} must be one of {', '.join(METHODS)}")
    return out


def as_dict(row: Inspection) -> dict[str, Any]:
    return {"id": row.id, "asset_id": row.asset_id, "inspected_at": row.inspected_at.isoformat(),
            "operating_hours": row.operating_hours, "max_wear_depth_um": row.max_wear_depth_um,
            "uncertainty_um": row.uncertainty_um, "member": row.member, "method": row.method, "note": row.note,
            "created_by": row.created_by, "created_at": row.created_at.isoformat(),
            "updated_at": row.updated_at.isoformat()}


def _log(s: Session, row: Inspection, action: str, by: str) -> None:
    values = {k: v for k, v in as_dict(row).items() if k in FIELDS}
    s.add(InspectionChange(inspection_id=row.id, asset_id=row.asset_id, action=action, values=values, by=by))


def create(s: Session, asset_id: int, values: dict[str, Any], by: str) -> dict[str, Any]:
    get_or_404(s, Asset, asset_id)
    missing = [k for k in FIELDS if k != "note" and values.get(k) is None]
    if missing:
        raise InvalidInput(f"missing {', '.join(missing)}: an inspection needs {', '.join(FIELDS[:-1])}")
    row = Inspection(asset_id=asset_id, created_by=by, **_checked({k: values.get(k) for k in FIELDS}))
    s.add(row)
    s.flush()
    _log(s, row, "create", by)
    s.commit()
    return as_dict(row)


def _of(s: Session, asset_id: int, inspection_id: int) -> Inspection:
    row = s.get(Inspection, inspection_id)
    if row is None or row.asset_id != asset_id:
        raise NotFound(f"no inspection with id {inspection_id} on asset {asset_id}")
    return row


def update(s: Session, asset_id: int, inspection_id: int, changes: dict[str, Any], by: str) -> dict[str, Any]:
    row = _of(s, asset_id, inspection_id)
    nulls = [k for k, v in changes.items() if v is None and k != "note"]
    if nulls:
        raise InvalidInput(f"{', '.join(nulls)} cannot be null")
    for k, v in _checked(changes).items():
        setattr(row, k, v)
    s.flush()
    _log(s, row, "update", by)
    s.commit()
    return as_dict(row)


def delete(s: Session, asset_id: int, inspection_id: int, by: str) -> None:
    row = _of(s, asset_id, inspection_id)
    _log(s, row, "delete", by)
    s.delete(row)
    s.commit()


def rows(s: Session, asset_id: int) -> list[Inspection]:
    return list(s.scalars(select(Inspection).where(Inspection.asset_id == asset_id)
                          .order_by(Inspection.operating_hours, Inspection.id)))


def listing(s: Session, asset_id: int) -> list[dict[str, Any]]:
    get_or_404(s, Asset, asset_id)
    return [as_dict(r) for r in rows(s, asset_id)]


def history(s: Session, asset_id: int, inspection_id: int | None = None) -> list[dict[str, Any]]:
    get_or_404(s, Asset, asset_id)
    q = select(InspectionChange).where(InspectionChange.asset_id == asset_id)
    if inspection_id is not None:
        q = q.where(InspectionChange.inspection_id == inspection_id)
    return [{"id": c.id, "inspection_id": c.inspection_id, "action": c.action, "values": c.values, "by": c.by,
             "at": c.at.isoformat(), "audit_id": c.audit_id} for c in s.scalars(q.order_by(InspectionChange.id))]


def trend_points(s: Session, asset_id: int) -> list[dict[str, Any]]:
    """The asset's inspections as wear-trend points with 95 % error bars (depth +- 1.96 sigma)."""
    return [{"t": x.inspected_at.isoformat(), "depth_um": x.max_wear_depth_um, "uncertainty_um": x.uncertainty_um,
             "lo": x.max_wear_depth_um - 1.96 * x.uncertainty_um, "hi": x.max_wear_depth_um + 1.96 * x.uncertainty_um,
             "member": x.member, "method": x.method, "operating_hours": x.operating_hours} for x in rows(s, asset_id)]
