"""The tracked wear estimate of an asset (issue 17): the newest record's depth from the profile
likelihoods of its run of records (:func:`dsp.wear.track`), stored with each analysis as
``wear.tracked`` and trended as ``wear_depth_tracked_um``.

Wear does not decrease, and between two records it grows by at most ``RATE_FACTOR`` times the
twin curve's fastest wear rate at the reference condition (a load of 1.5 x the nominal wears about
twice as fast; the factor leaves room for a twin that is slow) over the hours between them:
operating hours when both records give them, else the time between their ``recorded_at`` (an upper
bound of the running time). Only the last ``TRACK_WINDOW`` records with a likelihood enter: the
growth bound lets older ones say little about now, and the upload stays O(1).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Sequence

import numpy as np

from dsp.wear import LOGLIK_GRID_UM, CurveArrays, track

TRACK_WINDOW = 20
MIN_RECORDS = 3
RATE_FACTOR = 3.0


@dataclass(frozen=True, slots=True)
class RunPoint:
    """One analysis of the run: when, its operating hours (None: not given), its likelihood profile
    on :data:`dsp.wear.LOGLIK_GRID_UM` (None: no depth was stated)."""

    recorded_at: datetime
    operating_hours: float | None
    loglik: list[float] | None


def max_rate_um_per_h(curve: CurveArrays) -> float:
    """``RATE_FACTOR`` x the curve's fastest growth of depth per operating hour."""
    d, h = np.asarray(curve.depth_um, float), np.asarray(curve.hours, float)
    ok = np.isfinite(h)
    slope = np.diff(d[ok]) / np.maximum(np.diff(h[ok]), 1e-9)
    slope = slope[np.isfinite(slope) & (slope > 0)]
    return RATE_FACTOR * float(slope.max()) if slope.size else 1.0


def loglik_of(wear: dict[str, Any] | None) -> list[float] | None:
    """The stored profile of an analysis's ``wear`` object, when it states a depth on today's grid."""
    if not wear or wear.get("depth_um") is None:
        return None
    ll = wear.get("loglik")
    if isinstance(ll, str):
        ll = json.loads(ll)
    if not ll or len(ll.get("value") or []) != LOGLIK_GRID_UM.size:
        return None
    return list(ll["value"])


def tracked(run: Sequence[RunPoint], rate_um_per_h: float) -> dict[str, Any] | None:
    """``wear.tracked`` of the newest point of ``run`` (oldest first): {depth_um, ci95_um,
    records}, or None before ``MIN_RECORDS`` records with a likelihood (or when the newest has none)."""
    points = [p for p in run if p.loglik is not None][-TRACK_WINDOW:]
    if len(points) < MIN_RECORDS or run[-1].loglik is None:
        return None
    hours = _elapsed_hours(points)
    t = track(np.array([p.loglik for p in points]), hours, rate_um_per_h)
    return {"depth_um": t.depth_um, "ci95_um": list(t.ci95_um), "records": t.records}


def _elapsed_hours(points: Sequence[RunPoint]) -> np.ndarray:
    """A clock for the points: cumulative operating hours where consecutive points both give them,
    else the wall-clock hours between them."""
    out = [0.0]
    for a, b in zip(points, points[1:]):
        if a.operating_hours is not None and b.operating_hours is not None:
            step = b.operating_hours - a.operating_hours
        else:
            step = (b.recorded_at - a.recorded_at).total_seconds() / 3600
        out.append(out[-1] + max(0.0, step if math.isfinite(step) else 0.0))
    return np.array(out)
