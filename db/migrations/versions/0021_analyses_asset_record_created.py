"""an index of analyses by record with their write time: the prognosis's check that its kept
record arrays are current reads max(created_at) and max(id) over an asset's joined rows from the
index alone

Without it each analysis row is read for its ``created_at``, which lies after the payload: with
stored likelihood profiles (2 KB a row, overflow pages in SQLite) 20 ms for 10,000 rows.

Revision ID: 0021
Revises: 0020
"""
from __future__ import annotations

from alembic import op

revision = "0021"
down_revision = "0020"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_analyses_asset_record_created", "analyses", ["asset_id", "record_id", "created_at", "id"])


def downgrade() -> None:
    op.drop_index("ix_analyses_asset_record_created", table_name="analyses")
