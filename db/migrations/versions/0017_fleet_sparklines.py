"""each asset's wear sparkline kept with its latest-analysis pointer; reports indexed by asset

The fleet page draws, per asset, the daily mean wear over the 30 days up to its latest record in
2-day steps. Grouping the daily rollups of every asset on every request cost most of the page at
1,000 assets; the points are now computed when an analysis is stored (``service.fleet.sparklines``) and
read with the pointer. The asset page lists an asset's newest reports: ``ix_reports_asset`` finds
them without walking every asset's reports.

Revision ID: 0017
Revises: 0015
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0017"
down_revision = "0015"
branch_labels = None
depends_on = None

#: as service.fleet.sparklines (a migration keeps its own copy: it must not change with the code)
SPARK_DAYS = 30
SPARK_STEP_DAYS = 2


def upgrade() -> None:
    with op.batch_alter_table("asset_latest") as batch:
        batch.add_column(sa.Column("wear_spark_um", sa.JSON, nullable=True))
    op.create_index("ix_reports_asset", "reports", ["asset_id", "id"])
    conn = op.get_bind()
    rows = conn.execute(sa.text(f"""
        SELECT r.asset_id, r.day / {SPARK_STEP_DAYS} AS step, sum(r.total) / sum(r.n)
        FROM metric_rollups_daily r JOIN asset_latest l ON l.asset_id = r.asset_id
        WHERE r.metric = 'wear_depth_um' AND r.day > l.hour / 24 - {SPARK_DAYS}
        GROUP BY r.asset_id, step ORDER BY r.asset_id, step""")).all()
    points: dict[int, list[float]] = {}
    for asset_id, _, mean in rows:
        points.setdefault(asset_id, []).append(float(mean))
    fill = sa.text("UPDATE asset_latest SET wear_spark_um = :p WHERE asset_id = :a").bindparams(
        sa.bindparam("p", type_=sa.JSON))
    for asset_id in conn.execute(sa.text("SELECT asset_id FROM asset_latest")).scalars().all():
        conn.execute(fill, {"p": points.get(asset_id, []), "a": asset_id})


def downgrade() -> None:
    op.drop_index("ix_reports_asset", "reports")
    # plain ALTER TABLE ... DROP COLUMN (see 0010)
    op.execute("ALTER TABLE asset_latest DROP COLUMN wear_spark_um")
