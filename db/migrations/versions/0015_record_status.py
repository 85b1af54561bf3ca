"""records carry their analysis status (queued mode: analysed by a job queue's worker), and twin
curve builds are claimed in the database, so one build runs per curve key across hosts

Revision ID: 0015
Revises: 0014
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0015"
down_revision = "0014"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("records") as batch:
        # every record stored before queued mode existed was analysed in its upload's request
        batch.add_column(sa.Column("status", sa.String(16), nullable=False, server_default="analysed"))
        batch.add_column(sa.Column("error", sa.Text, nullable=True))
        batch.add_column(sa.Column("attempts", sa.Integer, nullable=False, server_default="0"))
        batch.add_column(sa.Column("queued_at", sa.DateTime(timezone=True), nullable=True))
    op.create_index("ix_records_status_queued", "records", ["status", "queued_at"])
    op.create_table("curve_claims",
                    sa.Column("key", sa.String(64), primary_key=True),
                    sa.Column("claimed_until", sa.DateTime(timezone=True), nullable=False))


def downgrade() -> None:
    op.drop_table("curve_claims")
    op.drop_index("ix_records_status_queued", table_name="records")
    # plain ALTER TABLE ... DROP COLUMN: a batch copy would cascade-delete the records' children on SQLite
    for column in ("queued_at", "attempts", "error", "status"):
        op.execute(f"ALTER TABLE records DROP COLUMN {column}")
