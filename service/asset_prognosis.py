"""The asset's twin prognosis: gather its load history, vibration likelihoods and inspections,
hand them to :func:`twin.prognosis.update`, and answer in the shape ``GET .../prognosis`` promises.

Per record: the operating point is the analysis's ``wear.operating_point.torque_nm`` (the load
fitted from the vibration: the mesh harmonics grow with the load as well as with the wear) when
present, else the record's given torque, else the asset's nominal; the speed is the record's given
one or the nominal. The likelihood is the analysis's ``wear.loglik`` profile (the fit's
log-likelihood over a grid of wear depths) when present, else a Gaussian from its ``depth_um`` and
``ci95_um`` (:func:`twin.prognosis.gaussian_loglik`: the fallback for records analysed before it).
Only records with operating hours enter: the wear law runs on operating hours.
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Any, TypeVar

import numpy as np
from sqlalchemy import ColumnElement, delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, InspectionChange, PrognosisSummary, Record, TwinCurveRow
from twin.curves import fingerprint
from twin.prognosis import Observations, RecordGroups, Summary, append_records, gaussian_loglik, group_records, update
from twin.wear import WearSettings
from twin.wear_law import TableGrid, WearRateTable, tabulate_wear_rate

from service.fleet import trends as dashboard
from service.fleet import inspections
from service.curves.keys import asset_context
from service.monitor import Monitor
from service.settings import Settings
from service.heavy import run_in_process
from service.analysis.twin_views import TwinContext
from service.storage import get_or_404

#: The common depth grid of the fallback profiles (um), when no record carries a profile's own grid.
FALLBACK_GRID_UM = np.arange(0.0, 60.0 + 0.25, 0.5)
#: Operating hours of the "recent load spectrum" the prognosis assumes from now on.
RECENT_HOURS = 720.0
#: 90 % two-sided normal quantile, for the linear fit's interval.
Z90 = 1.6448536269514722
#: Retry-After (s) of the 202 while the wear-rate table is built (4-7 s on a quiet core, minutes on a busy one).
PREPARING_RETRY_S = 15
#: Part of every stored answer's key: a change of the answer's shape or of the update makes the
#: stored answers stale.
SUMMARY_VERSION = 4
#: Part of the key of the kept record arrays (:class:`AssetRecords`): a change of what they hold or
#: of how the records are read makes them stale.
RECORDS_VERSION = 3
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
    """What the twin-curve store holds under ``key``, read by ``parse``, or None."""
    return _parsed(s, s.scalar(select(TwinCurveRow).where(TwinCurveRow.key == key)), parse)


def _parsed(s: Session, row: TwinCurveRow | None, parse: Callable[[dict[str, np.ndarray]], T]) -> T | None:
    """A twin-curve store row read by ``parse``, or None (a damaged row is dropped: it is rebuilt)."""
    if row is None:
        return None
    try:
        return parse(_from_bytes(row.arrays, row.key))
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
    # in a process of its own, ended past its budget: a table of a large grid on a busy machine
    # must not hold a build slot for ever
    table = run_in_process(tabulate_wear_rate, ctx.geometry, ctx.pair, ctx.op, ctx.gearbox.lubricant, grid,
                           wear_settings, budget_s=settings.wear_table_budget_s)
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
    return None if hours is None else dashboard.date_after(at, hours * calendar_per_hour)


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


def _records_basis(asset: Asset, table: str) -> str:
    """What the asset's kept record arrays were made on: the table's key (gearbox and settings) and
    the asset (its id may be reused by a new asset). Kept arrays of another basis are rebuilt."""
    return hashlib.sha256(repr((RECORDS_VERSION, table, asset.id, asset.created_at)).encode()).hexdigest()


def _records_prefix(asset_id: int) -> str:
    """The start of the store key of the asset's kept record arrays (:func:`_keys`)."""
    return f"{RECORDS_PREFIX}{asset_id}-"


def _keys(s: Session, asset: Asset, table: str) -> tuple[str, str]:
    """The store key of the asset's record arrays and a hash of everything the answer depends on,
    from three aggregates that the indexes answer alone (about a millisecond each for 10,000
    records). The records' key: their basis (:func:`_records_basis`), the records with operating
    hours (count, last id: a record's hours and given point never change) and their analyses (count,
    last id, last ``created_at``, which every analysis and re-analysis writes anew, in the same row
    as the depth and the profile). The answer's: that, the wear limit and the inspections' change
    history (every create, update and delete appends a row)."""
    records = s.execute(select(func.count(), func.max(Record.id))
                        .where(Record.asset_id == asset.id, Record.operating_hours.is_not(None))).one()
    analyses = s.execute(select(func.count(), func.max(Analysis.id), func.max(Analysis.created_at))
                         .where(Analysis.asset_id == asset.id)).one()
    changes = s.execute(select(func.count(), func.max(InspectionChange.id)).where(InspectionChange.asset_id == asset.id)).one()
    prefix = _records_prefix(asset.id)
    digest = hashlib.sha256(repr((_records_basis(asset, table), tuple(records), tuple(analyses))).encode())
    records_key = prefix + digest.hexdigest()[:64 - len(prefix)]  # the store's keys are 64 characters
    text = repr((SUMMARY_VERSION, records_key, asset.wear_limit_um, tuple(changes)))
    return records_key, hashlib.sha256(text.encode()).hexdigest()


def prognosis(s: Session, asset_id: int, monitor: Monitor, *, start_build: bool = True) -> dict[str, Any] | None:
    """The answer of ``GET /api/v1/assets/{id}/prognosis`` (its schema in :mod:`service.api.prognosis`),
    or None while it is being prepared.

    The answer is kept per asset under :func:`_keys`: while the inputs are unchanged a GET is
    that key and one row's lookup, and a new record, analysis or inspection change runs the update
    once (an inspection change with the asset's kept record arrays, a new record with them and the
    new rows appended, :func:`asset_records`). Without the asset's wear-rate table (a new gearbox or
    new table settings) the table is built in the background, never inside a request, and the
    answer is None (the route's 202). ``start_build=False`` (a page that shows the prognosis when
    there is one): None without starting the build."""
    asset = get_or_404(s, Asset, asset_id)
    ctx = asset_context(asset)
    key = table_key(ctx, monitor.settings)
    records_key, inputs = _keys(s, asset, key)
    kept = s.get(PrognosisSummary, asset_id)
    if kept is not None and kept.inputs_key == inputs:
        return kept.body
    table = stored_table(s, key)
    if table is None:
        if not start_build:
            return None
        # in the background, in one of the build slots twin curves use (the same CPU)
        monitor.build_in_background(key, lambda: build_table(monitor.sessions, asset_id, monitor.settings))
        return None
    body = _answer(s, asset, ctx, table, asset_records(s, asset, ctx, table, records_key, _records_basis(asset, key)))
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
class RowAggregates:
    """Aggregates of a set of the rows the update reads (records with operating hours joined to
    their analyses) that change when one of the rows does: how many (a deletion or a new analysis
    of an old record), the last record and analysis ids (0 without), the last analysis write (a
    re-analysis rewrites ``created_at``) and the first and last recording times (None without)."""

    count: int
    last_record_id: int
    last_analysis_id: int
    last_analysed_at: datetime | None
    first_at: datetime | None
    last_at: datetime | None

    def then(self, later: RowAggregates) -> RowAggregates:
        """The aggregates of these rows and ``later`` ones (records after these, recorded since)."""
        if not self.count or not later.count:
            return later if later.count else self
        assert self.last_analysed_at is not None and later.last_analysed_at is not None
        return RowAggregates(self.count + later.count, later.last_record_id, max(self.last_analysis_id, later.last_analysis_id),
                             max(self.last_analysed_at, later.last_analysed_at), self.first_at, later.last_at)

    def to_arrays(self) -> dict[str, np.ndarray]:
        times = [np.str_("" if t is None else t.isoformat()) for t in (self.last_analysed_at, self.first_at, self.last_at)]
        return {"seen_ids": np.array([self.count, self.last_record_id, self.last_analysis_id]), "seen_times": np.array(times)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> RowAggregates:
        count, record_id, analysis_id = (int(x) for x in arrays["seen_ids"])
        analysed_at, first_at, last_at = (datetime.fromisoformat(str(t)) if str(t) else None for t in arrays["seen_times"])
        return cls(count, record_id, analysis_id, analysed_at, first_at, last_at)


def _aggregates(s: Session, asset_id: int, after_id: int = 0) -> tuple[RowAggregates, RowAggregates]:
    """:class:`RowAggregates` of the asset's rows the update reads, those of records up to
    ``after_id`` and those after it: one pass over the rows (a pass over 10,000 joined rows is
    about 10 ms in SQLite, most of a new record's answer time when it took one pass for each)."""
    # from the analyses' index (ix_analyses_asset_record_created) and each record by its key: the
    # analysis rows hold the payload before created_at, which with stored profiles cost 20 ms more
    later = (Analysis.record_id > after_id).label("later")
    found = {bool(row[0]): RowAggregates(row[1], row[2] or 0, row[3] or 0, row[4], row[5], row[6]) for row in s.execute(
        select(later, func.count(), func.max(Record.id), func.max(Analysis.id), func.max(Analysis.created_at),
               func.min(Record.recorded_at), func.max(Record.recorded_at))
        .select_from(Analysis).join(Record, Record.id == Analysis.record_id)
        .where(Analysis.asset_id == asset_id, Record.operating_hours.is_not(None)).group_by(later))}
    none = RowAggregates(0, 0, 0, None, None, None)
    return found.get(False, none), found.get(True, none)


@dataclass(frozen=True, slots=True)
class AssetRecords:
    """The asset's records as the update reads them (those with operating hours, in their order):
    everything the answer needs but the inspections and the wear limit. ``groups`` for the update;
    the vibration depths and their 95 % intervals (um, NaN without) for the linear fit; how many
    records carry a likelihood profile and how many the Gaussian fallback; ``basis``
    (:func:`_records_basis`) and ``seen``, the aggregates of the rows read, to tell whether rows
    were only appended since."""

    basis: str
    groups: RecordGroups
    depth_um: np.ndarray
    lo_um: np.ndarray
    hi_um: np.ndarray
    profiles: int
    fallbacks: int
    seen: RowAggregates

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"basis": np.str_(self.basis), **{f"groups_{k}": v for k, v in self.groups.to_arrays().items()},
                "depth_um": self.depth_um, "lo_um": self.lo_um, "hi_um": self.hi_um,
                "counts": np.array([self.profiles, self.fallbacks]), **self.seen.to_arrays()}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> AssetRecords:
        groups = RecordGroups.from_arrays({k.removeprefix("groups_"): v for k, v in arrays.items() if k.startswith("groups_")})
        profiles, fallbacks = (int(x) for x in arrays["counts"])
        return cls(str(arrays["basis"]), groups, arrays["depth_um"], arrays["lo_um"], arrays["hi_um"], profiles, fallbacks,
                   RowAggregates.from_arrays(arrays))


def forget_asset(s: Session, asset_id: int) -> None:
    """Remove the asset's kept record arrays (the caller commits): before newer ones are kept, and
    with the asset's deletion (they live in the twin-curve store under a key, not a foreign key, so
    nothing else removes them)."""
    s.execute(delete(TwinCurveRow).where(TwinCurveRow.key.startswith(_records_prefix(asset_id))))


def asset_records(s: Session, asset: Asset, ctx: TwinContext, table: WearRateTable, key: str, basis: str) -> AssetRecords:
    """The asset's record arrays: those kept under ``key`` (:func:`_keys`); else the kept ones with
    the rows appended since, when nothing else changed (:func:`_appended`); else read anew from its
    records and analyses. Added to the session under ``key`` in place of the asset's older ones (the
    caller commits). Reading and grouping 10,000 rows is most of an update's time; an inspection
    change leaves them as they were, and a new record (a day's, in service) adds one row."""
    row = s.scalar(select(TwinCurveRow).where(TwinCurveRow.key.startswith(_records_prefix(asset.id))).order_by(TwinCurveRow.id.desc()).limit(1))
    found = None if row is None else row.key
    kept = _parsed(s, row, AssetRecords.from_arrays)
    if kept is not None and found == key:
        return kept
    records = _appended(s, asset.id, ctx, table, kept) if kept is not None and kept.basis == basis else None
    if records is None:
        records = _read_records(s, asset.id, ctx, table, basis)
    forget_asset(s, asset.id)
    s.add(TwinCurveRow(key=key, arrays=_to_bytes(records.to_arrays(), key)))
    return records


@dataclass(frozen=True, slots=True)
class _Rows:
    """Read rows' columns, in the update's order: hours, speed and torque (the nominal where not
    given, the torque fitted from the vibration first), vibration depth and 95 % interval (um, NaN without), and
    each row's ``wear.loglik`` (None without)."""

    hours: np.ndarray
    speed_rpm: np.ndarray
    torque_nm: np.ndarray
    depth_um: np.ndarray
    lo_um: np.ndarray
    hi_um: np.ndarray
    loglik: list[dict[str, Any] | None]


def _read_rows(s: Session, asset_id: int, ctx: TwinContext, which: ColumnElement[bool]) -> _Rows:
    """The asset's rows with operating hours that ``which`` selects, from one query of the columns
    the update reads."""
    nominal_rpm, nominal_nm = ctx.op.speed_rpm, ctx.op.torque_nm
    # plain rows from the connection: the ORM's row processing of 10,000 rows costs as much as the update
    rows = s.connection().execute(
        select(Record.operating_hours, Record.speed_rpm, Record.torque_nm, Analysis.wear_depth_um, Analysis.wear_lo_um,
               Analysis.wear_hi_um, Analysis.loglik, Analysis.fitted_torque_nm)
        .join(Analysis, Analysis.record_id == Record.id)
        .where(Record.asset_id == asset_id, Record.operating_hours.is_not(None), which)
        .order_by(Record.operating_hours, Record.id)).all()
    cols = list(zip(*rows)) if rows else [()] * 8

    def column(k: int, default: float = float("nan")) -> np.ndarray:
        values = np.array(cols[k], dtype=float)  # None becomes NaN
        return np.where(np.isnan(values), default, values)

    # the torque fitted from the vibration, else the record's given torque, else the nominal
    fitted = column(7)
    torque = np.where(np.isfinite(fitted), fitted, column(2, nominal_nm))
    return _Rows(column(0), column(1, nominal_rpm), torque, column(3), column(4), column(5), list(cols[6]))


def _usable(g: Any) -> bool:
    """A stored profile the update can read: depths increasing and values finite, as many of each
    (else the record enters by the Gaussian fallback of its depth and interval)."""
    if not (isinstance(g, dict) and isinstance(g.get("depth_um"), list) and isinstance(g.get("value"), list)):
        return False
    try:
        depth, value = np.asarray(g["depth_um"], dtype=float), np.asarray(g["value"], dtype=float)
    except (TypeError, ValueError):
        return False
    return (depth.ndim == 1 and depth.size >= 2 and value.shape == depth.shape and bool(np.all(np.isfinite(depth)))
            and bool(np.all(np.isfinite(value))) and bool(np.all(np.diff(depth) > 0)))


def _given_profiles(rows: _Rows) -> dict[int, dict[str, Any]]:
    """The rows' stored likelihood profiles, by row: those the update can read (:func:`_usable`)."""
    given = {i: g for i, g in enumerate(rows.loglik) if g is not None}
    return {i: g for i, g in given.items() if _usable(g)}


def _profile_grid(given: dict[int, dict[str, Any]]) -> np.ndarray:
    """The common depth grid of the likelihood rows: the longest profile's range (its curve reaches
    deepest; a shorter one is flat past its end, as its curve was) on a uniform grid at least as
    fine as its own, FALLBACK_GRID_UM without profiles."""
    if not given:
        return FALLBACK_GRID_UM
    longest = max((np.asarray(g["depth_um"], dtype=float) for g in given.values()), key=lambda d: (d[-1], d.size))
    return np.linspace(float(longest[0]), float(longest[-1]), max(2 * longest.size, 4))


def _profiles(rows: _Rows, given: dict[int, dict[str, Any]], grid: np.ndarray) -> tuple[np.ndarray, int, int]:
    """The likelihood rows on ``grid``: the ``given`` profiles where present, the Gaussian fallback
    elsewhere, a flat row for records without a depth. Returns the rows and how many rows are
    profiles and fallbacks."""
    depth, lo, hi = rows.depth_um, rows.lo_um, rows.hi_um
    out = np.zeros((depth.size, grid.size))
    fallback = np.isfinite(depth) & np.isfinite(lo) & np.isfinite(hi)
    fallback[list(given)] = False
    out[fallback] = gaussian_loglik(grid, depth[fallback], np.stack([lo[fallback], hi[fallback]], axis=1))
    for i, g in given.items():
        out[i] = np.interp(grid, np.asarray(g["depth_um"], float), np.asarray(g["value"], float))
    return out, len(given), int(fallback.sum())


def _read_records(s: Session, asset_id: int, ctx: TwinContext, table: WearRateTable, basis: str) -> AssetRecords:
    """The asset's records with operating hours, read and grouped anew."""
    rows = _read_rows(s, asset_id, ctx, Record.id > 0)
    given = _given_profiles(rows)
    grid = _profile_grid(given)
    loglik, profiles, fallbacks = _profiles(rows, given, grid)
    return AssetRecords(basis, group_records(table, rows.hours, rows.speed_rpm, rows.torque_nm, grid, loglik),
                        rows.depth_um, rows.lo_um, rows.hi_um, profiles, fallbacks, _aggregates(s, asset_id)[1])


def _appended(s: Session, asset_id: int, ctx: TwinContext, table: WearRateTable, kept: AssetRecords) -> AssetRecords | None:
    """``kept`` with the rows added since appended, when that is all that changed: the rows it read
    are as they were (:class:`RowAggregates`: no deletion, re-analysis or late analysis among them),
    and the new rows' records come after its last one (higher ids, operating hours from its last
    on, recorded since its newest, likelihoods on its grid). None otherwise (rebuild): a backfill or
    an out-of-order upload sorts among the kept rows."""
    last = kept.seen.last_record_id
    before, later = _aggregates(s, asset_id, last)
    if before != kept.seen:
        return None
    if not later.count:
        return kept  # the change was elsewhere (a record without hours or not yet analysed)
    groups = kept.groups
    if kept.seen.last_at is not None and later.first_at is not None and later.first_at < kept.seen.last_at:
        return None
    rows = _read_rows(s, asset_id, ctx, Record.id > last)
    if groups.record_hours.size and rows.hours[0] < groups.record_hours[-1]:
        return None
    given = _given_profiles(rows)
    grid = groups.loglik_depth_um if kept.profiles else _profile_grid(given)
    if not np.array_equal(grid, groups.loglik_depth_um) or \
            any(g["depth_um"][-1] > grid[-1] * (1 + 1e-9) for g in given.values()):
        return None  # the longest profile sets the grid of every row
    loglik, profiles, fallbacks = _profiles(rows, given, grid)
    appended = append_records(table, groups, rows.hours, rows.speed_rpm, rows.torque_nm, loglik)
    return AssetRecords(kept.basis, appended, np.concatenate([kept.depth_um, rows.depth_um]),
                        np.concatenate([kept.lo_um, rows.lo_um]), np.concatenate([kept.hi_um, rows.hi_um]),
                        kept.profiles + profiles, kept.fallbacks + fallbacks, kept.seen.then(later))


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
    first_at, last_at = records.seen.first_at, records.seen.last_at
    times = [t for t in (last_at, *[x.inspected_at for x in found]) if t is not None]
    now_hours = float(max(hours.max(initial=0.0), obs.inspection_hours.max(initial=0.0)))
    at = max(times) if times else asset.created_at
    future = recent_load_factor(table, hours, speed, torque, now_hours, (nominal_rpm, nominal_nm))
    calendar_per_hour, consistent = 1.0, None
    if hours.size >= 2 and np.ptp(hours) > 0:
        # at most 24 operating hours a calendar day: a log that ran faster is flagged, taken at 24
        span = (last_at - first_at).total_seconds() / 3600
        calendar_per_hour, consistent = dashboard.calendar_ratio(np.array([0.0, span]),
                                                                 np.array([0.0, float(np.ptp(hours))]))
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
        "operating_hours_consistent": consistent,
        "future_load_log_sigma": spread,
    }
