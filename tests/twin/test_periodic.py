"""The nonlinear periodic solver (shooting with Newton on the RK4 one-period map), back-side contact
across the backlash (Kahraman & Singh, J. Sound Vib. 1990) and the answer for a response that is
not period-1, checked against time marching (the reference) and the linear regime's properties."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from twin.curves import CurveSettings, twin_curve, wear_states
from twin.dynamics import EquationsOfMotion, MeshExcitation, Sensor, default_backlash_m, default_dynamics_spec
from twin.geometry import mesh_geometry
from twin.marching import march_periods, time_march
from twin.presets import preset
from twin.shooting import steady_response, steady_responses
from twin.spec import Gear, GearPair, Lubricant, OperatingPoint
from twin.stiffness import FlankWear, StiffnessSettings, mesh_stiffness
from twin.wear import simulate_wear

STEPS = 256

#: The paper's twin curve at 0, 10 and 20 um (harmonics 1-4 x states, m/s^2, 256 RK4 steps per mesh
#: period), computed with main's solver before back-side contact and Newton shooting were added.
PAPER_CURVE_BEFORE = np.array([[0.0529466721, 0.0593528143, 0.0632591975],
                               [0.0720655406, 0.0726280794, 0.0775175738],
                               [0.0266699959, 0.030848967, 0.0344538645],
                               [0.0434823701, 0.0425795928, 0.0466940145]])


def test_paper_curve_does_not_change() -> None:
    """At the paper's condition no slice opens: the answer is the linear periodic solution, as before,
    and affine in the torque (the linear regime's property, checked on the waveform)."""
    box = preset("paper-gb2-stage1")
    pair, op = box.stage(0), box.stage_operating_point(0)
    geom = mesh_geometry(pair)
    spec = default_dynamics_spec(geom, pair)
    states = wear_states(geom, pair, op, box.lubricant, depths_m=[0.0, 10e-6, 20e-6])
    curve = twin_curve(geom, pair, op, box.lubricant, states, spec, settings=CurveSettings(steps_per_mesh=STEPS))
    assert curve.solvers == ("periodic (linear shooting)",) * 3
    np.testing.assert_allclose(curve.amplitudes_m_s2, PAPER_CURVE_BEFORE, rtol=1e-8)

    exc = MeshExcitation.from_stiffness(mesh_stiffness(geom, pair, op, StiffnessSettings(points_per_mesh=2 * STEPS),
                                                       wear=states[2].wear), geom)
    r = [steady_response(exc, spec, geom, pair, replace(op, torque_nm=op.torque_nm * f)) for f in (1.0, 1.5, 2.0)]
    assert all(x.periodic and not x.contact_loss and not x.back_contact for x in r)
    assert all(x.floquet_multiplier < 1 for x in r)
    np.testing.assert_allclose(r[1].sensor_m_s2, (r[0].sensor_m_s2 + r[2].sensor_m_s2) / 2,
                               atol=1e-9 * np.abs(r[1].sensor_m_s2).max())


@pytest.fixture(scope="module")
def rig():
    """The light-load spur rig (32/80, m 1.5 mm, b 12 mm, 1800 rpm, 5 N m) with its 720 h wear map."""
    pair = GearPair(Gear(32), Gear(80), 1.5e-3, 0.0, 12e-3)
    geom = mesh_geometry(pair)
    op = OperatingPoint.from_rpm(1800.0, 5.0)
    wear = simulate_wear(geom, pair, op, Lubricant(), [720.0])
    spec = default_dynamics_spec(geom, pair)

    def excitation(depth_m: float) -> MeshExcitation:
        worn = FlankWear(wear.profile_s_m, wear.width_z_m, wear.depth_m[0] * depth_m / wear.depth_m[0].max())
        stiff = mesh_stiffness(geom, pair, op, StiffnessSettings(points_per_mesh=2 * STEPS), wear=worn)
        return MeshExcitation.from_stiffness(stiff, geom)

    return pair, geom, op, spec, excitation


def _approach(exc: MeshExcitation, geom, displacement: np.ndarray) -> np.ndarray:
    g = np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0]) * np.cos(geom.base_helix_angle_rad)
    g[[1, 4]] = np.array([1.0, -1.0]) * np.sin(geom.base_helix_angle_rad)
    return g @ displacement


def test_newton_agrees_with_marching_where_contact_is_lost(rig) -> None:
    """A worn flank (4 um) at 5 N m: slices open for over 10 % of the mesh period; time marching
    settles to period-1 and the Newton solution agrees with it on harmonics 1-4 within 1 %."""
    pair, geom, op, spec, excitation = rig
    exc = excitation(4e-6)
    periodic = steady_response(exc, spec, geom, pair, op)
    marched = time_march(exc, spec, geom, pair, op, tolerance=1e-6)
    assert periodic.solver.startswith("periodic (Newton shooting")
    assert periodic.periodic and periodic.floquet_multiplier < 1
    delta = _approach(exc, geom, marched.displacement_m)
    open_ = np.any((exc.stiffness_n[::2] > 0) & (exc.gap_n[::2] >= delta[:, None]), axis=1)
    assert open_.mean() > 0.10
    assert periodic.harmonics() == pytest.approx(marched.harmonics(), rel=0.01)


def test_back_flank_engages_at_a_tiny_load(rig) -> None:
    """A 10 um worn flank at 0.2 N m (the mean mesh force 4 % of the 5 N m one): the teeth separate
    and, with 5 um of backlash, strike the back flanks (negative mesh force), which bound the
    separation; with a wide backlash they fly further. Neither settles to period-1 within the
    bounded marching: ``periodic`` is False and the harmonics finite."""
    pair, geom, op, spec, excitation = rig
    exc = excitation(10e-6)
    light = replace(op, torque_nm=0.2)
    tight = steady_response(exc, replace(spec, backlash_m=5e-6), geom, pair, light, settle_periods=12)
    wide = steady_response(exc, replace(spec, backlash_m=1e-3), geom, pair, light, settle_periods=12)
    assert tight.back_contact and not wide.back_contact
    assert tight.mesh_force_n[0].min() < -5.0  # the back flank pushes (the drive side alone cannot pull)
    d_tight, d_wide = _approach(exc, geom, tight.displacement_m), _approach(exc, geom, wide.displacement_m)
    assert d_wide.min() < -5e-6 < d_tight.min() + 2e-6
    for r in (tight, wide):
        assert r.periods <= 12
        assert r.periodic is False and r.solver.startswith("time marching")
        assert np.all(np.isfinite(r.harmonics()))
    assert default_backlash_m(geom) == pytest.approx(2 / 3 * (0.06 + 0.0005 * 84 + 0.03 * 1.5) * 1e-3)


def test_points_solved_together_answer_as_each_alone(rig) -> None:
    """A 6 um worn flank of the rig at four loads and two specs, solved together (the linear solution
    shared between loads, continuation from a neighbouring point, the marching of those that still
    lose contact in one loop), gives each point's own answer: the same solver path, or for a point
    that continued from a neighbour the same period-1 orbit that marching then Newton finds alone,
    and harmonics within round-off."""
    pair, geom, op, spec, excitation = rig
    exc = excitation(6e-6)
    other = spec.with_values({"mesh_damping_ratio": 0.1})
    points = [(spec, replace(op, torque_nm=t)) for t in (2.0, 5.0, 20.0, 80.0)] + [(other, op)]
    together = steady_responses(exc, geom, pair, points)
    alone = [steady_response(exc, s, geom, pair, p) for s, p in points]
    continued = [r.solver.startswith("periodic (Newton shooting from a neighbouring point") for r in together]
    assert any(continued)  # the 5 N m point: alone it marches 4 periods before Newton converges
    for a, b, c in zip(together, alone, continued):
        if c:
            assert b.periodic and "marched periods" in b.solver
        else:
            assert a.solver == b.solver
    assert any(r.solver.startswith("periodic (linear") for r in alone)  # the heavy loads stay in contact
    assert any(not r.solver.startswith("periodic (linear") for r in alone)  # the light ones do not
    for a, b in zip(together, alone):
        np.testing.assert_allclose(a.harmonics(), b.harmonics(), rtol=1e-9)
        assert a.periodic == b.periodic


@pytest.mark.parametrize("steps", [37, 64])
def test_blocked_period_map_is_the_step_by_step_product(steps) -> None:
    """The one-period map and orbit composed in blocks (the last block padded where the period's
    steps are not a square) equal the maps applied one step after another, to round-off."""
    from twin.shooting import _Blocks, _orbit

    rng = np.random.default_rng(steps)
    p = np.eye(14) + 0.05 * rng.normal(size=(steps, 14, 14))
    q = rng.normal(size=(steps, 14, 2))
    x0 = rng.normal(size=(14, 2))
    phi, acc, xs, x = np.eye(14), np.zeros((14, 2)), [], x0
    for pn, qn in zip(p, q):
        phi, acc = pn @ phi, pn @ acc + qn
        xs.append(x)
        x = pn @ x + qn
    blocks = _Blocks.of(p, q)
    got_phi, got_acc = blocks.compose()
    np.testing.assert_allclose(got_phi, phi, rtol=1e-12, atol=1e-12 * np.abs(phi).max())
    np.testing.assert_allclose(got_acc, acc, rtol=1e-12, atol=1e-12 * np.abs(acc).max())
    np.testing.assert_allclose(blocks.orbit(x0), np.array(xs), rtol=1e-12, atol=1e-12 * np.abs(xs).max())
    np.testing.assert_allclose(_orbit(p, q[..., 0], x0[:, 0]), np.array(xs)[..., 0], rtol=1e-12,
                               atol=1e-12 * np.abs(xs).max())


def test_a_point_irregular_in_the_shallower_state_marches_at_once_to_the_same_answer(rig) -> None:
    """A 10 um worn flank at 0.2 N m does not settle to period-1: flagged as irregular in the
    shallower wear state, it skips Newton and marches from the same start, to the same average."""
    pair, geom, op, spec, excitation = rig
    exc = excitation(10e-6)
    points = [(replace(spec, backlash_m=5e-6), replace(op, torque_nm=0.2))]
    plain = steady_responses(exc, geom, pair, points)[0]
    flagged = steady_responses(exc, geom, pair, points, irregular=[True])[0]
    assert not plain.periodic and plain.solver.startswith("time marching")
    assert "no Newton" in flagged.solver and "no Newton" not in plain.solver
    np.testing.assert_array_equal(flagged.harmonics(), plain.harmonics())
    assert flagged.periods == plain.periods


def test_newtons_period_steps_are_the_marching_steps_and_their_jacobians(rig) -> None:
    """The two compiled RK4 loops (twin/rk4_kernels.py), on a 10 um worn flank at 0.2 N m where slices
    open and the back flanks strike: Newton's step from each state of a marched period lands on the
    marching's next state, and its Jacobian is the derivative of that step (central differences; the
    step is affine per active set, so they agree wherever a 1e-7 perturbation switches no slice)."""
    pair, geom, op, spec, excitation = rig
    model = EquationsOfMotion(replace(spec, backlash_m=5e-6), geom, pair, replace(op, torque_nm=0.2),
                              excitation(10e-6), Sensor())
    march = march_periods([model], np.zeros((1, 14)))
    for _ in range(40):  # from rest into the irregular motion, to a period with an impact
        xs = next(march)[0]
        delta = xs[:, :7] @ model.sys.g
        if np.any(delta < -model.backlash_m) and np.any(model.exc.widest_gap_n[::2] >= delta):
            break
    else:
        pytest.fail("no period of the march opened a slice and closed the backlash")
    after = next(march)[0][0]
    nxt, jac = model.step_all(xs)
    scale = np.abs(xs).max(axis=0)
    np.testing.assert_allclose(nxt, np.vstack([xs[1:], after]), rtol=0, atol=1e-12 * scale.max())
    dx = 1e-7 * np.random.default_rng(5).standard_normal(xs.shape) * scale
    fd = (model.step_all(xs + dx)[0] - model.step_all(xs - dx)[0]) / 2
    err = np.abs(np.einsum("nij,nj->ni", jac, dx) - fd).max(axis=1) / np.abs(fd).max(axis=1)
    assert np.mean(err < 1e-6) > 0.99, np.sort(err)[-5:]
