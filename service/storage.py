"""Small helpers for the service's database work."""

from __future__ import annotations

import re
from typing import Any, TypeVar

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.errors import Conflict, NotFound, ServiceError

T = TypeVar("T")


def get_or_404(session: Session, model: type[T], ident: int) -> T:
    """The row of ``model`` with primary key ``ident``, or :class:`NotFound` naming what is missing."""
    row = session.get(model, ident)
    if row is None:
        label = re.sub(r"(?<!^)(?=[A-Z])", " ", model.__name__).lower()
        raise NotFound(f"no {label} with id {ident}")
    return row


def commit_unique(session: Session, conflict: str) -> None:
    """Commit; a uniqueness violation becomes a :class:`Conflict` (409) saying ``conflict``."""
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(conflict) from None


def insert_of(dialect: str) -> Any:
    """The ``insert`` construct of the database ``dialect``, the one with ``on_conflict_do_*`` (the
    rollups, the latest pointer and the twin curves are upserts)."""
    if dialect == "sqlite":
        from sqlalchemy.dialects.sqlite import insert
    elif dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    else:
        raise ServiceError(f"database dialect {dialect!r} is not supported (use SQLite or PostgreSQL)")
    return insert
