"""Dashboard queries: metric trends, fleet health, wear rate and the projection to the wear limit.

Bucketed trends read the rollups (hourly ``metric_rollups`` for hour buckets, ``metric_rollups_daily``
for day and week buckets), so their cost grows with the number of hours or days in the range, not
with the number of analyses. An hour with a single analysis has no hourly rollup (it would copy the
analysis: ``service.records.derived``); its bucket is that analysis's value. In a bucket, ``value`` is the mean (or min or
max, ``agg``) of the metric, and ``lo``/``hi`` the lowest lower and highest upper interval bound (for
metrics without an interval: the smallest and largest value): the band holds every record's interval.
Bucketed ranges are whole hours (UTC); day and week buckets start at 00:00 UTC, weeks on Mondays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from typing import Any

import numpy as np
from sqlalchemy import ColumnElement, LargeBinary, func, select, type_coerce
from sqlalchemy.orm import Session

from db.compact import decode_metrics
from db.models import Analysis, Asset, AssetLatest, DailyRollup, MetricRollup, Record
from dsp.states import FLEET_ORDER, NO_MODEL

from service.storage import get_or_404
from service.errors import ServiceError
from service.fleet.hierarchy import check_path, in_subtree


def hour_of(t: datetime) -> int:
    """Whole hours since the Unix epoch (the rollup bucket of ``t``)."""
    return math.floor(t.timestamp() / 3600)

BUCKET_HOURS = {"hour": 1, "day": 24, "week": 168}
AGGREGATES = ("mean", "min", "max")
#: 1970-01-01 was a Thursday: shifting by 3 days makes week buckets start on Mondays.
_WEEK_SHIFT_H = 72
MAX_POINTS = 100_000
EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


def known_metrics(s: Session, asset_id: int) -> list[str]:
    rows = s.scalars(select(DailyRollup.metric).where(DailyRollup.asset_id == asset_id).distinct())
    return sorted(rows)


def trend(s: Session, asset_id: int, metric: str, start: datetime | None = None, end: datetime | None = None,
          bucket: str | None = None, agg: str = "mean") -> dict[str, Any]:
    """``{"metric", "points": [{"t", "value", "lo", "hi"}]}`` (``n`` too, per bucket)."""
    get_or_404(s, Asset, asset_id)
    if bucket is not None and bucket not in BUCKET_HOURS:
        raise ServiceError(f"bucket={bucket!r}: choose one of {', '.join(BUCKET_HOURS)} (or none for every record)")
    if agg not in AGGREGATES:
        raise ServiceError(f"agg={agg!r}: choose one of {', '.join(AGGREGATES)}")
    end = end or datetime.now(timezone.utc)
    if start is not None and start > end:
        raise ServiceError(f"from={start.isoformat()} is after to={end.isoformat()}")
    base: dict[str, Any] = {"metric": metric, "bucket": bucket, "agg": agg if bucket else None}
    known = known_metrics(s, asset_id)
    if known and metric not in known:
        raise ServiceError(f"metric={metric!r} is not recorded for this asset; metrics: {', '.join(known)}")
    if bucket is None:
        return base | {"points": _raw_points(s, asset_id, metric, start, end)}
    return base | {"points": _bucket_points(s, asset_id, metric, start, end, BUCKET_HOURS[bucket], agg)}


def _raw_points(s: Session, asset_id: int, metric: str, start: datetime | None, end: datetime) -> list[dict[str, Any]]:
    return raw_series(s, asset_id, (metric,), start, end)[metric]


def raw_series(s: Session, asset_id: int, metrics: tuple[str, ...], start: datetime | None = None,
               end: datetime | None = None) -> dict[str, list[dict[str, Any]]]:
    """Every record's point of each of ``metrics`` (as in :func:`trend` without buckets), in one
    pass over the analyses: a page with several trends decodes each analysis's metrics once."""
    q = select(Analysis.recorded_at, Analysis.metrics, Analysis.record_id).where(Analysis.asset_id == asset_id)
    if end is not None:
        q = q.where(Analysis.recorded_at <= end)
    if start is not None:
        q = q.where(Analysis.recorded_at >= start)
    out: dict[str, list[dict[str, Any]]] = {m: [] for m in metrics}
    for t, values, record_id in s.execute(q.order_by(Analysis.recorded_at).limit(MAX_POINTS)):
        when = t.isoformat()
        for metric, points in out.items():
            v = (values or {}).get(metric)
            if v is not None:
                points.append({"t": when, "value": v[0], "lo": v[1], "hi": v[2], "record_id": record_id})
    return out


def _bucket_points(s: Session, asset_id: int, metric: str, start: datetime | None, end: datetime, width_h: int,
                   agg: str) -> list[dict[str, Any]]:
    # hour buckets read the hourly rollups, day and week buckets the daily ones
    if width_h == 1:
        r, unit, first, last, width, shift = MetricRollup, MetricRollup.hour, hour_of, hour_of, 1, 0
    else:
        r, unit, width = DailyRollup, DailyRollup.day, width_h // 24
        first = last = lambda t: hour_of(t) // 24  # noqa: E731
        shift = _WEEK_SHIFT_H // 24 if width_h == BUCKET_HOURS["week"] else 0
    if width_h == 1:
        return _hour_points(s, asset_id, metric, start, end, agg)
    # floor division (SQLAlchemy 2 renders // as integer division on SQLite and PostgreSQL)
    key = ((unit + shift) // width).label("b")
    q = select(key, func.sum(r.n), func.sum(r.total), func.min(r.vmin), func.max(r.vmax), func.min(r.lo),
               func.max(r.hi)).where(r.asset_id == asset_id, r.metric == metric, unit <= last(end))
    if start is not None:
        q = q.where(unit >= first(start))
    points = []
    step_h = 1 if width_h == 1 else 24
    for b, n, total, vmin, vmax, lo, hi in s.execute(q.group_by(key).order_by(key)):
        value = total / n if agg == "mean" else (vmin if agg == "min" else vmax)
        t = EPOCH + timedelta(hours=(int(b) * width - shift) * step_h)
        points.append({"t": t.isoformat(), "value": value, "lo": lo, "hi": hi, "n": int(n)})
    return points


def _hour_points(s: Session, asset_id: int, metric: str, start: datetime | None, end: datetime,
                 agg: str) -> list[dict[str, Any]]:
    """Hour buckets: the hourly rollups of the hours with several analyses, the lone analysis's
    metric in the others (its compact metrics decoded only there)."""
    r = MetricRollup
    q = select(r.hour, r.n, r.total, r.vmin, r.vmax, r.lo, r.hi).where(r.asset_id == asset_id, r.metric == metric,
                                                                        r.hour <= hour_of(end))
    a = select(Analysis.recorded_at, type_coerce(Analysis.metrics, LargeBinary)).where(
        Analysis.asset_id == asset_id, Analysis.recorded_at < EPOCH + timedelta(hours=hour_of(end) + 1))
    if start is not None:
        q = q.where(r.hour >= hour_of(start))
        a = a.where(Analysis.recorded_at >= EPOCH + timedelta(hours=hour_of(start)))
    buckets = {int(h): (int(n), total, vmin, vmax, lo, hi) for h, n, total, vmin, vmax, lo, hi in s.execute(q)}
    lone: dict[int, bytes | None] = {}
    for t, data in s.execute(a):
        h = hour_of(t)
        lone[h] = None if h in lone else data  # a second analysis: the hour is rolled up
    for h, data in lone.items():
        v = None if data is None else decode_metrics(data).get(metric)
        if v is not None:
            buckets[h] = (1, v[0], v[0], v[0], v[1], v[2])
    points = []
    for h in sorted(buckets):
        n, total, vmin, vmax, lo, hi = buckets[h]
        value = total / n if agg == "mean" else (vmin if agg == "min" else vmax)
        points.append({"t": (EPOCH + timedelta(hours=h)).isoformat(), "value": value, "lo": lo, "hi": hi, "n": n})
    return points


def latest_analyses(s: Session, asset_ids: list[int] | None = None) -> dict[int, Analysis]:
    """The newest analysis (by recording time) of each asset, from the ``asset_latest`` pointers."""
    q = select(Analysis).join(AssetLatest, AssetLatest.analysis_id == Analysis.id)
    if asset_ids is not None:
        q = q.where(AssetLatest.asset_id.in_(asset_ids))
    return {row.asset_id: row for row in s.scalars(q)}


@dataclass(frozen=True, slots=True)
class Latest:
    """The columns of an asset's newest analysis that fleet views need (not its payload)."""

    analysis_id: int
    record_id: int
    state: str | None
    wear_depth_um: float | None
    wear_lo_um: float | None
    wear_hi_um: float | None
    recorded_at: datetime


def latest_states(s: Session) -> dict[int, Latest]:
    """Per asset, the summary of its newest analysis: one row per asset, no JSON decoded."""
    a = Analysis
    rows = s.execute(select(a.asset_id, a.id, a.record_id, a.state, a.wear_depth_um, a.wear_lo_um, a.wear_hi_um,
                            a.recorded_at).join(AssetLatest, AssetLatest.analysis_id == a.id))
    return {r[0]: Latest(*r[1:]) for r in rows}


def state_of(row: Analysis | Latest | None) -> str:
    """The wear state of an asset's latest analysis ('no data' without one)."""
    if row is None:
        return "no data"
    return row.state or NO_MODEL


#: Severity of each state for sorting, worst highest (dsp.states.FLEET_ORDER).
STATE_ORDER = {state: len(FLEET_ORDER) - i for i, state in enumerate(FLEET_ORDER)}


def informative_estimates(s: Session, asset_ids: list[int]) -> dict[int, dict[str, Any]]:
    """Per asset, its newest analysis with a wear depth: ``depth_um``, ``ci95_um``, ``state`` (its
    band), ``state_probability`` and when (``recorded_at``, ``record_id``). A record without a
    depth (no_model, a speed mismatch, unexplained) says nothing of the wear, so the estimate
    before it still stands."""
    if not asset_ids:
        return {}
    a = Analysis
    newest = (select(a.asset_id, func.max(a.recorded_at).label("t"))
              .where(a.asset_id.in_(asset_ids), a.wear_depth_um.is_not(None)).group_by(a.asset_id).subquery())
    rows = s.execute(select(a.asset_id, a.id, a.record_id, a.state, a.wear_depth_um, a.wear_lo_um, a.wear_hi_um,
                            a.recorded_at, a.state_probability, a.p_over_limit)
                     .join(newest, (newest.c.asset_id == a.asset_id) & (newest.c.t == a.recorded_at))
                     .where(a.wear_depth_um.is_not(None)).order_by(a.id))
    return {r[0]: estimate_of(*r[1:]) for r in rows}  # two at one time: the later analysis


def estimate_of(analysis_id: int, record_id: int, state: str | None, depth: float, lo: float, hi: float,
                recorded_at: datetime, probability: float | None, p_over_limit: float | None) -> dict[str, Any]:
    return {"analysis_id": analysis_id, "record_id": record_id, "state": state or NO_MODEL, "depth_um": depth,
            "ci95_um": [lo, hi], "state_probability": probability, "p_over_limit": p_over_limit,
            "recorded_at": recorded_at.isoformat()}


def fleet_health(s: Session, path: str | None = None, within: ColumnElement[bool] | None = None) -> dict[str, Any]:
    """``{"assets": [...], "counts": {state: n}}``, worst first; ``path``: only that subtree;
    ``within``: only the assets the caller may see.

    Each asset: ``state``, ``wear_depth_um``, ``wear_ci95_um``, ``state_probability`` and
    ``p_over_limit`` of its latest informative estimate (its newest record with a depth;
    ``estimate`` says which and when: ``record_id``, ``recorded_at``),
    and beside it its latest record's own ``latest_state``; ``latest_flag`` names that state when
    the latest record has no depth (no_model, unexplained), so one odd record is flagged on the
    row instead of blanking the asset's wear."""
    a, latest = Analysis, AssetLatest
    # one pass over the assets with their latest analysis's columns, as plain rows (no ORM objects:
    # a 1,000-asset fleet page spent a fifth of its time building them)
    q = (select(Asset.id, Asset.name, Asset.tags, Asset.path, latest.asset_id, a.id, a.record_id, a.state,
                a.wear_depth_um, a.wear_lo_um, a.wear_hi_um, a.recorded_at, a.state_probability, a.p_over_limit)
         .outerjoin(latest, latest.asset_id == Asset.id).outerjoin(a, a.id == latest.analysis_id).order_by(Asset.id))
    if path is not None:
        q = q.where(in_subtree(Asset.path, check_path(path)))
    if within is not None:
        q = q.where(within)
    rows = s.connection().execute(q).all()
    # the estimate before an odd latest record: looked up only for the assets that have one
    odd = [r[0] for r in rows if r[4] is not None and r[11] is not None and r[8] is None]
    earlier = informative_estimates(s, odd)
    items = []
    for asset_id, name, tags, asset_path, has_latest, aid, rid, state, depth, lo, hi, recorded_at, prob, over in rows:
        if has_latest is None or recorded_at is None:
            own, estimate, last = "no data", None, None
        else:
            own, last = state or NO_MODEL, recorded_at.isoformat()
            estimate = estimate_of(aid, rid, state, depth, lo, hi, recorded_at, prob, over) if depth is not None \
                else earlier.get(asset_id)
        shown = estimate or {}
        items.append({
            "id": asset_id, "name": name, "path": asset_path, "state": shown.get("state", own),
            "wear_depth_um": shown.get("depth_um"), "wear_ci95_um": shown.get("ci95_um"),
            "state_probability": shown.get("state_probability"), "p_over_limit": shown.get("p_over_limit"),
            # which record the wear shown is of (the depth and band are the row's own fields)
            "estimate": None if estimate is None else {"record_id": estimate["record_id"],
                                                       "recorded_at": estimate["recorded_at"]},
            "latest_state": own,
            "latest_flag": own if has_latest is not None and recorded_at is not None and depth is None else None,
            "last_record_at": last, "tags": tags or [],
        })
    items.sort(key=lambda x: (-STATE_ORDER.get(x["state"], 0), -(x["wear_depth_um"] or 0.0), x["name"]))
    counts = {state: 0 for state in FLEET_ORDER}
    for x in items:
        counts[x["state"]] = counts.get(x["state"], 0) + 1
    return {"assets": items, "counts": counts}


def line_fit(x: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> tuple[float, float, float]:
    """(slope, its standard error, the line at the last x) of the weighted least-squares line
    (weights 1/sigma^2; x spans more than one value)."""
    w = 1 / sigma**2
    xm = np.sum(w * x) / np.sum(w)
    ym = np.sum(w * y) / np.sum(w)
    sxx = np.sum(w * (x - xm) ** 2)
    slope = float(np.sum(w * (x - xm) * (y - ym)) / sxx)
    resid = y - (ym + slope * (x - xm))
    dof = max(len(x) - 2, 1)
    # scale by the fit's own scatter when it exceeds the error bars (as in the wear fit)
    scale = max(1.0, float(np.sum(w * resid**2)) / dof)
    return slope, math.sqrt(scale / sxx), float(ym + slope * (x[-1] - xm))


def wear_rate(s: Session, asset_id: int, limit_um: float | None = None) -> dict[str, Any]:
    """Weighted least-squares line through the wear estimates (weights from their intervals) against
    operating hours where every record has them, else against calendar hours; the projected hours
    until the wear limit, with a 95 % interval from the slope's."""
    asset = get_or_404(s, Asset, asset_id)
    limit = asset.wear_limit_um if limit_um is None else limit_um
    if not (math.isfinite(limit) and limit > 0):
        raise ServiceError(f"limit_um={limit!r} must be > 0")
    rows = s.execute(select(Analysis.recorded_at, Analysis.wear_depth_um, Analysis.wear_lo_um, Analysis.wear_hi_um,
                            Record.operating_hours).join(Record, Record.id == Analysis.record_id)
                     .where(Analysis.asset_id == asset_id, Analysis.wear_depth_um.is_not(None))
                     .order_by(Analysis.recorded_at)).all()
    out: dict[str, Any] = {"asset_id": asset_id, "wear_limit_um": limit, "points": len(rows), "basis": None,
                           "rate_um_per_hour": None, "rate_ci95": None, "current_depth_um": None,
                           "hours_to_limit": None, "hours_to_limit_ci95": None, "calendar_hours_to_limit": None,
                           "date_to_limit": None, "date_to_limit_ci95": None, "date_to_limit_reason": None,
                           "overdue": False, "operating_hours_consistent": None}
    if len(rows) < 2:
        out["note"] = "needs at least two wear estimates"
        return out
    use_op = all(r[4] is not None for r in rows)
    if use_op:
        x = np.array([r[4] for r in rows], float)
    else:
        t0 = rows[0][0]
        x = np.array([(r[0] - t0).total_seconds() / 3600 for r in rows])
    y = np.array([r[1] for r in rows], float)
    sigma = np.maximum(np.array([(r[3] - r[2]) / 3.92 for r in rows], float), 1e-3)
    if np.ptp(x) <= 0:
        out["note"] = "all wear estimates are at the same hour"
        return out
    slope, se, current = line_fit(x, y, sigma)
    out.update(basis="operating_hours" if use_op else "calendar_hours", rate_um_per_hour=float(slope),
               rate_ci95=[float(slope - 1.96 * se), float(slope + 1.96 * se)], current_depth_um=current,
               at_hours=float(x[-1]), fit_start_depth_um=float(current + slope * (x[0] - x[-1])),
               fit_start_at=rows[0][0].isoformat(), fit_end_at=rows[-1][0].isoformat(),
               fit_line=fit_line([r[0] for r in rows], x, current, slope))
    remaining = limit - current
    fast, slow = slope + 1.96 * se, slope - 1.96 * se
    if remaining <= 0:
        out.update(hours_to_limit=0.0, hours_to_limit_ci95=[0.0, 0.0])
    elif slope > 0:
        out.update(hours_to_limit=float(remaining / slope),
                   hours_to_limit_ci95=[float(remaining / fast), float(remaining / slow) if slow > 0 else None])
    else:
        out["note"] = "no wear progression measurable: the wear rate is not above zero"
    if out["hours_to_limit"] is None:
        return out
    # calendar time to the limit, at the records' own ratio of calendar to operating hours, at most
    # 24 operating hours a calendar day (a log that ran faster contradicts the calendar)
    t_h = np.array([(r[0] - rows[0][0]).total_seconds() / 3600 for r in rows])
    ratio, consistent = (1.0, None) if not use_op else calendar_ratio(t_h, x)
    out["operating_hours_consistent"] = consistent
    if consistent is False:
        i = int(np.argmax(np.diff(x) - np.diff(t_h)))  # the interval that ran fastest
        out["note"] = (f"the records log more than 24 operating hours a calendar day ({np.diff(x)[i]:.0f} h in "
                       f"{np.diff(t_h)[i]:.0f} calendar hours after {rows[i][0]:%Y-%m-%d %H:%M}): the dates "
                       "assume at most 24 operating hours a day")
    last = rows[-1][0] if rows[-1][0].tzinfo else rows[-1][0].replace(tzinfo=timezone.utc)
    if remaining > 0:
        out["calendar_hours_to_limit"] = out["hours_to_limit"] * ratio
        ahead = [out["hours_to_limit"], *out["hours_to_limit_ci95"]]
    elif slope > 0:
        # past the limit already: the line crossed it this long before the last estimate (the slow
        # end of the slope's interval crossed earlier; a slope that may be 0 leaves that end open)
        ahead = [remaining / slope, remaining / slow if slow > 0 else None, remaining / fast]
    else:
        return out
    def date_of(h: float | None) -> str | None:
        """The date ``h`` operating hours after the last estimate: within the records' hours, at
        the records' own calendar times (where the line crossed the limit, for a past date)."""
        if h is None:
            return None
        at = x[-1] + h
        if h < 0 and at >= x[0] and np.all(np.diff(x) >= 0):
            return date_after(rows[0][0] if rows[0][0].tzinfo else rows[0][0].replace(tzinfo=timezone.utc),
                              float(np.interp(at, x, t_h)))
        return date_after(last, h * ratio)

    dates = [date_of(h) for h in ahead]
    out["date_to_limit"], out["date_to_limit_ci95"] = dates[0], dates[1:]
    if remaining > 0 and (dates[0] is None or None in dates[1:]):
        out["date_to_limit_reason"] = BEYOND_HORIZON
    out["overdue"] = dates[0] is not None and datetime.fromisoformat(dates[0]) <= datetime.now(timezone.utc)
    return out


def calendar_ratio(calendar_h: np.ndarray, operating_h: np.ndarray) -> tuple[float, bool]:
    """Calendar hours per operating hour over a run (the records' calendar and operating hours, in
    their order), and whether the run is consistent: between no two records more operating hours
    than calendar hours (at most 24 a day; a minute's slack for clocks). The ratio is at least 1:
    an inconsistent run is dated as if the machine ran all the time."""
    d_cal, d_op = np.diff(calendar_h), np.diff(operating_h)
    consistent = bool(np.all(d_op <= d_cal * 1.001 + 1 / 60))
    op_span = float(np.ptp(operating_h)) if operating_h.size else 0.0
    if op_span <= 0:
        return 1.0, consistent
    return max(1.0, float(np.ptp(calendar_h)) / op_span), consistent


#: Points of the fitted line a chart draws (the fit's value at evenly spaced estimates).
FIT_LINE_POINTS = 200


def fit_line(times: list[datetime], x: np.ndarray, current: float, slope: float) -> list[dict[str, Any]]:
    """The fitted line at the estimates' own times, ``[{"t", "depth_um"}]``: a line in operating
    hours is straight on the calendar axis only where the machine ran steadily, so a chart draws it
    through these points (at most :data:`FIT_LINE_POINTS`, both ends among them)."""
    idx = np.unique(np.linspace(0, len(times) - 1, min(len(times), FIT_LINE_POINTS)).round().astype(int))
    return [{"t": times[i].isoformat(), "depth_um": float(current + slope * (x[i] - x[-1]))} for i in idx]


def fit_points(rate: dict[str, Any]) -> list[tuple[datetime, float]]:
    """The fitted line of a :func:`wear_rate` answer as (time, depth) points to draw on a calendar
    axis: through the fit's values at the estimates' own times where the answer gives them (a fit
    in operating hours bends on the calendar axis where the machine stood), else straight from its
    start to its end."""
    if rate.get("fit_line"):
        return [(datetime.fromisoformat(p["t"]), p["depth_um"]) for p in rate["fit_line"]]
    return [(datetime.fromisoformat(rate["fit_start_at"]), rate["fit_start_depth_um"]),
            (datetime.fromisoformat(rate["fit_end_at"]), rate["current_depth_um"])]


#: The last date a projection names: a datetime ends with year 9999, and a wear line that slow
#: reaches its limit never in the gearbox's life.
HORIZON = datetime(9999, 12, 31, 23, 59, 59, tzinfo=timezone.utc)
BEYOND_HORIZON = "beyond 9999-12-31"


def date_after(at: datetime, hours: float) -> str | None:
    """``at`` plus ``hours`` (ISO 8601), or None past :data:`HORIZON`."""
    if not math.isfinite(hours) or hours * 3600 > (HORIZON - at).total_seconds():
        return None
    return (at + timedelta(hours=hours)).isoformat()
