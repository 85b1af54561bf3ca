"""The service's one error root; every user-facing failure of the shell is a :class:`ServiceError`."""

from __future__ import annotations


class ServiceError(Exception):
    """Root of the errors raised by :mod:`service`; the message says what to do."""


class GearFileError(ServiceError):
    """A gear file that cannot be read or parsed."""
