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
import json
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, InspectionChange, PrognosisSummary, Record, TwinCurveRow
from twin.curves import fingerprint
from twin.prognosis import Observations, RecordGroups, Summary, gaussian_loglik, group_records, update
from twin.wear import WearSettings
from twin.wear_law import TableGrid, WearRateTable, tabulate_wear_rate

from service.fleet import trends as dashboard
from service.fleet import inspections
from service.monitor import Monitor, asset_context
from service.settings import Settings
from service.analysis.twin_views import TwinContext
from service.storage import get_or_404

#: The common depth grid of the fallback profiles (um), when no record carries issue 17's grid.
FALLBACK_GRID_UM = np.arange(0.0, 60.0 + 0.25, 0.5)
#: Operating hours of the "recent load spectrum" the prognosis assumes from now on.
RECENT_HOURS = 720.0
#: 90 % two-sided normal quantile, for the linear fit's interval.
Z90 = 1.6448536269514722
#: Retry-After (s) of the 202 while the wear-rate table is built (4-7 s on a quiet core, minutes on a busy one).
PREPARING_RETRY_S = 15
#: Part of every stored answer's key: a change of the answer's shape or of the update makes the
#: stored answers stale.
SUMMARY_VERSION = 2
#: Part of the key of the kept record arrays (:class:`AssetRecords`): a change of what they hold or
#: of how the records are read makes them stale.
RECORDS_VERSION = 1
#: Store-key prefix of an asset's kept record arrays, followed by the asset's id and a hash.
RECORDS_PREFIX = "prognosis-records-"

T = TypeVar("T")


def table_settings(settings: Settings) -> tuple[TableGrid, WearSettings]:
    """The grid and numerics of the asset's wear-rate table (coarser than ``twin wear``'s default
    40 x 24 cells: the integrated depth is checked against simulate_wear on the same grid)."""
    grid = TableGrid(speed_factors=tuple(settings.wear_table_speed_factors),
                     torque_factors=tuple(settings.wear_table_torque_factors), depth_max_um=settings.wear_table_depth_um)
    return grid, WearSettings(profile_cells=settings.wear_table_profile_cells, width_cells=settings.wear_table_width_cells,
                              max_update_hours=400.0)


def _to_bytes(arrays: dict[str, np.ndarray], key: str) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, key=np.str_(key), **arrays)
    return buf.getvalue()


def _from_bytes(data: bytes, key: str) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if str(z["key"]) != key:
            raise ValueError("the stored arrays belong to other inputs")
        return {k: z[k] for k in z.files if k != "key"}


def table_key(ctx: TwinContext, settings: Settings) -> str:
    """The store key of the wear-rate table: a hash of every input."""
    grid, wear_settings = table_settings(settings)
    return "wear-law-" + hashlib.sha256(fingerprint(ctx.pair, ctx.gearbox.lubricant, ctx.op, grid, wear_settings,
                                                    "wear-rate-table").encode()).hexdigest()[:54]


def _stored(s: Session, key: str, parse: Callable[[dict[str, np.ndarray]], T]) -> T | None:
    """What the twin-curve store holds under ``key``, read by ``parse``, or None (a damaged row is
    dropped: it is rebuilt)."""
    row = s.scalar(select(TwinCurveRow).where(TwinCurveRow.key == key))
    if row is None:
        return None
    try:
        return parse(_from_bytes(row.arrays, key))
    except (ValueError, KeyError, OSError):
        s.delete(row)
        s.commit()
        return None


def stored_table(s: Session, key: str) -> WearRateTable | None:
    """The wear-rate table stored under ``key``, or None."""
    return _stored(s, key, WearRateTable.from_arrays)


def build_table(sessions: sessionmaker[Session], asset_id: int, settings: Settings) -> WearRateTable | None:
    """Build the asset's wear-rate table (one simulate_wear run per grid point: seconds on a quiet
    core, minutes on a busy one) and store it in the twin-curve store under a key of every input;
    None when the asset is gone. No session is held during the build."""
    with sessions() as s:
        asset = s.get(Asset, asset_id)
        if asset is None:
            return None
        ctx = asset_context(asset)
        key = table_key(ctx, settings)
        table = stored_table(s, key)
    if table is not None:
        return table
    grid, wear_settings = table_settings(settings)
    table = tabulate_wear_rate(ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, grid, wear_settings)
    with sessions() as s:
        try:
            s.add(TwinCurveRow(key=key, arrays=_to_bytes(table.to_arrays(), key)))
            s.commit()
        except IntegrityError:  # another process stored it first: same inputs, same table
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


def _profiles(loglik_json: list[str | None], depth: np.ndarray, lo: np.ndarray, hi: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """The likelihood rows on one grid: issue 17's profiles (JSON text) where present, on its fixed
    grid, the Gaussian fallback elsewhere, a flat row for records without a depth. Returns the grid,
    the rows and how many rows are profiles and fallbacks."""
    given = {i: json.loads(text) for i, text in enumerate(loglik_json) if text is not None}
    given = {i: g for i, g in given.items() if isinstance(g, dict) and g.get("depth_um") and g.get("value")}
    grid = FALLBACK_GRID_UM
    if given:
        first = np.asarray(next(iter(given.values()))["depth_um"], dtype=float)
        # the profiles' own range, on a uniform grid at least as fine as theirs
        grid = np.linspace(float(first[0]), float(first[-1]), max(2 * first.size, 2))
    rows = np.zeros((depth.size, grid.size))
    fallback = np.isfinite(depth) & np.isfinite(lo) & np.isfinite(hi)
    fallback[list(given)] = False
    rows[fallback] = gaussian_loglik(grid, depth[fallback], np.stack([lo[fallback], hi[fallback]], axis=1))
    for i, g in given.items():
        rows[i] = np.interp(grid, np.asarray(g["depth_um"], float), np.asarray(g["value"], float))
    return grid, rows, len(given), int(fallback.sum())


def _linear(hours: np.ndarray, depth: np.ndarray, lo: np.ndarray, hi: np.ndarray, limit_um: float) -> dict[str, Any]:
    """The data-only line of ``GET .../wear-rate`` over the same records (those with operating
    hours), with a 90 % interval of the hours to the limit from the slope's."""
    ok = np.isfinite(depth) & np.isfinite(lo) & np.isfinite(hi)
    out: dict[str, Any] = {"hours_to_limit": None, "ci90": [None, None],
                           "label": "data-only weighted line through the vibration estimates (as GET .../wear-rate)"}
    if ok.sum() < 2 or np.ptp(hours[ok]) <= 0:
        return out
    slope, se, current = dashboard.line_fit(hours[ok], depth[ok], np.maximum((hi[ok] - lo[ok]) / 3.92, 1e-3))
    remaining = limit_um - current
    if remaining <= 0:
        out.update(hours_to_limit=0.0, ci90=[0.0, 0.0])
    elif slope > 0:
        fast, slow = slope + Z90 * se, slope - Z90 * se
        out.update(hours_to_limit=remaining / slope, ci90=[remaining / fast, remaining / slow if slow > 0 else None])
    return out


def recent_load_factor(table: WearRateTable, hours: np.ndarray, speed_rpm: np.ndarray, torque_nm: np.ndarray,
                       now_hours: float, nominal: tuple[float, float]) -> np.ndarray:
    """The load factor row the prognosis assumes from now on: the recent load spectrum, the records
    of the last RECENT_HOURS weighted by the hours each ran (until the next record or now); the
    nominal point without records."""
    if not hours.size:
        return table.load_factor([nominal[0]], [nominal[1]])[0]
    recent = hours >= now_hours - RECENT_HOURS
    spans = np.diff(np.append(hours, now_hours))[recent]
    weights = spans if spans.sum() > 0 else np.ones(int(recent.sum()))
    return np.average(table.load_factor(speed_rpm[recent], torque_nm[recent]), axis=0, weights=weights)


def recent_load_spread(table: WearRateTable, hours: np.ndarray, speed_rpm: np.ndarray, torque_nm: np.ndarray,
                       now_hours: float) -> float:
    """The standard error (log) of the recent spectrum's mean load factor as a forecast of the
    future's: the time-weighted spread of the recent records' log rho (each averaged over the
    table's depths) over the square root of their effective number. The records' loads are taken
    as independent draws of the load process (a load that drifts or cycles slowly is more uncertain
    than this says). 0 with fewer than two recent records."""
    recent = hours >= now_hours - RECENT_HOURS
    if recent.sum() < 2:
        return 0.0
    spans = np.diff(np.append(hours, now_hours))[recent]
    w = spans if spans.sum() > 0 else np.ones(int(recent.sum()))
    r = np.log(table.load_factor(speed_rpm[recent], torque_nm[recent])).mean(axis=1)
    mean = np.average(r, weights=w)
    var = np.average((r - mean) ** 2, weights=w)
    n_eff = w.sum() ** 2 / (w**2).sum()
    return float(np.sqrt(var / n_eff))


def _keys(s: Session, asset: Asset, table: str) -> tuple[str, str]:
    """The store key of the asset's record arrays and a hash of everything the answer depends on,
    from three aggregates that the indexes answer alone (about a millisecond each for 10,000
    records). The records' key: the table's key (gearbox and settings), the records with operating
    hours (count, last id: a record's hours and given point never change) and their analyses (count,
    last id, last ``created_at``, which every analysis and re-analysis writes anew, in the same row
    as the depth and the profile). The answer's: that, the wear limit and the inspections' change
    history (every create, update and delete appends a row)."""
    records = s.execute(select(func.count(), func.max(Record.id))
                        .where(Record.asset_id == asset.id, Record.operating_hours.is_not(None))).one()
    analyses = s.execute(select(func.count(), func.max(Analysis.id), func.max(Analysis.created_at))
                         .where(Analysis.asset_id == asset.id)).one()
    changes = s.execute(select(func.count(), func.max(InspectionChange.id)).where(InspectionChange.asset_id == asset.id)).one()
    prefix = f"{RECORDS_PREFIX}{asset.id}-"
    digest = hashlib.sha256(repr((RECORDS_VERSION, table, asset.created_at, tuple(records), tuple(analyses))).encode())
    records_key = prefix + digest.hexdigest()[:64 - len(prefix)]  # the store's keys are 64 characters
    text = repr((SUMMARY_VERSION, records_key, asset.wear_limit_um, tuple(changes)))
    return records_key, hashlib.sha256(text.encode()).hexdigest()


def prognosis(s: Session, asset_id: int, monitor: Monitor) -> dict[str, Any] | None:
    """``GET /api/v1/assets/{id}/prognosis`` (contract of issue 24), or None while it is being
    prepared.

    The answer is kept per asset under :func:`_keys`: while the inputs are unchanged a GET is
    that key and one row's lookup, and a new record, analysis or inspection change runs the update
    once (an inspection change alone with the asset's kept record arrays, :func:`asset_records`).
    Without the asset's wear-rate table (a new gearbox or new table settings) the table is
    built in the background, never inside a request, and the answer is None (the route's 202)."""
    asset = get_or_404(s, Asset, asset_id)
    ctx = asset_context(asset)
    key = table_key(ctx, monitor.settings)
    records_key, inputs = _keys(s, asset, key)
    kept = s.get(PrognosisSummary, asset_id)
    if kept is not None and kept.inputs_key == inputs:
        return kept.body
    table = stored_table(s, key)
    if table is None:
        # in the background, in one of the build slots twin curves use (the same CPU)
        monitor.build_in_background(key, lambda: build_table(monitor.sessions, asset_id, monitor.settings))
        return None
    body = _answer(s, asset, ctx, table, asset_records(s, asset_id, ctx, table, records_key))
    if kept is None:
        s.add(PrognosisSummary(asset_id=asset_id, inputs_key=inputs, body=body))
    else:
        kept.inputs_key, kept.body = inputs, body
    try:
        s.commit()
    except IntegrityError:  # a concurrent GET stored its answer first: the same inputs, the same answer
        s.rollback()
    return body


@dataclass(frozen=True, slots=True)
class AssetRecords:
    """The asset's records as the update reads them (those with operating hours, in their order):
    everything the answer needs but the inspections and the wear limit. ``groups`` for the update;
    the vibration depths and their 95 % intervals (um, NaN without) for the linear fit; how many
    records carry a likelihood profile and how many the Gaussian fallback; the first and last
    record times (None without records)."""

    groups: RecordGroups
    depth_um: np.ndarray
    lo_um: np.ndarray
    hi_um: np.ndarray
    profiles: int
    fallbacks: int
    first_at: datetime | None
    last_at: datetime | None

    def to_arrays(self) -> dict[str, np.ndarray]:
        times = [np.str_("" if t is None else t.isoformat()) for t in (self.first_at, self.last_at)]
        return {**{f"groups_{k}": v for k, v in self.groups.to_arrays().items()}, "depth_um": self.depth_um,
                "lo_um": self.lo_um, "hi_um": self.hi_um, "counts": np.array([self.profiles, self.fallbacks]),
                "first_at": times[0], "last_at": times[1]}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> AssetRecords:
        groups = RecordGroups.from_arrays({k.removeprefix("groups_"): v for k, v in arrays.items() if k.startswith("groups_")})
        first, last = (datetime.fromisoformat(str(arrays[k])) if str(arrays[k]) else None for k in ("first_at", "last_at"))
        profiles, fallbacks = (int(x) for x in arrays["counts"])
        return cls(groups, arrays["depth_um"], arrays["lo_um"], arrays["hi_um"], profiles, fallbacks, first, last)


def asset_records(s: Session, asset_id: int, ctx: TwinContext, table: WearRateTable, key: str) -> AssetRecords:
    """The asset's record arrays kept under ``key`` (:func:`_keys`), else read from its records and
    analyses and added to the session under it, in place of the asset's older ones (the caller
    commits). Reading and grouping 10,000 rows is most of an update's time, and an inspection
    change leaves them as they were."""
    kept = _stored(s, key, AssetRecords.from_arrays)
    if kept is not None:
        return kept
    records = _read_records(s, asset_id, ctx, table)
    s.execute(delete(TwinCurveRow).where(TwinCurveRow.key.startswith(f"{RECORDS_PREFIX}{asset_id}-")))
    s.add(TwinCurveRow(key=key, arrays=_to_bytes(records.to_arrays(), key)))
    return records


def _read_records(s: Session, asset_id: int, ctx: TwinContext, table: WearRateTable) -> AssetRecords:
    """The asset's records with operating hours, from one query of the columns the update reads."""
    nominal_rpm, nominal_nm = ctx.op.speed_rpm, ctx.op.torque_nm
    wear = Analysis.payload["wear"]
    # JSON as text: most analyses have neither key, and decoding every null row costs more than the
    # update; plain rows from the connection: the ORM's row processing of 10,000 rows costs as much
    rows = s.connection().execute(
        select(Record.operating_hours, Record.speed_rpm, Record.torque_nm, Analysis.wear_depth_um, Analysis.wear_lo_um,
               Analysis.wear_hi_um, wear["loglik"].as_string(), wear["operating_point"]["torque_nm"].as_float())
        .join(Analysis, Analysis.record_id == Record.id)
        .where(Record.asset_id == asset_id, Record.operating_hours.is_not(None))
        .order_by(Record.operating_hours, Record.id)).all()
    cols = list(zip(*rows)) if rows else [()] * 8

    def column(k: int, default: float = float("nan")) -> np.ndarray:
        values = np.array(cols[k], dtype=float)  # None becomes NaN
        return np.where(np.isnan(values), default, values)

    hours = column(0)
    speed = column(1, nominal_rpm)
    # issue 17's fitted torque, else the record's given torque, else the nominal
    torque = np.where(np.isfinite(column(7)), column(7), column(2, nominal_nm))
    depth, lo, hi = column(3), column(4), column(5)
    grid, loglik, profiles, fallbacks = _profiles(list(cols[6]), depth, lo, hi)
    first_at, last_at = s.execute(select(func.min(Record.recorded_at), func.max(Record.recorded_at))
                                  .where(Record.asset_id == asset_id, Record.operating_hours.is_not(None))).one()
    return AssetRecords(group_records(table, hours, speed, torque, grid, loglik), depth, lo, hi, profiles, fallbacks,
                        first_at, last_at)


def _answer(s: Session, asset: Asset, ctx: TwinContext, table: WearRateTable, records: AssetRecords) -> dict[str, Any]:
    """The update over the asset's records and stored inspections, in the contract's shape."""
    nominal_rpm, nominal_nm = ctx.op.speed_rpm, ctx.op.torque_nm
    groups = records.groups
    hours, speed, torque = groups.record_hours, groups.record_speed_rpm, groups.record_torque_nm
    found = inspections.rows(s, asset.id)
    obs = Observations(groups, np.array([x.operating_hours for x in found], float),
                       np.array([x.max_wear_depth_um for x in found], float),
                       np.array([x.uncertainty_um for x in found], float),
                       np.array([0 if x.member == "driver" else 1 for x in found], dtype=np.intp))
    first_at, last_at = records.first_at, records.last_at
    times = [t for t in (last_at, *[x.inspected_at for x in found]) if t is not None]
    now_hours = float(max(hours.max(initial=0.0), obs.inspection_hours.max(initial=0.0)))
    at = max(times) if times else asset.created_at
    future = recent_load_factor(table, hours, speed, torque, now_hours, (nominal_rpm, nominal_nm))
    calendar_per_hour = 1.0
    if hours.size >= 2 and np.ptp(hours) > 0:
        span = (last_at - first_at).total_seconds() / 3600
        calendar_per_hour = span / float(np.ptp(hours)) if span > 0 else 1.0
    spread = recent_load_spread(table, hours, speed, torque, now_hours)
    result = update(table, obs, now_hours, asset.wear_limit_um, future, future_load_log_sigma=spread)
    h = result.hours_to_limit
    return {
        "method": "twin",
        "wear_rate_scale": _summary(result.wear_rate_scale),
        "bias_um": _summary(result.bias_um),
        "vibration_gain": _summary(result.gain),
        "friction_factor": _summary(result.friction_factor),
        "expected_depth_um": _summary(result.expected_depth_um),
        "hours_to_limit": _summary(h),
        "date_to_limit": {"median": _date(at, h.median, calendar_per_hour),
                          "ci90": [_date(at, h.ci90[0], calendar_per_hour), _date(at, h.ci90[1], calendar_per_hour)]},
        "linear": _linear(hours, records.depth_um, records.lo_um, records.hi_um, asset.wear_limit_um),
        "inputs": {"inspections": len(found), "records": int(hours.size), "likelihood_profiles": records.profiles,
                   "gaussian_fallback": records.fallbacks},
        "wear_limit_um": asset.wear_limit_um,
        "at_operating_hours": now_hours,
        "at": at.isoformat(),
        "expected_depth_ahead_um": [{"hours_ahead": a, **_summary(x)} for a, x in result.depth_ahead_um],
        "calendar_hours_per_operating_hour": calendar_per_hour,
        "future_load_log_sigma": spread,
    }
