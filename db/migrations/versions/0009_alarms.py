"""asset paths (site/area/machine), alarm rules, alarms, their events and evaluation states

Revision ID: 0009
Revises: 0008
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None

NOW = sa.DateTime(timezone=True)


def upgrade() -> None:
    # existing assets migrate to the root
    with op.batch_alter_table("assets") as batch:
        batch.add_column(sa.Column("path", sa.String(500), nullable=False, server_default=""))
        batch.create_index("ix_assets_path", ["path"])
    op.create_table(
        "alarm_rules",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("name", sa.String(100), nullable=False),
        sa.Column("path", sa.String(500), nullable=False),
        sa.Column("metric", sa.String(60), nullable=False),
        sa.Column("comparison", sa.String(1), nullable=False),
        sa.Column("alert", sa.JSON),
        sa.Column("danger", sa.JSON),
        sa.Column("deadband", sa.Float, nullable=False),
        sa.Column("delay_records", sa.Integer, nullable=False),
        sa.Column("delay_hours", sa.Float, nullable=False),
        sa.Column("speed_rpm_range", sa.JSON),
        sa.Column("torque_nm_range", sa.JSON),
        sa.Column("basis", sa.String(10), nullable=False),
        sa.Column("enabled", sa.Boolean, nullable=False),
        sa.Column("created_at", NOW, nullable=False),
        sa.Column("updated_at", NOW, nullable=False),
        sa.UniqueConstraint("path", "name"),
    )
    op.create_index("ix_alarm_rules_path", "alarm_rules", ["path"])
    op.create_table(
        "alarms",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), nullable=False),
        sa.Column("rule", sa.String(100), nullable=False),
        sa.Column("rule_path", sa.String(500), nullable=False),
        sa.Column("metric", sa.String(60), nullable=False),
        sa.Column("level", sa.String(10), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("value", sa.Float),
        sa.Column("raised_at", NOW, nullable=False),
        sa.Column("raised_record_id", sa.Integer, sa.ForeignKey("records.id", ondelete="SET NULL")),
        sa.Column("acknowledged_by", sa.String(200)),
        sa.Column("acknowledged_at", NOW),
        sa.Column("comment", sa.Text),
        sa.Column("shelved_until", NOW),
        sa.Column("cleared_at", NOW),
    )
    op.create_index("uq_alarms_open", "alarms", ["asset_id", "rule"], unique=True,
                    sqlite_where=sa.text("state != 'cleared'"), postgresql_where=sa.text("state != 'cleared'"))
    op.create_index("ix_alarms_state", "alarms", ["state"])
    op.create_table(
        "alarm_events",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("alarm_id", sa.Integer, sa.ForeignKey("alarms.id", ondelete="CASCADE"), nullable=False),
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("key", sa.String(60), nullable=False),
        sa.Column("at", NOW, nullable=False),
        sa.Column("by", sa.String(200)),
        sa.Column("cause", sa.String(40)),
        sa.Column("level", sa.String(10)),
        sa.Column("value", sa.Float),
        sa.Column("record_id", sa.Integer),
        sa.Column("comment", sa.Text),
        sa.Column("created_at", NOW, nullable=False),
        sa.UniqueConstraint("alarm_id", "key"),
    )
    op.create_index("ix_alarm_events_asset", "alarm_events", ["asset_id", "id"])
    op.create_table(
        "alarm_states",
        sa.Column("asset_id", sa.Integer, sa.ForeignKey("assets.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("rule", sa.String(100), primary_key=True),
        sa.Column("state", sa.JSON, nullable=False),
        sa.Column("last_sample", sa.String(100)),
    )


def downgrade() -> None:
    op.drop_table("alarm_states")
    op.drop_index("ix_alarm_events_asset", "alarm_events")
    op.drop_table("alarm_events")
    op.drop_index("ix_alarms_state", "alarms")
    op.drop_index("uq_alarms_open", "alarms")
    op.drop_table("alarms")
    op.drop_index("ix_alarm_rules_path", "alarm_rules")
    op.drop_table("alarm_rules")
    op.drop_index("ix_assets_path", "assets")
    # plain ALTER TABLE ... DROP COLUMN (SQLite >= 3.35, PostgreSQL): a batch copy would drop and
    # re-create the table, and with foreign keys on, SQLite's ON DELETE CASCADE would empty its children
    op.execute("ALTER TABLE assets DROP COLUMN path")
