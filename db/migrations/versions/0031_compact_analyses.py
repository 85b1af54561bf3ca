"""compact analysis rows: each analysis's full payload, whole measurement and view arrays move to one
document in the blob store (db.documents); the row keeps its query columns, the speed, fitted
torque and change p-value as columns, and the trend metrics, the re-estimate's measurement and the
likelihood profile as compact binary (db.compact); analysis_views goes

Batched, resumable and idempotent: rows are read ``BATCH`` at a time and each row's move commits on
its own (outside the migration's transaction: a run killed midway keeps the rows done, and the next run carries on with the rows whose
compact metrics are still null); a document is content-addressed, so writing one again is
harmless, and one written for a batch that did not commit is unreferenced, which housekeeping
removes. Every step looks at the schema first, so a run that stopped between them resumes.

The blob store is the one ``db.migrate.upgrade`` was given, else the settings' (GEARWATCH_BLOB_URL).

Revision ID: 0031
Revises: 0026
"""
from __future__ import annotations

import json
import math
from datetime import datetime, timezone
from typing import Any

import sqlalchemy as sa
from alembic import context, op

from db.compact import encode_measured, encode_metrics, encode_profile
from db.documents import AnalysisDocument

revision = "0031"
down_revision = "0030"
branch_labels = None
depends_on = None

BATCH = 200
#: what the row keeps of a measurement (service.records.rows.ROW_MEASURED at this revision)
ROW_MEASURED = ("amplitude", "stderr", "mesh_found", "fm4", "shaft_hz", "speed_error", "warnings", "local_fault_found")
NEW_COLUMNS = (("speed_rpm", sa.Float()), ("fitted_torque_nm", sa.Float()), ("change_p_value", sa.Float()),
               ("loglik", sa.LargeBinary()), ("doc", sa.String(64)), ("metrics_bin", sa.LargeBinary()),
               ("measured_bin", sa.LargeBinary()))


def _columns(table: str) -> set[str]:
    return {c["name"] for c in sa.inspect(op.get_bind()).get_columns(table)}


def _json(v: Any) -> Any:
    return json.loads(v) if isinstance(v, (str, bytes)) else v


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _profile(ll: Any) -> bytes | None:
    if not isinstance(ll, dict):
        return None
    depth, value = ll.get("depth_um"), ll.get("value")
    if not (isinstance(depth, list) and isinstance(value, list) and len(depth) == len(value) >= 2):
        return None
    return encode_profile({"depth_um": depth, "value": value})


def _blobs() -> Any:
    blobs = context.config.attributes.get("blobs")
    if blobs is None:
        from service.ingest.blobs import open_blob_store
        from service.settings import Settings

        blobs = open_blob_store(Settings())
    return blobs


def _move(conn: sa.Connection) -> None:
    """Every row still in the old layout: its document stored, its compact columns written."""
    analyses = sa.table("analyses", sa.column("id"), sa.column("record_id"), sa.column("payload", sa.JSON()),
                        sa.column("metrics", sa.JSON()), sa.column("measured", sa.JSON()),
                        *(sa.column(name, kind) for name, kind in NEW_COLUMNS))
    views = sa.table("analysis_views", sa.column("record_id"), sa.column("arrays", sa.LargeBinary()))
    has_views = sa.inspect(conn).has_table("analysis_views")
    blobs = None
    while True:
        rows = conn.execute(sa.select(analyses.c.id, analyses.c.record_id, analyses.c.payload, analyses.c.metrics,
                                      analyses.c.measured).where(analyses.c.metrics_bin.is_(None))
                            .order_by(analyses.c.id).limit(BATCH)).all()
        if not rows:
            return
        blobs = blobs or _blobs()
        arrays = {}
        if has_views:
            arrays = dict(conn.execute(sa.select(views.c.record_id, views.c.arrays)
                                       .where(views.c.record_id.in_([r.record_id for r in rows]))).all())
        for r in rows:
            payload, metrics, measured = _json(r.payload), _json(r.metrics) or {}, _json(r.measured)
            view = arrays.get(r.record_id)
            doc = AnalysisDocument(payload, measured, None if view is None else bytes(view))
            wear = payload.get("wear") or {}
            conn.execute(sa.update(analyses).where(analyses.c.id == r.id).values(
                doc=blobs.put_bytes("analyses", doc.to_bytes()),
                metrics_bin=encode_metrics(metrics),
                measured_bin=None if measured is None else encode_measured(
                    {k: measured[k] for k in ROW_MEASURED if k in measured}),
                loglik=_profile(wear.get("loglik")),
                fitted_torque_nm=_number((wear.get("operating_point") or {}).get("torque_nm")),
                speed_rpm=_number((payload.get("speed") or {}).get("shaft_rpm")),
                change_p_value=_number((payload.get("change") or {}).get("p_value"))))


def _drop_lone_hours(conn: sa.Connection) -> None:
    """Hourly rollups are kept only for hours with two or more analyses (service.records.derived):
    those of an asset's lone hours go (idempotent: a second run finds none)."""
    analyses = sa.table("analyses", sa.column("asset_id"), sa.column("recorded_at", sa.DateTime()))
    rollups = sa.table("metric_rollups", sa.column("asset_id"), sa.column("hour"))
    for (asset_id,) in conn.execute(sa.select(analyses.c.asset_id).distinct()).all():
        hours: dict[int, int] = {}
        for (t,) in conn.execute(sa.select(analyses.c.recorded_at).where(analyses.c.asset_id == asset_id)):
            if isinstance(t, str):
                t = datetime.fromisoformat(t)
            t = t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t
            h = math.floor(t.timestamp() / 3600)
            hours[h] = hours.get(h, 0) + 1
        lone = sorted(h for h, n in hours.items() if n == 1)
        for i in range(0, len(lone), 500):
            conn.execute(sa.delete(rollups).where(rollups.c.asset_id == asset_id, rollups.c.hour.in_(lone[i:i + 500])))


def upgrade() -> None:
    have = _columns("analyses")
    for name, kind in NEW_COLUMNS:
        if name not in have and not (name.endswith("_bin") and "payload" not in have):
            op.add_column("analyses", sa.Column(name, kind, nullable=True))
    if "payload" in have:
        # each batch its own transaction: what is moved stays moved if the run stops
        with op.get_context().autocommit_block():
            _move(op.get_bind())
        # plain ALTER TABLE ... DROP/RENAME COLUMN: a batch copy of analyses would cascade-delete its
        # children (asset_latest) on SQLite
        for name in ("payload", "metrics", "measured"):
            op.execute(f"ALTER TABLE analyses DROP COLUMN {name}")
    have = _columns("analyses")
    for name in ("metrics", "measured"):
        if f"{name}_bin" in have:
            op.execute(f"ALTER TABLE analyses RENAME COLUMN {name}_bin TO {name}")
    if op.get_bind().dialect.name == "postgresql":
        op.alter_column("analyses", "metrics", nullable=False)
    if sa.inspect(op.get_bind()).has_table("analysis_views"):
        op.drop_table("analysis_views")
    _drop_lone_hours(op.get_bind())


def downgrade() -> None:
    raise NotImplementedError("0031 moved the analyses' payloads and views to the blob store; restore the "
                              "database from its backup to go back to 0026")
