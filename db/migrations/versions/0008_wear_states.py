"""stored analyses in the wear-state vocabulary (healthy|mild|moderate|severe|uninformative|unexplained|no_model)

The states before: a band, "local fault suspected" (a depth given but not to be read as wear) and
no wear object at all (shown as "unknown"). Now: "local fault suspected" is ``unexplained`` with
``reason_code: local_fault`` and no depth; no wear object is ``no_model`` with ``no_mesh`` (the
mesh was not found) or ``no_curve``; a band whose 95 % interval spans more than one band (by the
asset's thresholds) is ``uninformative``. ``wear.wear_state`` equals ``state``. The wear-depth
rollups of the assets whose depths went are rebuilt from the analyses (no depth, no point).

The rules are written out here rather than imported: a migration must keep doing what it did when
the code moves on. Downgrade: no_model and unexplained rows lose their wear object (the code before
has no state without a depth), uninformative ones get their band back.

Revision ID: 0008
Revises: 0007
"""
from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import Any

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

BANDS = ("healthy", "mild", "moderate", "severe")
CHUNK = 500

analyses = sa.table(
    "analyses", sa.column("id", sa.Integer), sa.column("asset_id", sa.Integer), sa.column("payload", sa.JSON),
    sa.column("metrics", sa.JSON), sa.column("state", sa.String), sa.column("wear_depth_um", sa.Float),
    sa.column("wear_lo_um", sa.Float), sa.column("wear_hi_um", sa.Float), sa.column("calibrated", sa.Boolean),
    sa.column("recorded_at", sa.DateTime))
assets = sa.table("assets", sa.column("id", sa.Integer), sa.column("thresholds_um", sa.JSON))


def _band(depth: float, thresholds: list[float]) -> str:
    return BANDS[sum(depth >= t for t in thresholds)]


def _no_depth(state: str, code: str, reason: str) -> dict[str, Any]:
    return {"depth_um": None, "ci95_um": None, "state": state, "wear_state": state, "reason_code": code,
            "reason": reason}


def _upgraded(payload: dict[str, Any], thresholds: list[float]) -> dict[str, Any] | None:
    """The new wear object of a stored payload (None: unchanged)."""
    wear = payload.get("wear")
    if wear is None:
        mesh = payload.get("mesh") or {}
        if mesh.get("teeth") is None:
            return None  # no gear model: no wear object, as now
        if not mesh.get("found"):
            return _no_depth("no_model", "no_mesh", "the modelled gear mesh is not in the record: check the tooth "
                             "count, the speed and the sensor")
        return _no_depth("no_model", "no_curve", "no twin curve for this record")
    if "reason_code" in wear:
        return None  # written by the new code already
    if wear.get("state") == "local fault suspected":
        fm4 = (payload.get("indicators") or {}).get("fm4")
        what = "" if fm4 is None else f": FM4 = {fm4:.2f} > 8.0"
        return _no_depth("unexplained", "local_fault", f"local fault suspected{what} (an impulsive residual, like a "
                         "cracked or broken tooth); distributed wear does not explain it")
    lo, hi = wear["ci95_um"]
    state = "uninformative" if _band(lo, thresholds) != _band(hi, thresholds) else _band(wear["depth_um"], thresholds)
    return {**wear, "state": state, "wear_state": state, "reason_code": None, "reason": None}


def _downgraded(payload: dict[str, Any], thresholds: list[float]) -> tuple[dict[str, Any] | None, bool]:
    """(the old wear object, whether it changed)."""
    wear = payload.get("wear")
    if wear is None or "reason_code" not in wear:
        return wear, False
    if wear.get("depth_um") is None:
        return None, True
    band = _band(wear["depth_um"], thresholds)
    old = {k: v for k, v in wear.items() if k not in ("reason_code", "reason")}
    return {**old, "state": band, "wear_state": band}, True


def _rewrite(rule) -> None:
    conn = op.get_bind()
    thresholds = {i: list(t or [5.0, 10.0, 20.0]) for i, t in conn.execute(sa.select(assets.c.id, assets.c.thresholds_um))}
    changed_assets: set[int] = set()
    last = 0
    while True:
        rows = conn.execute(sa.select(analyses.c.id, analyses.c.asset_id, analyses.c.payload, analyses.c.metrics)
                            .where(analyses.c.id > last).order_by(analyses.c.id).limit(CHUNK)).all()
        if not rows:
            break
        for row_id, asset_id, payload, metrics in rows:
            last = row_id
            payload = dict(payload or {})
            wear, changed = rule(payload, thresholds.get(asset_id, [5.0, 10.0, 20.0]))
            if not changed:
                continue
            payload["wear"] = wear
            metrics = dict(metrics or {})
            depth = None if wear is None else wear.get("depth_um")
            if depth is None and metrics.pop("wear_depth_um", None) is not None:
                changed_assets.add(asset_id)
            conn.execute(analyses.update().where(analyses.c.id == row_id).values(
                payload=payload, metrics=metrics, state=None if wear is None else wear["state"],
                wear_depth_um=depth, wear_lo_um=None if depth is None else wear["ci95_um"][0],
                wear_hi_um=None if depth is None else wear["ci95_um"][1],
                calibrated=bool(depth is not None and wear.get("calibrated"))))
    _rebuild_depth_rollups(conn, changed_assets)


def _hour(t: datetime | str) -> int:
    """Whole hours since the epoch (the rollup bucket); stored times are UTC."""
    if isinstance(t, str):  # SQLite hands back its text
        t = datetime.fromisoformat(t)
    if t.tzinfo is None:
        t = t.replace(tzinfo=timezone.utc)
    return math.floor(t.timestamp() / 3600)


def _rebuild_depth_rollups(conn: sa.Connection, asset_ids: set[int]) -> None:
    """The wear-depth rows of the hourly and daily rollups of these assets, again from the analyses."""
    for asset_id in sorted(asset_ids):
        hourly: dict[int, list[float]] = {}
        for t, metrics in conn.execute(sa.select(analyses.c.recorded_at, analyses.c.metrics)
                                       .where(analyses.c.asset_id == asset_id)):
            v = (metrics or {}).get("wear_depth_um")
            if v is None:
                continue
            hour = _hour(t)
            a = hourly.setdefault(hour, [0, 0.0, math.inf, -math.inf, math.inf, -math.inf])
            a[0] += 1
            a[1] += v[0]
            a[2], a[3], a[4], a[5] = min(a[2], v[0]), max(a[3], v[0]), min(a[4], v[1]), max(a[5], v[2])
        daily: dict[int, list[float]] = {}
        for hour, a in hourly.items():
            d = daily.setdefault(hour // 24, [0, 0.0, math.inf, -math.inf, math.inf, -math.inf])
            d[0] += a[0]
            d[1] += a[1]
            d[2], d[3], d[4], d[5] = min(d[2], a[2]), max(d[3], a[3]), min(d[4], a[4]), max(d[5], a[5])
        for table, key, acc in (("metric_rollups", "hour", hourly), ("metric_rollups_daily", "day", daily)):
            conn.execute(sa.text(f"DELETE FROM {table} WHERE asset_id = :a AND metric = 'wear_depth_um'"), {"a": asset_id})
            for when, a in acc.items():
                conn.execute(sa.text(f"INSERT INTO {table} (asset_id, metric, {key}, n, total, vmin, vmax, lo, hi) "
                                     f"VALUES (:a, 'wear_depth_um', :w, :n, :t, :v0, :v1, :lo, :hi)"),
                             {"a": asset_id, "w": when, "n": a[0], "t": a[1], "v0": a[2], "v1": a[3], "lo": a[4],
                              "hi": a[5]})


def upgrade() -> None:
    def rule(payload: dict[str, Any], thresholds: list[float]) -> tuple[dict[str, Any] | None, bool]:
        new = _upgraded(payload, thresholds)
        return (payload.get("wear"), False) if new is None else (new, True)

    _rewrite(rule)


def downgrade() -> None:
    _rewrite(_downgraded)
