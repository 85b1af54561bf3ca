"""Twin curves and synthetic records."""

from __future__ import annotations

import numpy as np
import pytest

from twin.curves import CurveSettings, curve_grid, fingerprint, horizon_settings, twin_curve, wear_states
from twin.dynamics import MeshExcitation, default_dynamics_spec
from twin.errors import SpecError
from twin.geometry import mesh_geometry
from twin.presets import preset
from twin.shooting import steady_response
from twin.spec import Gear, GearPair, Lubricant, OperatingPoint
from twin.stiffness import StiffnessSettings, mesh_stiffness
from twin.synthesis import SynthesisSpec, synthesize
from twin.wear import WearSettings, simulate_wear

HOURS = [0, 180, 360, 540, 720]


@pytest.fixture(scope="module")
def stage1():
    box = preset("paper-gb2-stage1")
    pair = box.stage(0)
    geom = mesh_geometry(pair)
    op = box.stage_operating_point(0)
    return pair, geom, op, box.lubricant, default_dynamics_spec(geom, pair)


@pytest.fixture(scope="module")
def states(stage1):
    pair, geom, op, lub, _ = stage1
    return wear_states(geom, pair, op, lub, hours=HOURS)


@pytest.fixture(scope="module")
def full_curve(stage1, states):
    pair, geom, op, lub, spec = stage1
    return twin_curve(geom, pair, op, lub, states, spec)


@pytest.fixture(scope="module")
def paper_curve(stage1, states):
    pair, geom, op, lub, spec = stage1
    return twin_curve(geom, pair, op, lub, states, spec, settings=CurveSettings(wear_coupling="paper"))


def test_curve_carries_wear_information(full_curve) -> None:
    """Between successive states at least one harmonic moves by >= 3 %."""
    a = full_curve.amplitudes_m_s2
    change = np.abs(np.diff(a, axis=1)) / a[:, :-1]
    assert np.all(change.max(axis=0) >= 0.03)
    assert full_curve.wear_depth_um[0] == 0 and np.all(np.diff(full_curve.wear_depth_um) > 0)


def test_curve_is_one_to_one_over_its_range(stage1) -> None:
    """On a fine depth grid over the curve's range some harmonic is strictly monotonic, so no two
    wear depths share a harmonic vector (what the DSP inversion needs)."""
    pair, geom, op, lub, spec = stage1
    depths = np.linspace(0, 10e-6, 11)
    curve = twin_curve(geom, pair, op, lub, wear_states(geom, pair, op, lub, depths_m=depths), spec,
                       settings=CurveSettings(steps_per_mesh=256))
    d = np.diff(curve.amplitudes_m_s2, axis=1)
    assert any(np.all(row < 0) or np.all(row > 0) for row in d)


def test_full_coupling_trends(full_curve) -> None:
    """Full coupling, 0 -> 720 h: harmonics 1 and 3 rise, 2 and 4 fall.

    At 200 Hz the mesh runs far below the 1.9-7.7 kHz modes, so the transmission error moves the
    gears almost rigidly and leaves ~1 N of mesh-force fluctuation; the sensor is dominated by the
    friction force turning over at the pitch line (zero friction leaves 5 % of h1). Wear at the
    pinion root shifts load along the path and so reshapes that friction excitation; the static
    TE's 2nd harmonic doubles while its 1st falls 3 % (docs/model.md, section 6). The paper
    reports all four rising (Fig. 14, 18): gearwatch agrees for h1 and h3 only.
    """
    assert full_curve.trends() == ["rises", "falls", "rises", "falls"]
    first = full_curve.amplitudes_m_s2[:, -1] / full_curve.amplitudes_m_s2[:, 0]
    assert first == pytest.approx([1.086, 0.962, 1.282, 0.906], abs=0.02)


def test_paper_coupling_pins_fig14(paper_curve, full_curve) -> None:
    """Paper Fig. 14 with the paper's coupling (thickness only): h1 and h4 rise, h2 and h3 fall,
    all by under 0.01 %: 10 um of wear changes the mesh stiffness by 1e-4 (docs/model.md, section 6)."""
    assert paper_curve.trends() == ["rises", "falls", "falls", "rises"]
    rel = np.abs(paper_curve.amplitudes_m_s2[:, -1] / paper_curve.amplitudes_m_s2[:, 0] - 1)
    assert np.all(rel < 1e-4)
    np.testing.assert_allclose(paper_curve.amplitudes_m_s2[:, 0], full_curve.amplitudes_m_s2[:, 0], rtol=1e-12)


def test_friction_dominates_the_sensor(stage1, states) -> None:
    pair, geom, op, lub, spec = stage1
    settings = CurveSettings(steps_per_mesh=256)
    with_mu = twin_curve(geom, pair, op, lub, states[:1], spec, settings=settings).amplitudes_m_s2[:, 0]
    no_mu = twin_curve(geom, pair, op, lub, states[:1], spec.with_values({"friction_coefficient": 0.0}),
                       settings=settings).amplitudes_m_s2[:, 0]
    assert no_mu[0] < 0.1 * with_mu[0]


def test_hash_covers_inputs(stage1, states, full_curve) -> None:
    pair, geom, op, lub, spec = stage1
    assert full_curve.input_hash == twin_curve(geom, pair, op, lub, states, spec).input_hash
    quick = CurveSettings(steps_per_mesh=128)
    other = twin_curve(geom, pair, op, lub, states[:2], spec.with_values({"friction_coefficient": 0.06}), settings=quick)
    same = twin_curve(geom, pair, op, lub, states[:2], spec, settings=quick)
    assert other.input_hash != same.input_hash
    assert fingerprint(pair, 1.0) != fingerprint(pair, 1.0000001)


def test_depth_states_scale_the_reference_map(stage1) -> None:
    pair, geom, op, lub, _ = stage1
    s = wear_states(geom, pair, op, lub, depths_m=[0, 4e-6, 8e-6])
    assert [x.max_depth_m for x in s] == pytest.approx([0, 4e-6, 8e-6])
    assert 0 < s[1].hours < s[2].hours < 720
    with pytest.raises(SpecError, match="depths_um"):
        wear_states(geom, pair, op, lub, depths_m=[5e-6, 1e-6])
    with pytest.raises(SpecError, match="exactly one"):
        wear_states(geom, pair, op, lub)


def test_grid_interpolates_and_flags_outside(stage1, states) -> None:
    pair, geom, op, lub, spec = stage1
    settings = CurveSettings(steps_per_mesh=128)
    grid = curve_grid(geom, pair, op, lub, states[:2], spec, [150, 250], [300, 500], settings=settings)
    assert grid.amplitudes_m_s2.shape == (2, 2, 4, 2)
    corner, inside = grid.at(150, 300)
    assert inside and corner == pytest.approx(grid.amplitudes_m_s2[0, 0])
    mid, inside = grid.at(200, 400)
    assert inside and np.all(mid > 0)
    _, inside = grid.at(400, 400)
    assert not inside
    with pytest.raises(SpecError, match="speeds_rpm"):
        curve_grid(geom, pair, op, lub, states[:1], spec, [250, 150], [300], settings=settings)


def test_synthesis_ground_truth_and_paths(stage1) -> None:
    pair, geom, op, lub, spec = stage1
    exc = MeshExcitation.from_stiffness(mesh_stiffness(geom, pair, op, StiffnessSettings(points_per_mesh=512)), geom)
    period = steady_response(exc, spec, geom, pair, op).sensor_m_s2
    shaft_hz = op.speed_rad_s / (2 * np.pi)
    base = dict(duration_s=8.0, fs_hz=12800.0, snr_db=60.0, speed_fluctuation_pct=0.0, other_mesh_orders=(213.3,))
    a = synthesize(period, shaft_hz, 59, SynthesisSpec(**base, path_seed=3, seed=1))
    b = synthesize(period, shaft_hz, 59, SynthesisSpec(**base, path_seed=3, seed=2))
    c = synthesize(period, shaft_hz, 59, SynthesisSpec(**base, path_seed=4, seed=1))
    np.testing.assert_array_equal(a.path_gains, b.path_gains)  # same machine, same path
    assert not np.array_equal(a.path_gains, c.path_gains)
    assert not np.array_equal(a.vibration, b.vibration)  # other noise
    # mesh line where the truth says, its harmonics clear of the noise floor
    spec_a = np.abs(np.fft.rfft(a.vibration * np.hanning(a.vibration.size)))
    f = np.fft.rfftfreq(a.vibration.size, 1 / a.fs_hz)
    floor = np.median(spec_a)
    for k in range(1, 5):
        i = np.argmin(abs(f - k * a.mesh_frequency_hz))
        assert spec_a[i - 2:i + 3].max() > 100 * floor
    # the tacho: one rising edge per revolution of the reference shaft
    edges = np.flatnonzero(np.diff((a.tacho > 2.5).astype(int)) == 1)
    assert np.diff(edges).mean() / a.fs_hz == pytest.approx(1 / shaft_hz, rel=1e-3)
    assert a.mesh_frequency_hz == pytest.approx(200.558, rel=1e-5) and a.mesh_order == 59


def test_synthesis_snr_and_errors(stage1) -> None:
    period = np.sin(2 * np.pi * np.arange(256) / 256)
    rec = synthesize(period, 10.0, 20, SynthesisSpec(duration_s=4.0, fs_hz=8000.0, snr_db=10.0, speed_fluctuation_pct=0.0))
    clean = synthesize(period, 10.0, 20, SynthesisSpec(duration_s=4.0, fs_hz=8000.0, snr_db=200.0, speed_fluctuation_pct=0.0))
    noise = rec.vibration.astype(float) - clean.vibration.astype(float)
    snr = 10 * np.log10(np.mean(clean.vibration.astype(float) ** 2) / np.mean(noise**2))
    assert snr == pytest.approx(10.0, abs=0.2)
    with pytest.raises(SpecError, match="fs_hz"):
        synthesize(period, 10.0, 20, SynthesisSpec(duration_s=1.0, fs_hz=300.0))
    with pytest.raises(SpecError, match="seed"):
        SynthesisSpec(duration_s=1.0, fs_hz=1000.0, seed=-1)
    with pytest.raises(SpecError, match="duration_s"):
        SynthesisSpec(duration_s=0.0, fs_hz=1000.0)


def test_long_horizons_update_the_wear_less_often_at_the_same_depths() -> None:
    """A depth-target run over a long horizon caps its update interval at a quarter of its grid
    interval (horizon_settings) instead of 36 h: on the light-load spur rig (2.5 N m, 11520 h, a
    coarse grid) its depth maps agree with the 36 h cap's within 1 % in depth and 0.5 % in shape
    at every grid hour, with a quarter of the updates; horizons up to 2880 h are unchanged."""
    pair = GearPair(Gear(32), Gear(80), 1.5e-3, 0.0, 12e-3)
    geom = mesh_geometry(pair)
    op = OperatingPoint.from_rpm(1800.0, 2.5)
    coarse = WearSettings(profile_cells=10, width_cells=6)
    assert horizon_settings(coarse, 2880.0) is coarse
    hours = np.linspace(11520.0 / 20, 11520.0, 20)
    fine = simulate_wear(geom, pair, op, Lubricant(), hours, coarse)
    fast = simulate_wear(geom, pair, op, Lubricant(), hours, horizon_settings(coarse, 11520.0))
    assert fast.updates * 4 <= fine.updates
    for a, b in zip(fine.depth_m, fast.depth_m):
        assert b.max() == pytest.approx(a.max(), rel=0.01)
        assert np.abs(b / b.max() - a / a.max()).max() < 0.005
