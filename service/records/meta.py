"""The form of an upload: its fields, their physical bounds, and the fields a stored record keeps
to be read again."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from db.models import Record

from service.errors import InvalidInput
from service.ingest.readers import FS_BOUNDS_HZ
from service.params import TIME_BOUNDS, parse_time

#: Bounds of the upload's form fields, inclusive: (low, high, unit); outside them the value is not a
#: physical one for a gearbox record (the README's table of upload fields lists them).
FIELD_BOUNDS: dict[str, tuple[float, float, str]] = {
    "fs": (FS_BOUNDS_HZ[0], FS_BOUNDS_HZ[1], "Hz"),
    "speed_rpm": (1.0, 1e5, "rpm"),
    "torque_nm": (0.0, 1e7, "N m"),
    "torque_uncertainty_pct": (0.1, 99.0, "%"),
    "operating_hours": (0.0, 1e6, "h"),
    "baseline_depth_um": (0.0, 1e3, "um"),
    "pulses_per_rev": (1, 10_000, "pulses"),
}
#: A torque this many times above or below the asset's nominal one is not its load.
TORQUE_FACTOR = 10.0


def check_bounds(name: str, value: float | None) -> None:
    """422 naming ``name`` and its bound when ``value`` (given) is not finite or outside
    :data:`FIELD_BOUNDS`."""
    if value is None:
        return
    lo, hi, unit = FIELD_BOUNDS[name]
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InvalidInput(f"{name}={value!r} is outside its bounds: {name} must be a number from {lo:g} to {hi:g} "
                           f"{unit}")


@dataclass(frozen=True, slots=True)
class UploadMeta:
    """The form fields of an upload (``None``: not given)."""

    recorded_at: datetime | None = None
    operating_hours: float | None = None
    speed_rpm: float | None = None
    torque_nm: float | None = None
    torque_uncertainty_pct: float | None = None
    baseline_depth_um: float | None = None
    fs: float | None = None
    vibration_channel: str | None = None
    tacho_channel: str | None = None
    pulses_per_rev: int = 1
    unit: str | None = None
    force_fs: bool = False
    filename: str = "upload"
    original_filename: str | None = None
    #: the operating point read beside the record (:func:`parse_context`)
    context: dict | None = None

    def check(self, nominal_torque_nm: float | None = None) -> None:
        """The bounds of every field (:data:`FIELD_BOUNDS`; the torque also within
        :data:`TORQUE_FACTOR` of the asset's nominal one, when given)."""
        for name in ("operating_hours", "speed_rpm", "torque_nm", "torque_uncertainty_pct", "baseline_depth_um", "fs",
                     "pulses_per_rev"):
            check_bounds(name, getattr(self, name))
        if self.torque_nm is not None and nominal_torque_nm is not None and nominal_torque_nm > 0:
            lo, hi = nominal_torque_nm / TORQUE_FACTOR, nominal_torque_nm * TORQUE_FACTOR
            if not lo <= self.torque_nm <= hi:
                raise InvalidInput(f"torque_nm={self.torque_nm!r} is outside its bounds: within {TORQUE_FACTOR:g}x of "
                                   f"the asset's nominal {nominal_torque_nm:.6g} N m, from {lo:.6g} to {hi:.6g} N m")
        lo_t, hi_t = TIME_BOUNDS
        if self.recorded_at is not None and not lo_t <= self.recorded_at < hi_t:
            raise InvalidInput(f"recorded_at={self.recorded_at.isoformat()!r} is outside its bounds: from "
                               f"{lo_t.isoformat()} to before {hi_t.isoformat()}")


#: The fields of a stored record that a correction may change (``PATCH .../records/{id}``), each
#: as the upload's form names it; a change is analysed again from the raw file.
AMENDABLE = ("speed_rpm", "torque_nm", "torque_uncertainty_pct", "operating_hours", "fs", "force_fs",
             "vibration_channel", "tacho_channel", "pulses_per_rev", "unit")

#: What a context entry may say, and how many entries a record's context may have.
CONTEXT_KEYS = frozenset({"value", "node", "at"})
MAX_CONTEXT_ENTRIES = 32


def parse_context(text: str | None) -> dict | None:
    """The upload's ``context`` field: a JSON object of named readings, each ``{"value": number or
    null, "node": text, "at": ISO 8601 time}`` (keys optional), e.g. the PLC's speed at the record's
    time; 422 quoting the bad part."""
    if not text:
        return None
    try:
        value = json.loads(text)
    except ValueError:
        raise InvalidInput(f"context={text[:200]!r} is not JSON: give an object such as "
                           '{"speed_rpm": {"value": 1480, "node": "ns=2;s=Speed", "at": "2026-01-01T00:00:00Z"}}') from None
    if not isinstance(value, dict) or len(value) > MAX_CONTEXT_ENTRIES:
        raise InvalidInput(f"context={text[:200]!r} must be a JSON object of at most {MAX_CONTEXT_ENTRIES} readings")
    for name, entry in value.items():
        if not isinstance(entry, dict) or not set(entry) <= CONTEXT_KEYS:
            raise InvalidInput(f"context[{name!r}]={entry!r} must be an object of {sorted(CONTEXT_KEYS)}")
        v = entry.get("value")
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
            raise InvalidInput(f"context[{name!r}].value={v!r} must be a finite number or null")
        for key in ("node", "at"):
            if entry.get(key) is not None and not isinstance(entry[key], str):
                raise InvalidInput(f"context[{name!r}].{key}={entry[key]!r} must be text")
        if entry.get("at"):
            parse_time(f"context[{name!r}].at", entry["at"])
    return value


def meta_of(record: Record) -> UploadMeta:
    """The reading options a stored record was uploaded with (to read its raw file again)."""
    ro = record.read_options or {}
    return UploadMeta(fs=ro.get("fs"), vibration_channel=ro.get("vibration_channel"),
                      tacho_channel=ro.get("tacho_channel"), pulses_per_rev=ro.get("pulses_per_rev") or 1,
                      unit=ro.get("unit"), force_fs=bool(ro.get("force_fs")), operating_hours=record.operating_hours,
                      speed_rpm=record.speed_rpm, torque_nm=record.torque_nm,
                      torque_uncertainty_pct=record.torque_uncertainty_pct, filename=record.filename)


def stored_read_options(meta: UploadMeta, vibration: str | None, tacho: str | None,
                        reading: dict[str, Any]) -> dict[str, Any]:
    """A record's ``read_options``: the form's reading fields (to read its raw file again, as
    :func:`meta_of` does), the channels taken and how the file was read (``reading``:
    :func:`service.ingest.readers.reading_of`)."""
    return {"fs": meta.fs, "force_fs": meta.force_fs, "vibration_channel": meta.vibration_channel,
            "tacho_channel": meta.tacho_channel, "pulses_per_rev": meta.pulses_per_rev, "unit": meta.unit,
            "vibration": vibration, "tacho": tacho, "reading": reading}


def differs(record: Record, meta: UploadMeta) -> list[str]:
    """The fields an upload of a stored record's bytes gives that differ from the record's (a
    corrected upload: :data:`AMENDABLE` and ``recorded_at``), in the form's order."""
    stored = meta_of(record)
    out = []
    if meta.recorded_at is not None and meta.recorded_at != record.recorded_at:
        out.append("recorded_at")
    for name in AMENDABLE:
        given, had = getattr(meta, name), getattr(stored, name)
        if name == "pulses_per_rev" and given == 1:  # the form's default: not given
            continue
        if given is None or given is False:
            continue
        same = (math.isclose(given, had, rel_tol=1e-9) if isinstance(given, float) and isinstance(had, float)
                else given == had)
        if not same:
            out.append(name)
    return out
