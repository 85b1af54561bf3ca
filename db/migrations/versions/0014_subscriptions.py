"""subscriptions to alarm events (webhook, e-mail, MQTT); outbox rows name their subscription and event

Revision ID: 0014
Revises: 0013
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0014"
down_revision = "0013"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "subscriptions",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("path", sa.String(500), nullable=False),
        sa.Column("min_level", sa.String(10), nullable=False),
        sa.Column("kinds", sa.JSON),
        sa.Column("channel", sa.String(20), nullable=False),
        sa.Column("target", sa.String(500), nullable=False),
        sa.Column("secret", sa.Text),
        sa.Column("created_by", sa.String(200)),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    # plain ADD COLUMN (no batch copy: see 0010)
    op.add_column("outbox", sa.Column("subscription_id", sa.Integer, nullable=True))
    op.add_column("outbox", sa.Column("event_id", sa.Integer, nullable=True))
    op.create_index("ix_outbox_subscription", "outbox", ["subscription_id", "id"])


def downgrade() -> None:
    op.drop_index("ix_outbox_subscription", table_name="outbox")
    op.execute("ALTER TABLE outbox DROP COLUMN event_id")
    op.execute("ALTER TABLE outbox DROP COLUMN subscription_id")
    op.drop_table("subscriptions")
