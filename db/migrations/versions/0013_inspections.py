"""inspections (direct wear measurements) and the history of their changes

Revision ID: 0013
Revises: 0010
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0013"
down_revision = "0010"
branch_labels = None
depends_on = None

NOW = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "inspections",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), nullable=False),
        sa.Column("inspected_at", NOW, nullable=False),
        sa.Column("operating_hours", sa.Float, nullable=False),
        sa.Column("max_wear_depth_um", sa.Float, nullable=False),
        sa.Column("uncertainty_um", sa.Float, nullable=False),
        sa.Column("member", sa.String(10), nullable=False),
        sa.Column("method", sa.String(20), nullable=False),
        sa.Column("note", sa.Text),
        sa.Column("created_by", sa.String(200), nullable=False),
        sa.Column("created_at", NOW, nullable=False),
        sa.Column("updated_at", NOW, nullable=False),
    )
    op.create_index("ix_inspections_asset", "inspections", ["asset_id", "operating_hours"])
    op.create_table(
        "inspection_changes",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("inspection_id", sa.Integer, nullable=False),
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), nullable=False),
        sa.Column("action", sa.String(10), nullable=False),
        sa.Column("values", sa.JSON, nullable=False),
        sa.Column("by", sa.String(200), nullable=False),
        sa.Column("at", NOW, nullable=False),
    )
    op.create_index("ix_inspection_changes_inspection", "inspection_changes", ["inspection_id", "id"])


def downgrade() -> None:
    op.drop_table("inspection_changes")
    op.drop_table("inspections")
