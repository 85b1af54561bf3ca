"""a record's torque uncertainty: the prior of the wear fit's torque (the mesh
harmonics grow with the load as well as with the wear)

An upload's ``torque_uncertainty_pct`` (default 5 %) says how well its ``torque_nm`` is known;
re-estimates read it back from the record.

Revision ID: 0020
Revises: 0019
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0020"
down_revision = "0019"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("records", sa.Column("torque_uncertainty_pct", sa.Float, nullable=True))


def downgrade() -> None:
    # plain ALTER TABLE ... DROP COLUMN: a batch copy would cascade-delete the children on SQLite
    op.execute("ALTER TABLE records DROP COLUMN torque_uncertainty_pct")
