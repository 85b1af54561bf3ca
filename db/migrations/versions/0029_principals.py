"""principals: API keys hold their scope on a path prefix (existing keys on "", the whole tree),
users of the identity provider, and dashboard sessions that are a key's or a user's

Revision ID: 0029
Revises: 0026
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0029"
down_revision = "0026"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("api_keys", sa.Column("path", sa.String(500), nullable=False, server_default=""))
    op.create_table("users",
                    sa.Column("id", sa.Integer(), primary_key=True),
                    sa.Column("issuer", sa.String(500), nullable=False),
                    sa.Column("subject", sa.String(255), nullable=False),
                    sa.Column("name", sa.String(200), nullable=False),
                    sa.Column("grants", sa.JSON(), nullable=False),
                    sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
                    sa.Column("signed_in_at", sa.DateTime(timezone=True), nullable=True),
                    sa.UniqueConstraint("issuer", "subject"))
    with op.batch_alter_table("web_sessions") as batch:
        batch.alter_column("key_id", existing_type=sa.Integer(), nullable=True)
        batch.add_column(sa.Column("user_id", sa.Integer(), sa.ForeignKey("users.id", ondelete="CASCADE",
                                                                         name="fk_web_sessions_user_id"), nullable=True))
        batch.create_index("ix_web_sessions_user_id", ["user_id"])


def downgrade() -> None:
    # a user's sessions cannot be a key's: they end (everyone signed in by the provider signs in again)
    op.execute("DELETE FROM web_sessions WHERE key_id IS NULL")
    with op.batch_alter_table("web_sessions") as batch:
        batch.drop_index("ix_web_sessions_user_id")
        batch.drop_column("user_id")
        batch.alter_column("key_id", existing_type=sa.Integer(), nullable=False)
    op.drop_table("users")
    # plain ALTER TABLE ... DROP COLUMN: a batch copy of api_keys would cascade-delete its sessions on SQLite
    op.execute("ALTER TABLE api_keys DROP COLUMN path")
