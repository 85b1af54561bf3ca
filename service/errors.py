"""The service's one error root; every user-facing failure of the shell is a :class:`ServiceError`."""

from __future__ import annotations


class ServiceError(Exception):
    """Root of the errors raised by :mod:`service`; the message says what to do. ``status`` is the
    HTTP status the API answers with (RFC 9457 problem+json), ``title`` its short name."""

    status = 400
    title = "Bad request"

    @property
    def headers(self) -> dict[str, str]:
        """Headers the answer carries besides the problem body (``Retry-After``, ...)."""
        return {}


class NotFound(ServiceError):
    status = 404
    title = "Not found"


class Conflict(ServiceError):
    status = 409
    title = "Conflict"


class Unauthorized(ServiceError):
    status = 401
    title = "Unauthorized"

    @property
    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": 'Bearer realm="gearwatch"'}  # a 401 names its scheme (RFC 9110)


class Forbidden(ServiceError):
    status = 403
    title = "Forbidden"


class InvalidInput(ServiceError):
    """A parameter with a bad value (the message quotes it)."""

    status = 422
    title = "Unprocessable content"


class NotAcceptable(ServiceError):
    status = 406
    title = "Not acceptable"


class GearFileError(ServiceError):
    """A gear file that cannot be read or parsed."""


class _RetryLater(ServiceError):
    """A refusal the client may repeat after ``retry_after_s`` seconds (the ``Retry-After`` header)."""

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s

    @property
    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}


class TooManyRequests(_RetryLater):
    status = 429
    title = "Too many requests"


class Unavailable(_RetryLater):
    status = 503
    title = "Service unavailable"


class ContentTooLarge(ServiceError):
    status = 413
    title = "Content too large"
