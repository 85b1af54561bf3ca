"""Users of the identity provider, kept by issuer and subject: their grants are those their groups
mapped to at their last sign-in (the provider stays where people and groups are managed)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import User, utcnow

from service.access.identity import Identity


def signed_in_user(s: Session, identity: Identity) -> int:
    """The id of the user ``identity`` names, made on first sign-in, with its name and grants as
    the provider says now."""
    user = s.scalar(select(User).where(User.issuer == identity.issuer, User.subject == identity.subject))
    if user is None:
        user = User(issuer=identity.issuer, subject=identity.subject, name=identity.name, grants=[])
        s.add(user)
    user.name = identity.name
    user.grants = [g.public() for g in identity.grants]
    user.signed_in_at = utcnow()
    s.commit()
    return user.id
