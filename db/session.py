"""Engines and sessions. SQLite gets WAL, a busy timeout and foreign keys on every connection, so
concurrent writers wait instead of failing; any other URL (PostgreSQL) is used as it is."""

from __future__ import annotations

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

from db.documents import DOCUMENTS, DocumentStore, write_pending

SQLITE_BUSY_TIMEOUT_MS = 30_000
SQLITE_PAGE_BYTES = 8192


def make_engine(url: str) -> Engine:
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": SQLITE_BUSY_TIMEOUT_MS / 1000})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_connection, _record) -> None:  # noqa: ANN001 - DBAPI types
            cur = dbapi_connection.cursor()
            # a new database's pages (no effect on an existing one): an analysis row is some 1.5 kB,
            # of which SQLite's default 4 KiB page holds two and leaves a quarter unused; 8 KiB
            # (PostgreSQL's) holds five. Before WAL, which fixes the page size of the file it starts.
            cur.execute(f"PRAGMA page_size={SQLITE_PAGE_BYTES}")
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True)


def session_factory(engine: Engine, documents: DocumentStore | None = None) -> sessionmaker[Session]:
    """Sessions on ``engine``; ``documents``: where analysis documents are written and read
    (``db.documents``; a session without cannot store an analysis or read its full document)."""
    factory = sessionmaker(engine, expire_on_commit=False, info={DOCUMENTS: documents})
    event.listen(factory, "before_flush", write_pending)
    return factory
