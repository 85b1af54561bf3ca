"""Evaluation zones of broadband vibration velocity after ISO 20816-3 (formerly ISO 10816-3):
machines of group 2 (15-300 kW) on rigid foundations, r.m.s. velocity 10 Hz-1 kHz. The boundaries
are the standard's typical values for that group; an asset's ``sensor`` may set its own
(``iso20816_boundaries_mm_s``: three increasing values A/B, B/C, C/D)."""

from __future__ import annotations

import math
from typing import Any

GROUP2_RIGID_MM_S = (1.4, 2.8, 4.5)
ZONES = ("A", "B", "C", "D")
MEANING = {"A": "newly commissioned", "B": "unrestricted long-term operation", "C": "restricted operation",
           "D": "damage may occur"}


def zone(velocity_rms_mm_s: float | None, boundaries: tuple[float, float, float] = GROUP2_RIGID_MM_S) -> str | None:
    if velocity_rms_mm_s is None or not math.isfinite(velocity_rms_mm_s):
        return None
    for name, limit in zip(ZONES, boundaries):
        if velocity_rms_mm_s <= limit:
            return name
    return ZONES[-1]


def basis(sensor: dict[str, Any] | None) -> str:
    """What an asset's zones are after: the part and group of the standard, and the boundaries."""
    own = (sensor or {}).get("iso20816_boundaries_mm_s")
    bounds = tuple(own or GROUP2_RIGID_MM_S)
    which = ("ISO 20816-3 zones with this asset's own boundaries" if own else
             "ISO 20816-3, group 2 (15-300 kW), rigid foundation")
    return f"{which}: A/B {bounds[0]:g}, B/C {bounds[1]:g}, C/D {bounds[2]:g} mm/s r.m.s. (10 Hz-1 kHz)"


def level(payload: dict[str, Any], sensor: dict[str, Any] | None) -> dict[str, Any] | None:
    """The vibration level of an analysis with its zone, or None where the record has none."""
    vib = payload.get("vibration_level") or {}
    v = vib.get("velocity_rms_mm_s")
    if v is None:
        return None
    bounds = tuple((sensor or {}).get("iso20816_boundaries_mm_s") or GROUP2_RIGID_MM_S)
    z = zone(v, bounds)  # type: ignore[arg-type]
    return {"velocity_rms_mm_s": v, "band_hz": vib.get("band_hz"), "zone": z, "meaning": MEANING.get(z or ""),
            "boundaries_mm_s": list(bounds), "standard": "ISO 20816-3, group 2, rigid foundation"}
