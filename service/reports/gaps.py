"""What an asset's page or report cannot show, said in words: an asset whose
records have no wear estimate (a machine its preset does not describe, a record off the model's
speed) still gets its page and its report, with whatever it has, and these sentences in place of
the wear depth, the trend and the projection."""

from __future__ import annotations

from typing import Any

from db.models import Analysis

#: A reason code of the wear estimate (dsp.states.REASON_CODES) and what the user can do about it.
REMEDIES = {
    "no_curve": "check the asset's preset or gear file and its operating range (the twin has no curve for the record)",
    "no_mesh": "check the tooth count and the speed: the modelled gear's mesh is not in the record",
    "speed_mismatch": "check the asset's operating range or the record's speed_rpm: the record runs off the model's speed",
    "poor_fit": "the twin does not explain the record's harmonics: check the sensor and the transfer path",
    "local_fault": "an impulsive local fault, which distributed wear cannot produce: inspect the gear",
}


def wear_missing(latest: Analysis | None) -> str | None:
    """Why the latest record has no wear depth, in one sentence (None when it has one)."""
    if latest is None:
        return "No record yet: upload one to get a wear estimate."
    if latest.wear_depth_um is not None:
        return None
    wear = (latest.payload or {}).get("wear") or {}
    code = wear.get("reason_code")
    reason = wear.get("reason") or "the analysis gave no wear estimate"
    remedy = REMEDIES.get(code or "")
    return (f"No wear estimate for the latest record (state {wear.get('state') or latest.state or 'no_model'}"
            f"{', ' + code if code else ''}): {reason}" + (f"; {remedy}." if remedy else "."))


def missing(latest: Analysis | None, rate: dict[str, Any], spectrum: bool) -> list[str]:
    """Every sentence of what the page or report lacks: the wear depth, the projection, the spectrum."""
    out = []
    why = wear_missing(latest)
    if why:
        out.append(why)
    if rate.get("hours_to_limit") is None:
        points = rate.get("points", 0)
        out.append(f"No projection to the wear limit: {rate.get('note') or 'not available'} "
                   f"({points} wear estimate{'' if points == 1 else 's'} on record).")
    if latest is not None and not spectrum:
        out.append(f"No spectrum of the latest record (record {latest.record_id}): its plot data are not stored; "
                   "`gearwatch reanalyze` computes them from the raw file.")
    return out
