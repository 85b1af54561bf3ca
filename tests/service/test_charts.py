"""The pages' hand-made SVG charts: well-formed, accessible, showing what they say."""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from xml.etree import ElementTree

from service.web import charts

NS = "{http://www.w3.org/2000/svg}"


def _plot(teeth: int = 10) -> dict:
    amp = [0.01] * (5 * teeth + 4)
    for k in range(1, 6):
        amp[k * teeth] = 0.1 * k
    return {"teeth": teeth, "order_spectrum": {"amplitude": amp, "mesh_orders": [k * teeth for k in range(1, 6)]}}


def test_nice_ticks() -> None:
    assert charts.nice_ticks(0, 1) == [0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
    assert charts.nice_ticks(0, 23) == [0, 5, 10, 15, 20]
    assert charts.nice_ticks(3, 3) == [3]


def test_order_spectrum_marks_every_harmonic_and_expectation() -> None:
    svg = charts.order_spectrum(_plot(), [0.1, 0.2, 0.3, 0.4], "a <title> & more", "Order spectrum")
    root = ElementTree.fromstring(svg)
    assert root.get("role") == "img" and root.get("aria-label") == "Order spectrum"
    assert len(list(root.iter(f"{NS}circle"))) == 5 + 1  # the harmonics and the legend's dot
    diamonds = [p for p in root.iter(f"{NS}path") if p.get("fill") == "none"]
    assert len(diamonds) == 4 + 1
    texts = [t.text for t in root.iter(f"{NS}text")]
    assert "a <title> & more" in texts and "5×" in texts and "twin expectation" in texts
    stems = next(p for p in root.findall(f"{NS}path") if p.get("stroke") == "#4d4d4d").get("d")
    assert stems.count("M") == 5 * 10 + 4


def test_wear_trend_with_and_without_points() -> None:
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
    points = [{"t": (t0 + timedelta(days=d)).isoformat(), "value": 0.5 * d, "lo": 0.5 * d - 0.3, "hi": 0.5 * d + 0.3}
              for d in range(10)]
    rate = {"calendar_hours_to_limit": 240.0, "current_depth_um": 4.5}
    root = ElementTree.fromstring(charts.wear_trend(points, [5, 10, 15], 20, rate, "gb <1>", "Wear"))
    texts = [t.text for t in root.iter(f"{NS}text")]
    assert {"mild", "moderate", "severe", "wear limit 20 µm", "gb <1>"} <= set(texts)
    assert "2026-01-01" in texts  # day ticks over the 19 days to the projected limit
    assert len(list(root.iter(f"{NS}circle"))) == 10
    assert len(root.find(f"{NS}polyline").get("points").split()) == 10
    empty = ElementTree.fromstring(charts.wear_trend([], [5, 10, 15], 20, None, "t", "Wear"))
    assert "no wear estimates yet" in [t.text for t in empty.iter(f"{NS}text")]
