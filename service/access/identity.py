"""What a sign-in through the identity provider yields, apart from the protocol itself
(:mod:`service.access.oidc`, which needs authlib only when a provider is set up)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from service.access.principal import Grant
from service.errors import Unauthorized


class SignInRefused(Unauthorized):
    """The provider's answer does not sign anyone in (401, naming what failed)."""


@dataclass(frozen=True, slots=True)
class Pending:
    """A sign-in under way: what the callback must match (kept in the browser's signed cookie)."""

    state: str
    nonce: str
    verifier: str
    next_url: str


@dataclass(frozen=True, slots=True)
class Identity:
    """Who the provider signed in: issuer, subject, a name to show, and the grants of their groups."""

    issuer: str
    subject: str
    name: str
    grants: tuple[Grant, ...]


def grants_of(groups: Any, role_map: dict[str, Any]) -> tuple[Grant, ...]:
    """The grants that ``groups`` (the token's claim: a list of names) map to, duplicates dropped."""
    if isinstance(groups, str):
        groups = [groups]
    if not isinstance(groups, list):
        return ()
    out: list[Grant] = []
    for group in groups:
        mapped = role_map.get(group, [])
        for g in mapped if isinstance(mapped, list) else [mapped]:
            grant = Grant.of(g.path, g.role)
            if grant not in out:
                out.append(grant)
    return tuple(out)
