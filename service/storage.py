"""Small helpers for the service's database work."""

from __future__ import annotations

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.errors import Conflict


def commit_unique(session: Session, conflict: str) -> None:
    """Commit; a uniqueness violation becomes a :class:`Conflict` (409) saying ``conflict``."""
    try:
        session.commit()
    except IntegrityError:
        session.rollback()
        raise Conflict(conflict) from None
