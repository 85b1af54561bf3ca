"""the operating range of an asset (speed and torque bounds of its records and twin curves)

Revision ID: 0004
Revises: 0003
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("assets") as batch:
        batch.add_column(sa.Column("operating_range", sa.JSON, nullable=True))


def downgrade() -> None:
    # plain ALTER TABLE ... DROP COLUMN (SQLite >= 3.35, PostgreSQL): a batch copy would drop and
    # re-create the table, and with foreign keys on, SQLite's ON DELETE CASCADE would empty its children
    op.execute("ALTER TABLE assets DROP COLUMN operating_range")
