"""prognosis summaries: the last GET .../prognosis answer of each asset and the hash of its inputs

A GET whose inputs (records, analyses, inspection changes, wear limit, wear-rate table) hash to the
stored key answers the stored body: a lookup instead of the update over every record.
Two indexes let that key be counted from indexes alone: records by (asset, operating hours), which
the update also reads in that order, and analyses by (asset, created_at).

Revision ID: 0019
Revises: 0018
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0019"
down_revision = "0018"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "prognosis_summaries",
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("inputs_key", sa.String(64), nullable=False),
        sa.Column("body", sa.JSON, nullable=False),
        sa.Column("computed_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_records_asset_hours", "records", ["asset_id", "operating_hours"])
    op.create_index("ix_analyses_asset_created", "analyses", ["asset_id", "created_at"])


def downgrade() -> None:
    op.drop_index("ix_analyses_asset_created", table_name="analyses")
    op.drop_index("ix_records_asset_hours", table_name="records")
    op.drop_table("prognosis_summaries")
