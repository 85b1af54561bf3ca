"""The asset's twin prognosis (issue 24): gather its load history, vibration likelihoods and
inspections, hand them to :func:`twin.prognosis.update`, and answer in the contract's shape.

Per record: the operating point is the analysis's ``wear.operating_point.torque_nm`` (issue 17,
fitted from the vibration) when present, else the record's given torque, else the asset's nominal;
the speed is the record's given one or the nominal. The likelihood is the analysis's
``wear.loglik`` profile (issue 17) when present, else a Gaussian from its ``depth_um`` and
``ci95_um`` (:func:`twin.prognosis.gaussian_loglik`: the fallback for records analysed before it).
Only records with operating hours enter: the wear law runs on operating hours.
"""

from __future__ import annotations

import hashlib
import io
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from db.models import Analysis, Asset, Record, TwinCurveRow
from twin.curves import fingerprint
from twin.prognosis import Observations, Summary, gaussian_loglik, update
from twin.wear import WearSettings
from twin.wear_law import TableGrid, WearRateTable, tabulate_wear_rate

from service import dashboard, inspections
from service.monitor import asset_context
from service.settings import Settings
from service.storage import get_or_404

#: The common depth grid of the fallback profiles (um), when no record carries issue 17's grid.
FALLBACK_GRID_UM = np.arange(0.0, 60.0 + 0.125, 0.25)
#: Operating hours of the "recent load spectrum" the prognosis assumes from now on.
RECENT_HOURS = 720.0
#: 90 % two-sided normal quantile, for the linear fit's interval.
Z90 = 1.6448536269514722


def table_settings(settings: Settings) -> tuple[TableGrid, WearSettings]:
    """The grid and numerics of the asset's wear-rate table (coarser than ``twin wear``'s default
    40 x 24 cells: the integrated depth is checked against simulate_wear on the same grid)."""
    grid = TableGrid(speed_factors=tuple(settings.wear_table_speed_factors),
                     torque_factors=tuple(settings.wear_table_torque_factors), depth_max_um=settings.wear_table_depth_um)
    return grid, WearSettings(profile_cells=settings.wear_table_profile_cells, width_cells=settings.wear_table_width_cells,
                              max_update_hours=400.0)


def _to_bytes(table: WearRateTable, key: str) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, key=np.str_(key), **table.to_arrays())
    return buf.getvalue()


def _from_bytes(data: bytes, key: str) -> WearRateTable:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if str(z["key"]) != key:
            raise ValueError("the stored table belongs to other inputs")
        return WearRateTable.from_arrays({k: z[k] for k in z.files if k != "key"})


def wear_table(s: Session, asset: Asset, settings: Settings) -> WearRateTable:
    """The asset's wear-rate table: built once (one simulate_wear run per grid point) and kept in
    the twin-curve store under a key of every input."""
    ctx = asset_context(asset)
    grid, wear_settings = table_settings(settings)
    key = "wear-law-" + hashlib.sha256(fingerprint(ctx.pair, ctx.gearbox.lubricant, ctx.op, grid, wear_settings,
                                                   "wear-rate-table").encode()).hexdigest()[:54]
    row = s.scalar(select(TwinCurveRow).where(TwinCurveRow.key == key))
    if row is not None:
        try:
            return _from_bytes(row.arrays, key)
        except (ValueError, KeyError, OSError):
            s.delete(row)
            s.commit()
    table = tabulate_wear_rate(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, grid, wear_settings)
    try:
        s.add(TwinCurveRow(key=key, arrays=_to_bytes(table, key)))
        s.commit()
    except IntegrityError:  # another request stored it first: same inputs, same table
        s.rollback()
    return table


def _summary(x: Summary) -> dict[str, Any]:
    return {"median": x.median, "ci90": list(x.ci90)}


def _date(at: datetime, hours: float | None, calendar_per_hour: float) -> str | None:
    if hours is None:
        return None
    try:
        return (at + timedelta(hours=hours * calendar_per_hour)).isoformat()
    except OverflowError:
        return None


def _profiles(wear: list[dict[str, Any] | None], depth: list[float | None], lo: list[float | None],
              hi: list[float | None]) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The likelihood rows on one grid: issue 17's profiles where present (its fixed grid), the
    Gaussian fallback elsewhere, a flat row for records without a depth. Returns grid, rows and
    how many rows are profiles and fallbacks."""
    given = [w.get("loglik") if isinstance(w, dict) else None for w in wear]
    first = next((g for g in given if isinstance(g, dict) and g.get("depth_um")), None)
    grid = FALLBACK_GRID_UM if first is None else np.asarray(first["depth_um"], dtype=float)
    if grid.size < 2 or not np.allclose(np.diff(grid), grid[1] - grid[0]):  # make any grid uniform
        grid = np.linspace(float(grid[0]), float(grid[-1]), max(2 * grid.size, 2))
    rows = np.zeros((len(wear), grid.size))
    profiles = fallbacks = 0
    for i, g in enumerate(given):
        if isinstance(g, dict) and g.get("depth_um") and g.get("value"):
            rows[i] = np.interp(grid, np.asarray(g["depth_um"], float), np.asarray(g["value"], float))
            profiles += 1
        elif depth[i] is not None and lo[i] is not None and hi[i] is not None:
            rows[i] = gaussian_loglik(grid, [depth[i]], [[lo[i], hi[i]]])[0]
            fallbacks += 1
    return grid, rows, profiles, fallbacks


def prognosis(s: Session, asset_id: int, settings: Settings) -> dict[str, Any]:
    """``GET /api/v1/assets/{id}/prognosis`` (contract of issue 24)."""
    asset = get_or_404(s, Asset, asset_id)
    table = wear_table(s, asset, settings)
    ctx = asset_context(asset)
    nominal_rpm, nominal_nm = ctx.op.speed_rpm, ctx.op.torque_nm
    wear = Analysis.payload["wear"]
    rows = s.execute(select(Record.operating_hours, Record.recorded_at, Record.speed_rpm, Record.torque_nm,
                            Analysis.wear_depth_um, Analysis.wear_lo_um, Analysis.wear_hi_um,
                            wear["loglik"], wear["operating_point"])
                     .join(Analysis, Analysis.record_id == Record.id)
                     .where(Record.asset_id == asset_id, Record.operating_hours.is_not(None))
                     .order_by(Record.operating_hours, Record.id)).all()
    hours = np.array([r[0] for r in rows], dtype=float)
    speed = np.array([nominal_rpm if r[2] is None else r[2] for r in rows], dtype=float)
    fitted = [r[8].get("torque_nm") if isinstance(r[8], dict) else None for r in rows]
    torque = np.array([f if f is not None else (nominal_nm if r[3] is None else r[3]) for f, r in zip(fitted, rows)],
                      dtype=float)
    grid, loglik, profiles, fallbacks = _profiles([{"loglik": r[7]} for r in rows], [r[4] for r in rows], [r[5] for r in rows],
                                       [r[6] for r in rows])
    found = inspections.rows(s, asset_id)
    obs = Observations(hours, speed, torque, grid, loglik,
                       np.array([x.operating_hours for x in found], float),
                       np.array([x.max_wear_depth_um for x in found], float),
                       np.array([x.uncertainty_um for x in found], float),
                       np.array([0 if x.member == "driver" else 1 for x in found], dtype=np.intp))
    times = [r[1] for r in rows] + [x.inspected_at for x in found]
    now_hours = float(max([*hours.tolist(), *obs.inspection_hours.tolist(), 0.0]))
    at = max(times) if times else asset.created_at
    # the recent load spectrum: the records of the last RECENT_HOURS, weighted by the hours each ran
    if hours.size:
        recent = hours >= now_hours - RECENT_HOURS
        spans = np.diff(np.append(hours, now_hours))[recent]
        weights = spans if spans.sum() > 0 else np.ones(int(recent.sum()))
        future = np.average(table.load_factor(speed[recent], torque[recent]), axis=0, weights=weights)
    else:
        future = table.load_factor([nominal_rpm], [nominal_nm])[0]
    calendar_per_hour = 1.0
    if hours.size >= 2 and np.ptp(hours) > 0:
        span = (max(r[1] for r in rows) - min(r[1] for r in rows)).total_seconds() / 3600
        calendar_per_hour = span / float(np.ptp(hours)) if span > 0 else 1.0
    result = update(table, obs, now_hours, asset.wear_limit_um, future)
    linear = dashboard.wear_rate(s, asset_id)
    lin_hours, lin_ci = linear["hours_to_limit"], [None, None]
    if lin_hours is not None and linear["rate_ci95"] is not None and lin_hours > 0:
        slope = linear["rate_um_per_hour"]
        se = (linear["rate_ci95"][1] - linear["rate_ci95"][0]) / 3.92
        remaining = lin_hours * slope
        fast, slow = slope + Z90 * se, slope - Z90 * se
        lin_ci = [remaining / fast, remaining / slow if slow > 0 else None]
    elif lin_hours == 0:
        lin_ci = [0.0, 0.0]
    h = result.hours_to_limit
    return {
        "method": "twin",
        "wear_rate_scale": _summary(result.wear_rate_scale),
        "bias_um": _summary(result.bias_um),
        "expected_depth_um": _summary(result.expected_depth_um),
        "hours_to_limit": _summary(h),
        "date_to_limit": {"median": _date(at, h.median, calendar_per_hour),
                          "ci90": [_date(at, h.ci90[0], calendar_per_hour), _date(at, h.ci90[1], calendar_per_hour)]},
        "linear": {"hours_to_limit": lin_hours, "ci90": lin_ci, "label": "data-only weighted line (GET .../wear-rate)"},
        "inputs": {"inspections": len(found), "records": int(hours.size), "likelihood_profiles": profiles,
                   "gaussian_fallback": fallbacks},
        "wear_limit_um": asset.wear_limit_um,
        "at_operating_hours": now_hours,
        "at": at.isoformat(),
        "expected_depth_ahead_um": [{"hours_ahead": a, **_summary(x)} for a, x in result.depth_ahead_um],
        "calendar_hours_per_operating_hour": calendar_per_hour,
    }
