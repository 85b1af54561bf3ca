"""raw-file retention: an asset's own retention, and when a record's raw file expired

Housekeeping removes the raw files of records older than ``GEARWATCH_RAW_RETENTION_DAYS`` (or the
asset's ``raw_retention_days``) and marks them ``raw_expired_at``; a blob is kept while any record
not expired references it (the same bytes can belong to records of several assets).

Revision ID: 0018
Revises: 0017
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0018"
down_revision = "0017"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("assets", sa.Column("raw_retention_days", sa.Float, nullable=True))
    op.add_column("records", sa.Column("raw_expired_at", sa.DateTime(timezone=True), nullable=True))


def downgrade() -> None:
    # plain ALTER TABLE ... DROP COLUMN: a batch copy would cascade-delete the children on SQLite
    op.execute("ALTER TABLE records DROP COLUMN raw_expired_at")
    op.execute("ALTER TABLE assets DROP COLUMN raw_retention_days")
