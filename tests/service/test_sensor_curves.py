"""The analysis curve per sensor position: its key and its stored form."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dsp.errors import DSPError
from dsp.wear import CurveArrays
from twin.sensors import sensor_of

from service.analysis.pipeline import curve_from_bytes, curve_key, curve_to_bytes
from service.analysis.twin_views import resolve
from twin.curves import CurveSettings


def _curve(position: str, scale: float) -> CurveArrays:
    rng = np.random.default_rng(len(position))
    amp = scale * np.exp(rng.normal(size=(4, 3)))
    return CurveArrays(np.array([0.0, 5.0, 10.0]), np.array([0.0, 100.0, 300.0]), amp, amp[None] * 1.1, ("alt",),
                       np.array([100.0, 200.0]), np.stack([amp, 2 * amp]), 150.0, 200.0, "reach", position)


def test_positions_round_trip_and_keys() -> None:
    curve = replace(_curve("driven_y", 1.0), more=(_curve("driver_z", 0.3), _curve("0.98*driven_y + 0.17*driven_z", 2.0)))
    back = curve_from_bytes(curve_to_bytes(curve, "k"), "k")
    assert back.positions == curve.positions
    for p in curve.positions:
        np.testing.assert_array_equal(back.for_position(p).torque_amplitudes, curve.for_position(p).torque_amplitudes)
        np.testing.assert_array_equal(back.for_position(p).alternatives, curve.for_position(p).alternatives)
    with pytest.raises(DSPError, match="driver_x"):
        curve.for_position("driver_x")
    ctx = resolve("paper-gb2-stage1")
    settings = CurveSettings(harmonics=64)
    default = curve_key(ctx, settings)
    assert curve_key(replace(ctx, positions=(sensor_of("driven_y"),)), settings) == default
    two = curve_key(replace(ctx, positions=(sensor_of("driven_y"), sensor_of("driver_z"))), settings)
    swapped = curve_key(replace(ctx, positions=(sensor_of("driver_z"), sensor_of("driven_y"))), settings)
    assert len({default, two, swapped}) == 3
