"""Data derived from the analyses of an asset: its hourly and daily metric rollups and its latest
analysis, folded in per analysis and rebuilt whole after analyses were replaced or deleted.

An hourly rollup is kept only for an hour with two or more analyses of the asset: at the usual one
record an hour it would copy the analysis row, metric by metric (some 20 rows per record); hour
trends read a lone analysis's metrics instead (``service.fleet.trends``)."""

from __future__ import annotations

from datetime import datetime, timedelta
from functools import lru_cache
from typing import Any

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from db.models import Analysis, AssetLatest, DailyRollup, MetricRollup

from service.fleet import sparklines
from service.fleet.trends import EPOCH, hour_of
from service.storage import insert_of


@lru_cache(maxsize=None)
def _upserts(dialect: str) -> dict[type, Any]:
    """The statements that fold one analysis into the derived tables, per dialect: built once,
    since every upload runs them (their parameters are the rows)."""
    insert = insert_of(dialect)
    least, greatest = (func.min, func.max) if dialect == "sqlite" else (func.least, func.greatest)
    out: dict[type, Any] = {}
    for table, key in ((MetricRollup, "hour"), (DailyRollup, "day")):
        stmt = insert(table)
        ex, t = stmt.excluded, table.__table__.c
        out[table] = stmt.on_conflict_do_update(index_elements=[t.asset_id, t.metric, t[key]], set_={
            "n": t.n + ex.n, "total": t.total + ex.total, "vmin": least(t.vmin, ex.vmin),
            "vmax": greatest(t.vmax, ex.vmax), "lo": least(t.lo, ex.lo), "hi": greatest(t.hi, ex.hi)})
    stmt = insert(AssetLatest)
    t, ex = AssetLatest.__table__.c, stmt.excluded
    out[AssetLatest] = stmt.on_conflict_do_update(
        index_elements=[t.asset_id], set_={"analysis_id": ex.analysis_id, "recorded_at": ex.recorded_at, "hour": ex.hour},
        where=ex.recorded_at >= t.recorded_at)
    return out


def add_derived(s: Session, row: Analysis) -> None:
    """Fold a new analysis into the hourly and daily rollups and the asset's latest analysis."""
    upserts = _upserts(s.get_bind().dialect.name)
    hour = hour_of(row.recorded_at)
    base = [{"asset_id": row.asset_id, "metric": name, "n": 1, "total": v, "vmin": v, "vmax": v, "lo": lo, "hi": hi}
            for name, (v, lo, hi) in sorted(row.metrics.items())]
    if base:
        _add_hourly(s, row, hour, upserts[MetricRollup], base)
        s.execute(upserts[DailyRollup], [r | {"day": hour // 24} for r in base])
    s.execute(upserts[AssetLatest], {"asset_id": row.asset_id, "analysis_id": row.id, "recorded_at": row.recorded_at,
                                     "hour": hour})
    sparklines.refresh(s, row.asset_id)


def _add_hourly(s: Session, row: Analysis, hour: int, upsert: Any, base: list[dict[str, Any]]) -> None:
    """The hour's rollup: none for its first analysis, made from both at its second, folded in after."""
    start = EPOCH + timedelta(hours=hour)
    others = s.execute(select(Analysis.id, Analysis.metrics).where(
        Analysis.asset_id == row.asset_id, Analysis.recorded_at >= start, Analysis.recorded_at < start + timedelta(hours=1),
        Analysis.id != row.id).limit(2)).all()
    if not others:
        return
    if len(others) >= 2:  # rolled up already
        s.execute(upsert, [r | {"hour": hour} for r in base])
        return
    acc: dict[tuple[str, int], list[float]] = {}
    for metrics in (others[0][1], row.metrics):
        for name, (v, lo, hi) in (metrics or {}).items():
            _fold(acc, (name, hour), [1, v, v, v, lo, hi])
    s.execute(upsert, [{"asset_id": row.asset_id, "metric": name, "hour": h, "n": a[0], "total": a[1], "vmin": a[2],
                        "vmax": a[3], "lo": a[4], "hi": a[5]} for (name, h), a in acc.items()])


def rebuild_derived(s: Session, asset_id: int) -> None:
    """Recompute the asset's rollups and latest analysis from its analyses (after analyses were
    replaced or deleted)."""
    for table in (MetricRollup, DailyRollup, AssetLatest):
        s.execute(delete(table).where(table.asset_id == asset_id))
    hourly: dict[tuple[str, int], list[float]] = {}
    per_hour: dict[int, int] = {}
    latest: tuple[datetime, int] | None = None
    for aid, t, metrics in s.execute(select(Analysis.id, Analysis.recorded_at, Analysis.metrics)
                                     .where(Analysis.asset_id == asset_id)):
        if latest is None or (t, aid) > latest:
            latest = (t, aid)
        hour = hour_of(t)
        per_hour[hour] = per_hour.get(hour, 0) + 1
        for name, (v, lo, hi) in (metrics or {}).items():
            _fold(hourly, (name, hour), [1, v, v, v, lo, hi])
    daily: dict[tuple[str, int], list[float]] = {}
    for (name, hour), a in hourly.items():
        _fold(daily, (name, hour // 24), list(a))
    dense = {k: a for k, a in hourly.items() if per_hour[k[1]] >= 2}
    for table, key, acc in ((MetricRollup, "hour", dense), (DailyRollup, "day", daily)):
        rows = [{"asset_id": asset_id, "metric": name, key: when, "n": a[0], "total": a[1], "vmin": a[2], "vmax": a[3],
                 "lo": a[4], "hi": a[5]} for (name, when), a in acc.items()]
        for i in range(0, len(rows), 5000):
            s.execute(table.__table__.insert(), rows[i:i + 5000])
    if latest is not None:
        s.add(AssetLatest(asset_id=asset_id, analysis_id=latest[1], recorded_at=latest[0], hour=hour_of(latest[0])))
        s.flush()
        sparklines.refresh(s, asset_id)


def _fold(acc: dict[tuple[str, int], list[float]], key: tuple[str, int], new: list[float]) -> None:
    """Fold one bucket's [n, total, min, max, lo, hi] into ``acc``."""
    a = acc.get(key)
    if a is None:
        acc[key] = new
        return
    a[0] += new[0]
    a[1] += new[1]
    a[2], a[3], a[4], a[5] = min(a[2], new[2]), max(a[3], new[3]), min(a[4], new[4]), max(a[5], new[5])
