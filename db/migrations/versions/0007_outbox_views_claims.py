"""the outbox of notifications, the stored view data of analyses, and upload claims

Revision ID: 0007
Revises: 0006

- ``outbox``: a notification (a report webhook today; alarm e-mail and MQTT later) written in the
  same transaction as what it announces, delivered by one claimant per row with retries.
- ``analysis_views``: what pages plot of an analysis (order, Hz and envelope spectra, the TSA
  waveform), compressed arrays stored at analysis time, so no page reads a raw file.
- ``upload_claims``: the claim on (asset, content hash) taken before an upload is analysed; its
  primary key makes identical simultaneous uploads run one analysis.
- an index on ``records.content_hash``: housekeeping asks which blobs any record references.
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "outbox",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("channel", sa.String(40), nullable=False),
        sa.Column("target", sa.String(500), nullable=False),
        sa.Column("payload", sa.JSON, nullable=False),
        sa.Column("attempts", sa.Integer, nullable=False, server_default="0"),
        sa.Column("next_attempt_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("claimed_until", sa.DateTime(timezone=True)),
        sa.Column("last_error", sa.Text),
        sa.Column("delivered_at", sa.DateTime(timezone=True)),
        sa.Column("abandoned_at", sa.DateTime(timezone=True)),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_outbox_pending", "outbox", ["delivered_at", "abandoned_at", "next_attempt_at"])
    op.create_table(
        "analysis_views",
        sa.Column("record_id", sa.Integer, sa.ForeignKey("records.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("arrays", sa.LargeBinary, nullable=False),
        sa.Column("code_version", sa.String(40), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "upload_claims",
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("content_hash", sa.String(64), primary_key=True),
        sa.Column("claimed_until", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_index("ix_records_content_hash", "records", ["content_hash"])


def downgrade() -> None:
    op.drop_index("ix_records_content_hash", table_name="records")
    op.drop_table("upload_claims")
    op.drop_table("analysis_views")
    op.drop_index("ix_outbox_pending", table_name="outbox")
    op.drop_table("outbox")
