"""The baseline data the change and local-fault tests need, kept in each analysis's stored
``measured`` JSON: every analysis keeps its change features (``change_features``, about 60 values
with their segments); a record uploaded as a calibration baseline also keeps its shaft averages
(``shaft_averages``, each TSA at most ``STORED_TSA_POINTS`` long), so an upload is tested against
the asset's baselines without reading their raw files."""

from __future__ import annotations

from typing import Any

from dsp.analysis import BaselineData, Measurement
from dsp.change import FeatureSet
from dsp.errors import DSPError
from dsp.localfault import ShaftReference

#: Points of a stored baseline TSA: orders up to 1024 (17 mesh harmonics of 59 teeth), ~40 kB of JSON
#: for two shafts.
STORED_TSA_POINTS = 2048


def keep_shaft_averages(measured: dict[str, Any], m: Measurement) -> None:
    """Store the record's shaft averages in its ``measured`` (for a baseline record)."""
    measured["shaft_averages"] = [r.to_dict() for r in m.shaft_references(STORED_TSA_POINTS)]


def baseline_data(measured: list[dict[str, Any]]) -> list[BaselineData]:
    """The baselines' stored data; what a stored analysis lacks (or cannot be read) is left out."""
    out = []
    for m in measured:
        feats = shafts = None
        try:
            feats = FeatureSet.from_dict(m["change_features"]) if m.get("change_features") else None
        except DSPError:
            feats = None
        try:
            shafts = tuple(ShaftReference.from_dict(d) for d in m.get("shaft_averages") or [])
        except DSPError:
            shafts = ()
        if feats is not None or shafts:
            out.append(BaselineData(feats, shafts or ()))
    return out


def local_fault_of(measured: dict[str, Any]) -> bool:
    """The stored local-fault finding of an analysis (False for analyses from before it was kept)."""
    return bool(measured.get("local_fault_found", False))
