"""The service's sessions on whichever revision's code is imported, for the benchmarks that time
another revision too (``--tree``, ``--old``): the sessions of ``service.records.documents`` (the
analyses' and reports' documents in the blob store) where the revision has them, else plain
sessions (a revision that kept each analysis's bulk in the database)."""

from __future__ import annotations

from typing import Any


def sessions_of(settings: Any, engine: Any = None) -> Any:
    """A sessionmaker on ``settings``' database (or ``engine``) as the revision's service opens one."""
    try:
        from service.records.documents import service_sessions
    except ImportError:  # the bulk in the database: no document store to give the sessions
        from db.session import make_engine, session_factory

        return session_factory(engine if engine is not None else make_engine(settings.database))
    return service_sessions(settings, engine)
