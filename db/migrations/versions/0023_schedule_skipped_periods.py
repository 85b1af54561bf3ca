"""report schedules count the due periods their catch-up skipped: after a long stop (or an anchor
far back) only the most recent GEARWATCH_REPORT_CATCHUP_MAX periods are made, and the schedule's
answer says how many older ones were not

Revision ID: 0023
Revises: 0022
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0023"
down_revision = "0022"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("report_schedules") as batch:
        batch.add_column(sa.Column("skipped_periods", sa.Integer(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("report_schedules") as batch:
        batch.drop_column("skipped_periods")
