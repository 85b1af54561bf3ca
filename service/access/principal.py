"""Who sends a request and what they may do where: a :class:`Principal` (an API key or a user of
the identity provider) holds roles ``read`` < ``write`` < ``admin`` on path prefixes of the
site/area/machine tree. A role on a prefix holds on the prefix and everything below it (the
subtree rule of :mod:`service.fleet.hierarchy`); "" is the whole tree.

Whole-tree objects (API keys, root alarm rules, ``/metrics``, settings) need a role on "". An asset
outside every prefix of the principal is answered as if it did not exist (404): a technician of
one site does not learn which machines another site has.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import ColumnElement, false, or_

from service.errors import Forbidden, InvalidInput, NotFound
from service.fleet.hierarchy import check_path, in_subtree, under

ROLES = ("read", "write", "admin")
Kind = Literal["key", "user"]


def rank(role: str) -> int:
    """The role's place in :data:`ROLES` (read 0, write 1, admin 2); 422 for another word."""
    if role not in ROLES:
        raise InvalidInput(f"role={role!r}: choose one of {', '.join(ROLES)}")
    return ROLES.index(role)


@dataclass(frozen=True, slots=True)
class Grant:
    """A role on a subtree: ``path`` "" is the whole tree."""

    path: str
    role: str

    @classmethod
    def of(cls, path: str, role: str) -> Grant:
        rank(role)
        return cls(check_path(path), role)

    def public(self) -> dict[str, str]:
        return {"path": self.path, "role": self.role}


@dataclass(frozen=True, slots=True)
class Principal:
    """Who sent a request: ``kind`` "key" or "user", its ``name`` (the key's name, the user's
    name at the identity provider) and its grants."""

    kind: Kind
    name: str
    grants: tuple[Grant, ...]

    @classmethod
    def key(cls, name: str, scope: str, path: str = "") -> Principal:
        return cls("key", name, (Grant(path, scope),))

    @property
    def label(self) -> str:
        """How errors name it: "the key 'x'" or "the user 'y'"."""
        return f"the {self.kind} {self.name!r}"

    @property
    def scope(self) -> str | None:
        """The highest role held anywhere (what a page shows); None without any grant."""
        best = max((rank(g.role) for g in self.grants), default=None)
        return None if best is None else ROLES[best]

    def role_on(self, path: str) -> str | None:
        """The highest role that holds on ``path``; None when no grant covers it."""
        best = max((rank(g.role) for g in self.grants if under(path, g.path)), default=None)
        return None if best is None else ROLES[best]

    def covers(self, needed: str) -> bool:
        """Whether a grant of ``needed`` or more is held somewhere (the route-level check; each
        asset the route reaches is checked on its path by :meth:`require_on`)."""
        return any(rank(g.role) >= rank(needed) for g in self.grants)

    def require(self, needed: str) -> str:
        """The name when :meth:`covers` ``needed``; :class:`Forbidden` naming both otherwise."""
        if not self.covers(needed):
            raise Forbidden(f"{self.label} has scope {self.scope!r}; this needs {needed!r}")
        return self.name

    def sees(self, path: str) -> bool:
        return self.role_on(path) is not None

    def require_on(self, path: str, needed: str, what: str = "the asset") -> str:
        """The name when the role on ``path`` covers ``needed``. Outside every grant the object is
        :class:`NotFound` (its existence is not disclosed); inside below ``needed``, :class:`Forbidden`."""
        role = self.role_on(path)
        if role is None:
            raise NotFound(f"{what} is not found")
        if rank(role) < rank(needed):
            raise Forbidden(f"{self.label} has scope {role!r} on {path or 'the whole tree'!r}; this needs {needed!r}")
        return self.name

    def require_at(self, path: str, needed: str, what: str = "an asset") -> str:
        """The name when the role on ``path`` covers ``needed``, for putting ``what`` there (a new
        asset, a moved one, a rule, a subscription): :class:`Forbidden` otherwise."""
        role = self.role_on(path)
        if role is None or rank(role) < rank(needed):
            raise Forbidden(f"{self.label} holds {role or 'no role'!r} on {path or 'the whole tree'!r}: putting "
                            f"{what} there needs {needed!r}")
        return self.name

    def require_tree(self, needed: str, what: str) -> str:
        """A role of ``needed`` on the whole tree (""), for whole-tree objects (``what`` names them)."""
        role = self.role_on("")
        if role is None or rank(role) < rank(needed):
            raise Forbidden(f"{what} needs scope {needed!r} on the whole tree; {self.label} holds "
                            f"{', '.join(f'{g.role} on {g.path!r}' for g in self.grants) or 'no grant'}")
        return self.name

    def sees_rule(self, path: str) -> bool:
        """Whether an alarm rule at ``path`` applies to assets the principal sees: the rule is above
        one of its paths (a root rule judges every asset) or within one."""
        return any(under(g.path, path) or under(path, g.path) for g in self.grants)

    def within(self, column: Any, needed: str = "read") -> ColumnElement[bool]:
        """SQL: ``column`` (an asset path) lies in a subtree where the principal holds ``needed``."""
        paths = [g.path for g in self.grants if rank(g.role) >= rank(needed)]
        if not paths:
            return false()
        return or_(*(in_subtree(column, p) for p in paths))

    def may_grant(self, grant: Grant) -> bool:
        """Nobody grants beyond their own rights: ``grant``'s role must be held on its whole path."""
        role = self.role_on(grant.path)
        return role is not None and rank(role) >= rank(grant.role)

    def require_grant(self, grant: Grant) -> None:
        if not self.may_grant(grant):
            raise Forbidden(f"{self.label} cannot grant {grant.role!r} on {grant.path or 'the whole tree'!r}: "
                            "nobody grants beyond their own rights")

    def actor(self) -> dict[str, str]:
        """Who did it, as the audit trail records it: ``{"kind": "user" | "key", "name": ...}``."""
        return {"kind": self.kind, "name": self.name}
