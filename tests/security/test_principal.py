"""The principal's rules by themselves: a role holds on its subtree only (never on a sibling whose
name starts the same), the highest role covering a path counts, nobody grants beyond their rights,
and the group claims of a sign-in map to grants."""

from __future__ import annotations

import pytest

from service.access.identity import grants_of
from service.access.principal import Grant, Principal
from service.errors import Forbidden, InvalidInput, NotFound
from service.settings import OidcGrant


def test_roles_hold_on_their_subtree_only() -> None:
    p = Principal("user", "ana", (Grant.of("plant-a/", "admin"), Grant.of("plant-b/line-2/", "read")))
    assert p.role_on("plant-a") == p.role_on("plant-a/l1/m3") == "admin"
    assert p.role_on("plant-b/line-2/m1") == "read"
    assert p.role_on("plant-a-2/m1") is None and p.role_on("plant-b/line-20") is None and p.role_on("") is None
    assert p.scope == "admin" and p.covers("admin")
    with pytest.raises(NotFound):
        p.require_on("plant-c/x", "read")
    with pytest.raises(Forbidden, match="needs 'write'"):
        p.require_on("plant-b/line-2/m1", "write")
    with pytest.raises(Forbidden, match="whole tree"):
        p.require_tree("read", "the agents")
    # the widest grant wins where two overlap
    q = Principal.key("k", "read", "plant-a")
    assert Principal("key", "k", q.grants + (Grant.of("plant-a/l1", "write"),)).role_on("plant-a/l1/m") == "write"


def test_nobody_grants_beyond_their_rights() -> None:
    p = Principal.key("site-admin", "admin", "plant-a")
    assert p.may_grant(Grant.of("plant-a/l1", "admin")) and p.may_grant(Grant.of("plant-a", "read"))
    assert not p.may_grant(Grant.of("", "read")) and not p.may_grant(Grant.of("plant-b", "read"))
    writer = Principal.key("w", "write", "")
    assert writer.may_grant(Grant.of("plant-b", "write")) and not writer.may_grant(Grant.of("plant-b", "admin"))
    with pytest.raises(InvalidInput):
        Grant.of("plant-a/../b", "read")
    with pytest.raises(InvalidInput):
        Grant.of("plant-a", "owner")


def test_group_claims_map_to_grants() -> None:
    role_map = {"a-admins": OidcGrant(role="admin", path="plant-a/"),
                "b-line": [OidcGrant(role="read", path="plant-b/line-2"), OidcGrant(role="write", path="plant-b/line-3")]}
    assert grants_of(["a-admins", "visitors"], role_map) == (Grant("plant-a", "admin"),)
    assert grants_of(["b-line", "b-line"], role_map) == (Grant("plant-b/line-2", "read"), Grant("plant-b/line-3", "write"))
    assert grants_of("a-admins", role_map) == (Grant("plant-a", "admin"),)  # a provider that sends one group as a string
    assert grants_of(None, role_map) == () and grants_of({"a-admins": 1}, role_map) == ()
