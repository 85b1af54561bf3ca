"""API keys: created once and shown once, stored as SHA-256 (the keys are 256-bit random, so a
plain hash is enough), with a scope: read < write < admin."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from db.models import ApiKey, WebSession, utcnow

from service.errors import Forbidden, NotFound, ServiceError, Unauthorized
from service.storage import commit_unique

SCOPES = ("read", "write", "admin")
PREFIX = "gw_"


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


@dataclass(frozen=True, slots=True)
class KeyInfo:
    name: str
    scope: str
    created_at: datetime
    revoked_at: datetime | None


def create_key(session: Session, name: str, scope: str) -> str:
    """A new key (returned once, stored hashed)."""
    if scope not in SCOPES:
        raise ServiceError(f"scope={scope!r}: choose one of {', '.join(SCOPES)}")
    if not name or len(name) > 200:
        raise ServiceError(f"name={name!r}: give a name of 1-200 characters")
    key = PREFIX + secrets.token_urlsafe(32)
    session.add(ApiKey(name=name, key_hash=hash_key(key), scope=scope))
    commit_unique(session, f"an API key named {name!r} exists already; revoke it or choose another name")
    return key


def list_keys(session: Session) -> list[KeyInfo]:
    rows = session.scalars(select(ApiKey).order_by(ApiKey.id)).all()
    return [KeyInfo(r.name, r.scope, r.created_at, r.revoked_at) for r in rows]


def revoke_key(session: Session, name: str) -> None:
    row = session.scalar(select(ApiKey).where(ApiKey.name == name))
    if row is None:
        raise NotFound(f"no API key named {name!r}")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        # its dashboard sessions end with it (each request checks the key too)
        session.execute(update(WebSession).where(WebSession.key_id == row.id, WebSession.revoked_at.is_(None))
                        .values(revoked_at=row.revoked_at))
        session.commit()


def authorize(session: Session, key: str | None, needed: str) -> str:
    """The key's name when it is valid and its scope covers ``needed``."""
    if not key:
        raise Unauthorized("send an API key in the X-API-Key header (or Authorization: Bearer KEY); "
                           "create one with `gearwatch keys create --name NAME --scope read|write|admin`")
    row = session.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(key)))
    if row is None or row.revoked_at is not None:
        raise Unauthorized("the API key is unknown or revoked")
    check_scope(row.name, row.scope, needed)
    return row.name


def check_scope(name: str, scope: str, needed: str) -> None:
    """:class:`Forbidden` unless a key's ``scope`` covers ``needed``."""
    if SCOPES.index(scope) < SCOPES.index(needed):
        raise Forbidden(f"the key {name!r} has scope {scope!r}; this needs {needed!r}")
