"""Sensor positions and several sensors of one record from one dynamic solution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.dynamics import Sensor
from twin.errors import SpecError
from twin.sensors import position_label, sensor_of
from twin.synthesis import SynthesisSpec, synthesize


def test_positions_parse_to_weights() -> None:
    assert sensor_of("driven_y") == Sensor()
    tilted = sensor_of("0.98*driven_y + 0.17*driven_z")
    assert tilted.weights == (("driven_y", 0.98), ("driven_z", 0.17))
    assert sensor_of({"driver_z": 1.0, "driver_y": -0.5}).weights == (("driver_z", 1.0), ("driver_y", -0.5))
    assert sensor_of(position_label(tilted)) == tilted
    for bad in ("dte", "driven_y +", "2**driven_y", {"driven_y": math.nan}, {}, 3):
        with pytest.raises(SpecError):
            sensor_of(bad)


def test_several_sensors_share_speed_and_differ_in_path_and_noise() -> None:
    period = np.sin(2 * np.pi * np.arange(256) / 256) + 0.3 * np.sin(4 * np.pi * np.arange(256) / 256)
    spec = SynthesisSpec(duration_s=2.0, fs_hz=8000.0, snr_db=20.0, path_seed=4, seed=9)
    one = synthesize(period, 5.0, 20, spec)
    three = synthesize(np.stack([period, 0.5 * period, period]), 5.0, 20, spec)
    assert np.array_equal(one.vibration, three.vibration)  # the first sensor is the one-sensor record
    assert np.array_equal(one.tacho, three.tacho) and len(three.more_vibration) == 2
    same_period_other_sensor = three.more_vibration[1]
    # another path and another noise: not a copy, yet the same mesh (correlated at the mesh's lines)
    assert not np.allclose(same_period_other_sensor, one.vibration)
    spectrum = [np.abs(np.fft.rfft(x)) for x in (one.vibration, same_period_other_sensor)]
    mesh_bin = int(round(100.0 * 2.0))  # 5 Hz x 20 teeth over 2 s
    for s in spectrum:
        assert s[mesh_bin - 3:mesh_bin + 4].max() > 20 * np.median(s)


def test_curve_reads_every_position_from_the_same_solves() -> None:
    from twin.curves import CurveSettings, twin_curve, wear_states
    from twin.dynamics import default_dynamics_spec
    from twin.geometry import mesh_geometry
    from twin.presets import preset

    box = preset("paper-gb2-stage1")
    pair, op = box.stage(0), box.stage_operating_point(0)
    geom = mesh_geometry(pair)
    spec = default_dynamics_spec(geom, pair)
    states = wear_states(geom, pair, op, box.lubricant, depths_m=[0.0, 8e-6])
    quick = CurveSettings(harmonics=6, steps_per_mesh=256, slices=40)
    more = (sensor_of("driver_z"), sensor_of("0.98*driven_y + 0.17*driven_z"))
    one = twin_curve(geom, pair, op, box.lubricant, states, spec, settings=quick)
    many = twin_curve(geom, pair, op, box.lubricant, states, spec, settings=quick, more_sensors=more)
    assert np.array_equal(one.amplitudes_m_s2, many.amplitudes_m_s2) and one.more_amplitudes_m_s2 is None
    assert many.more_amplitudes_m_s2.shape == (2, 6, 2) and many.input_hash != one.input_hash
    alone = twin_curve(geom, pair, op, box.lubricant, states, spec, more[0], settings=quick)
    np.testing.assert_allclose(many.more_amplitudes_m_s2[0], alone.amplitudes_m_s2, rtol=1e-9)
    # another position sees another harmonic pattern, not a scaled copy of driven_y's
    ratio = many.more_amplitudes_m_s2[0] / many.amplitudes_m_s2
    assert np.ptp(np.log(ratio[:, 1])) > 0.1
