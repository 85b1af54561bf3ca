"""API keys: created once and shown once, stored as SHA-256 (the keys are 256-bit random, so a
plain hash is enough), with a scope (read < write < admin) on a path prefix of the asset tree
("" is the whole tree, what every key made before paths holds)."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from db.models import ApiKey, WebSession, utcnow

from service.access.principal import ROLES, Grant, Principal
from service.errors import InvalidInput, NotFound, Unauthorized
from service.storage import commit_unique

SCOPES = ROLES
PREFIX = "gw_"


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


#: A key's name: printable (it is shown in logs, audit rows and the dashboard, where a CR LF
#: would forge a line), without "/" (it is a path segment of ``DELETE /api/v1/keys/{name}``).
NAME_PATTERN = r"^[^/\x00-\x1f\x7f-\x9f]{1,200}$"


def check_name(name: str) -> str:
    """``name`` when it is a key's name: 1-200 printable characters, no "/"."""
    if not name or len(name) > 200 or not name.isprintable() or "/" in name:
        raise InvalidInput(f"name={name!r}: give a name of 1-200 printable characters without '/'")
    return name


@dataclass(frozen=True, slots=True)
class KeyInfo:
    id: int
    name: str
    scope: str
    created_at: datetime
    revoked_at: datetime | None
    path: str = ""


def create_key(session: Session, name: str, scope: str, path: str = "", *, by: Principal | None = None) -> str:
    """A new key (returned once, stored hashed) of ``scope`` on the subtree ``path``. Made by
    ``by`` (a request's principal; None from the command line, which holds the database), it may
    not reach beyond ``by``'s own rights."""
    if scope not in SCOPES:
        raise InvalidInput(f"scope={scope!r}: choose one of {', '.join(SCOPES)}")
    check_name(name)
    grant = Grant.of(path, scope)
    if by is not None:
        by.require_grant(grant)
    key = PREFIX + secrets.token_urlsafe(32)
    session.add(ApiKey(name=name, key_hash=hash_key(key), scope=scope, path=grant.path))
    commit_unique(session, f"an API key named {name!r} exists already; revoke it or choose another name")
    return key


def _info(row: ApiKey) -> KeyInfo:
    return KeyInfo(row.id, row.name, row.scope, row.created_at, row.revoked_at, row.path)


def list_keys(session: Session) -> list[KeyInfo]:
    return [_info(r) for r in session.scalars(select(ApiKey).order_by(ApiKey.id))]


def _row(session: Session, name: str) -> ApiKey:
    row = session.scalar(select(ApiKey).where(ApiKey.name == name))
    if row is None:
        raise NotFound(f"no API key named {name!r}")
    return row


def get_key(session: Session, name: str) -> KeyInfo:
    return _info(_row(session, name))


def key_by_id(session: Session, key_id: int) -> KeyInfo:
    row = session.get(ApiKey, key_id)
    if row is None:
        raise NotFound(f"no API key with id {key_id}")
    return _info(row)


def revoke_key(session: Session, name: str | None = None, *, key_id: int | None = None) -> None:
    """Revoke the key named ``name``, or the one with id ``key_id``."""
    row = session.get(ApiKey, key_by_id(session, key_id).id) if key_id is not None else _row(session, name or "")
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        # its dashboard sessions end with it (each request checks the key too)
        session.execute(update(WebSession).where(WebSession.key_id == row.id, WebSession.revoked_at.is_(None))
                        .values(revoked_at=row.revoked_at))
        session.commit()


def key_from_headers(x_api_key: str | None, authorization: str | None) -> str | None:
    """The key a request carries: ``X-API-Key``, else ``Authorization: Bearer KEY``."""
    if x_api_key:
        return x_api_key
    if authorization and authorization.lower().startswith("bearer "):
        return authorization[7:].strip()
    return None


def authenticate(session: Session, key: str | None) -> Principal:
    """The holder of ``key``; :class:`Unauthorized` when it is missing, unknown or revoked."""
    if not key:
        raise Unauthorized("send an API key in the X-API-Key header (or Authorization: Bearer KEY); "
                           "create one with `gearwatch keys create --name NAME --scope read|write|admin`")
    row = session.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(key)))
    if row is None or row.revoked_at is not None:
        raise Unauthorized("the API key is unknown or revoked")
    return Principal.key(row.name, row.scope, row.path)


def key_row(session: Session, key: str | None) -> ApiKey:
    """The valid, unrevoked key row of ``key``; :class:`Unauthorized` otherwise."""
    authenticate(session, key)
    return session.scalars(select(ApiKey).where(ApiKey.key_hash == hash_key(key or ""))).one()
