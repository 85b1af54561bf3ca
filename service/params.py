"""Parsing of query and form parameters that arrive as text (ISO 8601 times, numbers): one
:class:`service.errors.InvalidInput` (422) that quotes the bad value."""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated

from annotated_types import Ge, Le

from service.errors import InvalidInput

DB_INT_MAX = 2**31 - 1
#: An integer of a path, a query or a body that reaches the database (ids, offsets, counts): the
#: tables' integer columns are PostgreSQL INTEGER (32-bit signed; SQLite's are 64-bit), and a value
#: beyond overflows inside the driver (a 500) instead of a 422 naming the parameter. Every such
#: integer takes this type (no table holds two billion rows), narrowed further where it has a
#: smaller sane range.
DbInt = Annotated[int, Ge(-DB_INT_MAX - 1), Le(DB_INT_MAX)]


def parse_time(name: str, value: str | None) -> datetime | None:
    """An ISO 8601 time in UTC (naive means UTC); None for an empty value."""
    if value is None or value == "":
        return None
    try:
        t = datetime.fromisoformat(value)
    except ValueError:
        raise InvalidInput(f"{name}={value!r} is not an ISO 8601 time, e.g. 2026-12-01T08:00:00Z") from None
    try:
        return t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t.astimezone(timezone.utc)
    except OverflowError:  # year 1 east of UTC, or year 9999 west of it
        raise InvalidInput(f"{name}={value!r} is out of range: in UTC it is before year 1 or after year 9999") from None


#: Times taken (records, inspections, schedule anchors): the epoch (before it no digital record)
#: to 2200 (times stay representable in every time zone and bucket arithmetic, and a schedule's
#: periods from its anchor to now stay few).
TIME_BOUNDS = (datetime(1970, 1, 1, tzinfo=timezone.utc), datetime(2200, 1, 1, tzinfo=timezone.utc))


def check_time(name: str, value: datetime) -> datetime:
    """``value`` in UTC, when within :data:`TIME_BOUNDS`; else :class:`InvalidInput` quoting it."""
    try:
        t = value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)
    except OverflowError:  # year 1 east of UTC, or year 9999 west of it
        t = None
    lo, hi = TIME_BOUNDS
    if t is None or not lo <= t < hi:
        raise InvalidInput(f"{name}={value.isoformat()!r} is outside its bounds: give a time from 1970-01-01 to "
                           "before 2200-01-01 (UTC)")
    return t


def parse_float(name: str, value: str | None) -> float | None:
    """A number; None for an empty value."""
    if value is None or value.strip() == "":
        return None
    try:
        return float(value)
    except ValueError:
        raise InvalidInput(f"{name}={value!r} is not a number") from None


def parse_bool(name: str, value: str | None) -> bool:
    """A form's boolean: true/false, 1/0, yes/no, on (a checkbox); False for an empty value."""
    if value is None or value.strip() == "":
        return False
    v = value.strip().lower()
    if v in ("true", "1", "yes", "on"):
        return True
    if v in ("false", "0", "no", "off"):
        return False
    raise InvalidInput(f"{name}={value!r} is not a boolean: give true or false")
