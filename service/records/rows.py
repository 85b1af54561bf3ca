"""An analysis as a stored row: its payload, its trend metrics and the columns read from its wear,
stamped with the code version that made it."""

from __future__ import annotations

import math
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.documents import AnalysisDocument, analysis_document, set_document
from db.models import Analysis, Record
from dsp.states import UNEXPLAINED

from service.errors import NotFound

try:
    CODE_VERSION = version("gearwatch")
except PackageNotFoundError:  # running from a source tree that is not installed
    CODE_VERSION = "0.0.0+source"

#: Mesh harmonics an analysis reports, and keeps as trend metrics (``h1`` ...).
REPORTED_HARMONICS = 4


def analysis_of(s: Session, record_id: int) -> Analysis:
    """The stored analysis of a record; :class:`NotFound` when it has none."""
    row = s.scalar(select(Analysis).where(Analysis.record_id == record_id))
    if row is None:
        raise NotFound(f"record {record_id} has no analysis; run `gearwatch reanalyze`")
    return row


def metrics_of(payload: dict[str, Any]) -> dict[str, list[float]]:
    """Trend metrics of an analysis: name -> [value, lo, hi] (lo = hi = value without an interval)."""
    out: dict[str, list[float]] = {}
    wear = payload.get("wear")
    if wear and wear.get("depth_um") is not None:  # no depth, no point in the trends and rollups
        out["wear_depth_um"] = [wear["depth_um"], wear["ci95_um"][0], wear["ci95_um"][1]]
        if wear.get("p_over_limit") is not None:  # the probability the wear is past the asset's limit
            out["p_over_limit"] = [wear["p_over_limit"]] * 3
        t = wear.get("tracked")
        if t:
            out["wear_depth_tracked_um"] = [t["depth_um"], t["ci95_um"][0], t["ci95_um"][1]]
    if wear and wear.get("state") is not None:
        # the model applies but does not explain the record (a poor fit, a local fault): a number, so
        # that an alarm rule can judge it and a trend count it
        out["unexplained"] = [1.0 if wear["state"] == UNEXPLAINED else 0.0] * 3
    lf = payload.get("local_fault")
    if lf is not None:
        # the damaged tooth's window over the median one when the test finds a tooth, else 0: the
        # rule on it alerts on the finding, and its level picks the strength worth an alarm
        v = lf.get("severity_db") if lf.get("found") else 0.0
        if v is not None and math.isfinite(v):
            out["local_fault_severity_db"] = [v] * 3
    for name, v in (payload.get("indicators") or {}).items():
        if v is not None and math.isfinite(v):
            out[name] = [v, v, v]
    for h in payload.get("harmonics") or []:
        if 1 <= h["k"] <= REPORTED_HARMONICS:
            out[f"h{h['k']}"] = [h["amplitude"]] * 3
    v = (payload.get("vibration_level") or {}).get("velocity_rms_mm_s")
    if v is not None:
        out["velocity_rms_mm_s"] = [v, v, v]
    # every sensor of a record of several: its mesh harmonics, level and own wear estimate, by channel
    for e in payload.get("sensors") or []:
        name = e["channel"]
        for k, a in enumerate((e.get("amplitude") or [])[:REPORTED_HARMONICS], 1):
            out[f"{name}.h{k}"] = [a] * 3
        for key in ("rms", "mesh_snr_db"):
            if e.get(key) is not None and math.isfinite(e[key]):
                out[f"{name}.{key}"] = [e[key]] * 3
    for e in (wear or {}).get("per_channel") or []:
        if e.get("depth_um") is not None:
            out[f"{e['channel']}.wear_depth_um"] = [e["depth_um"], *e["ci95_um"]]
    return out


#: what the row keeps of a measurement: what a re-estimate reads (``service.records.calibration``);
#: the rest (the change features, a baseline's shaft averages) is in the document only
ROW_MEASURED = ("amplitude", "stderr", "mesh_found", "fm4", "shaft_hz", "speed_error", "warnings", "local_fault_found")


def row_columns(payload: dict[str, Any], measured: dict[str, Any] | None, key: str | None) -> dict[str, Any]:
    """Every column of an analysis row but its record's (``record_id``, ``asset_id``,
    ``recorded_at``) and its document's name, from its payload, its measurement and its curve key."""
    wear = payload.get("wear")
    depth = None if wear is None else wear["depth_um"]
    return {
        "metrics": metrics_of(payload),
        "measured": None if measured is None else {k: measured[k] for k in ROW_MEASURED if k in measured},
        "state": None if wear is None else wear["state"],
        "wear_depth_um": depth,
        "wear_lo_um": None if depth is None else wear["ci95_um"][0],
        "wear_hi_um": None if depth is None else wear["ci95_um"][1],
        "calibrated": bool(depth is not None and wear.get("calibrated")),
        "state_probability": None if depth is None else wear.get("state_probability"),
        "p_over_limit": None if depth is None else wear.get("p_over_limit"),
        "loglik": None if wear is None else _profile(wear.get("loglik")),
        "fitted_torque_nm": _number(((wear or {}).get("operating_point") or {}).get("torque_nm")),
        "speed_rpm": _number((payload.get("speed") or {}).get("shaft_rpm")),
        "change_p_value": _number((payload.get("change") or {}).get("p_value")),
        "code_version": CODE_VERSION,
        "curve_hash": key,
        "created_at": datetime.now(timezone.utc),
    }


def fill_row(row: Analysis, payload: dict[str, Any], measured: dict[str, Any] | None, key: str | None,
             views: bytes | None) -> None:
    """Set every column of an analysis row (:func:`row_columns`) and its document (``db.documents``:
    the payload, the whole measurement and the view data, written to the blob store when the row is
    flushed)."""
    set_document(row, AnalysisDocument(payload, measured, views))
    for name, value in row_columns(payload, measured, key).items():
        setattr(row, name, value)


def refill_row(row: Analysis, payload: dict[str, Any], key: str | None) -> None:
    """:func:`fill_row` with a new payload of the same measurement: the document's measurement and
    view data stay."""
    doc = analysis_document(row)
    fill_row(row, payload, doc.measured if not doc.expired else row.measured, key, doc.views)


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _profile(ll: Any) -> dict[str, Any] | None:
    """A likelihood profile the compact column can hold (depths and values paired), else None."""
    if not isinstance(ll, dict):
        return None
    depth, value = ll.get("depth_um"), ll.get("value")
    if not (isinstance(depth, list) and isinstance(value, list) and len(depth) == len(value) >= 2):
        return None
    return {"depth_um": depth, "value": value}


def analysis_row(record: Record, payload: dict[str, Any], measured: dict[str, Any], key: str | None,
                 views: bytes | None) -> Analysis:
    """A new analysis row of ``record``."""
    row = Analysis(record_id=record.id, asset_id=record.asset_id, recorded_at=record.recorded_at)
    fill_row(row, payload, measured, key, views)
    return row
