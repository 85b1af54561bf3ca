"""Dashboard sign-in sessions, held server-side.

Signing in with an API key, or through the identity provider as a user, starts a session: a
random 256-bit id whose SHA-256 is stored in ``web_sessions`` with the key or user it acts for and
when it ends. The browser's cookie holds the id and
an HMAC of it (so a forged or altered cookie is refused before any database look-up); the API key
never leaves the server after the sign-in form. Every request looks the session up with its key:
an expired or signed-out session, or a revoked or deleted key, signs the browser out, and the
key's scope (a user's grants) is read at each request.

CSRF tokens are HMACs of the cookie they belong to (the session's, or before sign-in, a random
pre-session cookie's), so a page's token is checked without storing it: a cross-site page can
neither read the cookie nor compute the token without the secret.

The secret: ``GEARWATCH_SESSION_SECRET``, else one generated on first use into ``session-secret``
in the data directory (created atomically, so processes sharing the directory agree on it).
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
from datetime import timedelta
from pathlib import Path

from sqlalchemy import delete
from sqlalchemy.orm import Session, sessionmaker

from db.models import ApiKey, User, WebSession, utcnow

from service.errors import ServiceError
from service.access.keys import key_row
from service.access.principal import Grant, Principal
from service.settings import Settings

SECRET_FILE = "session-secret"
SECRET_BYTES = 32


def _hash(session_id: str) -> str:
    return hashlib.sha256(session_id.encode()).hexdigest()


def load_secret(settings: Settings) -> bytes:
    """The signing secret (see the module docstring)."""
    if settings.session_secret is not None:
        return settings.session_secret.get_secret_value().encode()
    path = settings.data_dir / SECRET_FILE
    try:
        if not path.exists():
            _create_secret(path)
        secret = path.read_bytes().strip()
    except OSError as exc:
        raise ServiceError(f"the session secret {str(path)!r} cannot be made or read ({exc.strerror}): "
                           "make the data directory writable or set GEARWATCH_SESSION_SECRET") from None
    if len(secret) < 2 * SECRET_BYTES:
        raise ServiceError(f"the session secret {str(path)!r} is shorter than {2 * SECRET_BYTES} characters: "
                           "delete it (a new one is made; everyone signs in again) or set GEARWATCH_SESSION_SECRET")
    return secret


def _create_secret(path: Path) -> None:
    """Write a new secret to ``path`` unless another process got there first: written whole to a
    private file, then linked into place (a link never replaces an existing file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(secrets.token_hex(SECRET_BYTES) + "\n")
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process made it: use theirs
    finally:
        tmp.unlink(missing_ok=True)


def user_principal(user: User) -> Principal:
    """The principal of a user row: its name and the grants of its last sign-in."""
    return Principal("user", user.name, tuple(Grant(g["path"], g["role"]) for g in user.grants))


class WebSessions:
    """Starts, resolves and ends dashboard sessions over the app's database."""

    def __init__(self, sessions: sessionmaker[Session], secret: bytes, ttl_s: float) -> None:
        self._sessions = sessions
        self._secret = secret
        self.ttl_s = ttl_s

    def _mac(self, purpose: str, value: str) -> str:
        return hmac.new(self._secret, f"{purpose}:{value}".encode(), hashlib.sha256).hexdigest()

    def _session_id(self, cookie: str | None) -> str | None:
        """The id inside a session cookie whose signature holds; None otherwise."""
        if not cookie or "." not in cookie:
            return None
        session_id, mac = cookie.rsplit(".", 1)
        return session_id if hmac.compare_digest(mac, self._mac("session", session_id)) else None

    def start(self, key: str) -> str:
        """A new session for a valid, unrevoked ``key`` (any scope): its cookie value.
        :class:`service.errors.Unauthorized` for a bad key."""
        with self._sessions() as s:
            return self._start(s, key_id=key_row(s, key).id)

    def start_user(self, user_id: int) -> str:
        """A new session for the user ``user_id`` (signed in by the identity provider): its cookie value."""
        with self._sessions() as s:
            return self._start(s, user_id=user_id)

    def _start(self, s: Session, key_id: int | None = None, user_id: int | None = None) -> str:
        session_id = secrets.token_urlsafe(SECRET_BYTES)
        now = utcnow()
        # ended sessions are kept only until they would have expired
        s.execute(delete(WebSession).where(WebSession.expires_at <= now))
        s.add(WebSession(id_hash=_hash(session_id), key_id=key_id, user_id=user_id, created_at=now,
                         expires_at=now + timedelta(seconds=self.ttl_s)))
        s.commit()
        return f"{session_id}.{self._mac('session', session_id)}"

    def resolve(self, cookie: str | None) -> Principal | None:
        """Who the session of ``cookie`` acts for; None when the cookie is forged, the session is
        unknown, expired or revoked, or its key is revoked."""
        session_id = self._session_id(cookie)
        if session_id is None:
            return None
        with self._sessions() as s:
            web = s.get(WebSession, _hash(session_id))
            if web is None or web.revoked_at is not None or web.expires_at <= utcnow():
                return None
            if web.user_id is not None:
                user = s.get(User, web.user_id)
                return None if user is None else user_principal(user)
            key = s.get(ApiKey, web.key_id) if web.key_id is not None else None
            if key is None or key.revoked_at is not None:
                return None
            return Principal.key(key.name, key.scope, key.path)

    def end(self, cookie: str | None) -> None:
        """Sign out: the session's row is deleted (a forged or unknown cookie changes nothing)."""
        session_id = self._session_id(cookie)
        if session_id is None:
            return
        with self._sessions() as s:
            row = s.get(WebSession, _hash(session_id))
            if row is not None:
                s.delete(row)
                s.commit()

    def seal(self, purpose: str, data: dict) -> str:
        """``data`` (JSON) as a cookie value that only this service can have made: a sign-in under
        way keeps its state, nonce and PKCE verifier so until the provider's callback."""
        body = base64.urlsafe_b64encode(json.dumps(data, separators=(",", ":")).encode()).decode()
        return f"{body}.{self._mac(purpose, body)}"

    def unseal(self, purpose: str, value: str | None) -> dict | None:
        """The data of a :meth:`seal` value of ``purpose``; None when it is missing or altered."""
        if not value or "." not in value:
            return None
        body, mac = value.rsplit(".", 1)
        if not hmac.compare_digest(mac, self._mac(purpose, body)):
            return None
        return json.loads(base64.urlsafe_b64decode(body.encode()))

    def csrf_token(self, cookie: str) -> str:
        """The CSRF token of the forms of a page served with ``cookie`` (a session's or a pre-session's)."""
        return self._mac("csrf", cookie)

    def csrf_valid(self, token: str, cookies: list[str]) -> bool:
        """Whether ``token`` belongs to one of ``cookies``."""
        return any(hmac.compare_digest(token, self.csrf_token(c)) for c in cookies if c)
