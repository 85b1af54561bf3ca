"""API keys on the API, for admins: create (the key shown once), list, revoke. The same
functions as ``gearwatch keys`` (:mod:`service.access.keys`). An admin of a subtree makes, sees
and revokes the keys of its subtree; nobody makes a key beyond their own rights."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Response
from pydantic import BaseModel, ConfigDict, Field

from service.access import keys as key_logic
from service.access.principal import Principal
from service.api.deps import SessionDep, scope
from service.errors import NotFound
from service.params import DbInt

router = APIRouter(prefix="/api/v1", tags=["keys"])


class KeyCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(pattern=key_logic.NAME_PATTERN, description="1-200 printable characters, no '/'")
    scope: Literal["read", "write", "admin"]
    path: str = Field(default="", max_length=500,
                      description="The subtree the scope holds on ('plant-a/'); '' (the default) is the whole tree")


class KeyPublic(BaseModel):
    id: int = Field(description="Revokes it: DELETE /api/v1/keys/id/{id}")
    name: str
    scope: str
    path: str
    created_at: datetime
    revoked_at: datetime | None


class KeyCreated(KeyPublic):
    key: str = Field(description="The key itself: shown this once, stored only as its hash.")


class KeysPublic(BaseModel):
    data: list[KeyPublic]
    count: int


def _public(info: key_logic.KeyInfo) -> dict[str, Any]:
    return {"id": info.id, "name": info.name, "scope": info.scope, "path": info.path, "created_at": info.created_at,
            "revoked_at": info.revoked_at}


Admin = Annotated[Principal, scope("admin")]


def _mine(who: Principal, info: key_logic.KeyInfo) -> key_logic.KeyInfo:
    """``info`` when ``who`` is an admin of the key's subtree; a key outside it is not found."""
    if who.role_on(info.path) != "admin":
        raise NotFound(f"no API key named {info.name!r}")
    return info


@router.post("/keys", status_code=201, response_model=KeyCreated, operation_id="createKey")
def create_key(body: KeyCreate, session: SessionDep, who: Admin) -> Any:
    """A new key of ``scope`` on ``path``: the caller must hold admin there (nobody grants beyond their rights)."""
    who.require_at(key_logic.Grant.of(body.path, "admin").path, "admin", "a key")
    key = key_logic.create_key(session, body.name, body.scope, body.path, by=who)
    return _public(key_logic.get_key(session, body.name)) | {"key": key}


@router.get("/keys", response_model=KeysPublic, operation_id="listKeys")
def list_keys(session: SessionDep, who: Admin) -> Any:
    """The keys of the subtrees the caller is admin of."""
    rows = [k for k in key_logic.list_keys(session) if who.role_on(k.path) == "admin"]
    return {"data": [_public(k) for k in rows], "count": len(rows)}


@router.delete("/keys/{name}", status_code=204, operation_id="revokeKey")
def revoke_key(name: Annotated[str, Path(pattern=key_logic.NAME_PATTERN)], session: SessionDep, who: Admin) -> Response:
    """Revoke the key: every request with it is refused from now on (revoking a revoked key is a no-op)."""
    key_logic.revoke_key(session, _mine(who, key_logic.get_key(session, name)).name)
    return Response(status_code=204)


@router.delete("/keys/id/{key_id}", status_code=204, operation_id="revokeKeyById")
def revoke_key_by_id(key_id: DbInt, session: SessionDep, who: Admin) -> Response:
    """Revoke the key with this id (as :func:`revoke_key`; the id is in every answer about a key)."""
    key_logic.revoke_key(session, _mine(who, key_logic.key_by_id(session, key_id)).name)
    return Response(status_code=204)
