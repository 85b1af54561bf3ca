"""the audit trail: one row per state-changing request of a user or a key, and the pointers of the
alarm events and inspection changes to the row of the request that made them

Revision ID: 0030
Revises: 0026
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0030"
down_revision = "0029"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table("audit_log",
                    sa.Column("id", sa.Integer(), primary_key=True),
                    sa.Column("at", sa.DateTime(timezone=True), nullable=False),
                    sa.Column("actor_kind", sa.String(10), nullable=False),
                    sa.Column("actor_name", sa.String(200), nullable=False),
                    sa.Column("action", sa.String(100), nullable=False),
                    sa.Column("object_type", sa.String(60), nullable=False),
                    sa.Column("object_id", sa.String(200), nullable=True),
                    sa.Column("asset_id", sa.Integer(), nullable=True),
                    sa.Column("path", sa.String(500), nullable=True),
                    sa.Column("before", sa.JSON(), nullable=True),
                    sa.Column("after", sa.JSON(), nullable=True),
                    sa.Column("changes", sa.JSON(), nullable=False),
                    sa.Column("client", sa.String(100), nullable=True),
                    sa.Column("request", sa.String(600), nullable=False))
    op.create_index("ix_audit_log_at", "audit_log", ["at"])
    op.create_index("ix_audit_log_object", "audit_log", ["object_type", "object_id"])
    op.create_index("ix_audit_log_actor", "audit_log", ["actor_name"])
    op.create_index("ix_audit_log_asset", "audit_log", ["asset_id"])
    op.create_index("ix_audit_log_path", "audit_log", ["path"])
    # plain numbers (no foreign key, so no table copy on SQLite): the trail's retention must not
    # rewrite an alarm's or an inspection's history
    op.add_column("alarm_events", sa.Column("audit_id", sa.Integer(), nullable=True))
    op.add_column("inspection_changes", sa.Column("audit_id", sa.Integer(), nullable=True))


def downgrade() -> None:
    op.drop_column("inspection_changes", "audit_id")
    op.drop_column("alarm_events", "audit_id")
    op.drop_table("audit_log")
