"""records keep the file name as the client sent it (escaped) beside the sanitised one

Revision ID: 0010
Revises: 0009
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("records") as batch:
        batch.add_column(sa.Column("original_filename", sa.Text, nullable=True))


def downgrade() -> None:
    # plain ALTER TABLE ... DROP COLUMN (SQLite >= 3.35, PostgreSQL): a batch copy would drop and
    # re-create the table, and with foreign keys on, SQLite's ON DELETE CASCADE would empty its children
    op.execute("ALTER TABLE records DROP COLUMN original_filename")
