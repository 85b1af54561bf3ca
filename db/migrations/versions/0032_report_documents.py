"""report bodies to the blob store: each report's rendered HTML and PDF move to one document
(``db.documents.ReportDocument``) in the blob store's ``reports`` space; the row keeps its summary,
the document's SHA-256 (``doc``) and whether it has a PDF (``has_pdf``); ``html`` and ``pdf`` go;
and the analyses' index ``ix_analyses_asset_created`` goes (``ix_analyses_asset_record_created``
answers the same aggregates from the index alone)

Batched, resumable and idempotent, as 0031: rows are read ``BATCH`` at a time and each row's move
commits on its own (a run killed midway keeps the rows done, and the next carries on with those whose
``doc`` is still null); a document is content-addressed, so writing one again is harmless, and one
written for a row that did not commit is unreferenced, which housekeeping removes.

The blob store is the one ``db.migrate.upgrade`` was given, else the settings' (GEARWATCH_BLOB_URL).

Revision ID: 0032
Revises: 0031
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import context, op

from db.documents import REPORTS, ReportDocument

revision = "0032"
down_revision = "0031"
branch_labels = None
depends_on = None

BATCH = 50  # a report's body is some 100 kB


def _columns() -> set[str]:
    return {c["name"] for c in sa.inspect(op.get_bind()).get_columns("reports")}


def _blobs():  # noqa: ANN202 - a service.ingest.blobs.BlobStore
    blobs = context.config.attributes.get("blobs")
    if blobs is None:
        from service.ingest.blobs import open_blob_store
        from service.settings import Settings

        blobs = open_blob_store(Settings())
    return blobs


def _move(conn: sa.Connection) -> None:
    """Every report still in the old layout: its body stored, its ``doc`` and ``has_pdf`` written."""
    reports = sa.table("reports", sa.column("id"), sa.column("html", sa.Text()), sa.column("pdf", sa.LargeBinary()),
                       sa.column("doc", sa.String(64)), sa.column("has_pdf", sa.Boolean()))
    blobs = None
    while True:
        rows = conn.execute(sa.select(reports.c.id, reports.c.html, reports.c.pdf).where(reports.c.doc.is_(None))
                            .order_by(reports.c.id).limit(BATCH)).all()
        if not rows:
            return
        blobs = blobs or _blobs()
        for r in rows:
            pdf = None if r.pdf is None else bytes(r.pdf)
            body = ReportDocument(r.html or "", pdf or None)
            conn.execute(sa.update(reports).where(reports.c.id == r.id).values(
                doc=blobs.put_bytes(REPORTS, body.to_bytes()), has_pdf=bool(pdf)))


def upgrade() -> None:
    have = _columns()
    if "doc" not in have:
        op.add_column("reports", sa.Column("doc", sa.String(64), nullable=True))
    if "has_pdf" not in have:
        op.add_column("reports", sa.Column("has_pdf", sa.Boolean(), nullable=False, server_default=sa.false()))
    if "html" in have:
        # each row its own transaction: what is moved stays moved if the run stops
        with op.get_context().autocommit_block():
            _move(op.get_bind())
        # plain ALTER TABLE ... DROP COLUMN: a batch copy of reports would rebuild the table on SQLite
        for name in ("html", "pdf"):
            if name in _columns():
                op.execute(f"ALTER TABLE reports DROP COLUMN {name}")


    if "ix_analyses_asset_created" in {i["name"] for i in sa.inspect(op.get_bind()).get_indexes("analyses")}:
        op.drop_index("ix_analyses_asset_created", table_name="analyses")


def downgrade() -> None:
    raise NotImplementedError("0032 moved the reports' bodies to the blob store; restore the database from its "
                              "backup to go back to 0031")
