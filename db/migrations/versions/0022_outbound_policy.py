"""the outbound policy: subscriptions and report schedules keep why the policy refuses their
webhook target (``outbound_refused``, NULL: it does not), report schedules gain a write-only
webhook ``secret``, and outbox rows name the schedule a report's webhook is for (its secret signs it)

Revision ID: 0022
Revises: 0021
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0022"
down_revision = "0021"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("subscriptions") as t:
        t.add_column(sa.Column("outbound_refused", sa.String(300)))
    with op.batch_alter_table("report_schedules") as t:
        t.add_column(sa.Column("secret", sa.Text()))
        t.add_column(sa.Column("outbound_refused", sa.String(300)))
    with op.batch_alter_table("outbox") as t:
        t.add_column(sa.Column("schedule_id", sa.Integer()))


def downgrade() -> None:
    with op.batch_alter_table("outbox") as t:
        t.drop_column("schedule_id")
    with op.batch_alter_table("report_schedules") as t:
        t.drop_column("outbound_refused")
        t.drop_column("secret")
    with op.batch_alter_table("subscriptions") as t:
        t.drop_column("outbound_refused")
