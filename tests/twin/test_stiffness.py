"""Mesh stiffness by the potential-energy method (paper Eq. 19-27; physics-reference section 4).

Literature tier: the reference numbers of physics-reference 4.9 at the literature tier's tolerance.
Golden tier: our own values pinned tightly, so a change in the engine is seen.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import integrate

from twin.errors import SpecError, TwinError
from twin.geometry import mesh_geometry
from twin.presets import preset
from twin.spec import Gear, GearPair, OperatingPoint
from twin.stiffness import (
    FlankWear,
    StiffnessSettings,
    equivalent_mass,
    gear_body,
    half_tooth_angle_base,
    involute_compliance,
    involute_compliance_quad,
    mesh_damping,
    mesh_stiffness,
    mesh_stiffness_model,
    tooth_compliance,
    upper_section_angle,
)
from twin.wear import WearSettings, simulate_wear


def case(name: str, convention: str = "iso"):
    box = preset(name)
    pair = box.stage(0).with_convention(convention)
    return pair, mesh_geometry(pair), box.stage_operating_point(0), box.lubricant


@pytest.fixture(scope="module")
def stage1_paper():
    pair, geom, op, _ = case("paper-gb2-stage1", "paper")
    return mesh_stiffness(geom, pair, op)


def test_reference_stage1_paper_convention(stage1_paper) -> None:
    r = stage1_paper
    assert r.mean_n_per_m == pytest.approx(5.16e8, rel=0.10)
    assert abs(r.peak_to_peak_ratio - 0.125) < 0.03
    # golden: the engine reproduces the reference calculation far closer than the literature tier requires
    assert r.mean_n_per_m == pytest.approx(5.160e8, rel=2e-3)
    assert (r.max_n_per_m, r.min_n_per_m) == pytest.approx((5.494e8, 4.852e8), rel=3e-3)
    assert r.single_pair_n_per_m.max() == pytest.approx(3.565e8, rel=2e-3)
    assert r.harmonics() / r.mean_n_per_m * 100 == pytest.approx([6.58, 0.32, 0.37, 0.05], abs=0.03)
    assert r.static_te_m.mean() == pytest.approx(16.83e-6, rel=2e-3)
    assert r.direction == "transverse line of action"


def test_reference_stage1_iso_and_stage2() -> None:
    pair, geom, op, _ = case("paper-gb2-stage1")
    iso = mesh_stiffness(geom, pair, op)
    assert iso.mean_n_per_m == pytest.approx(5.60e8, rel=0.10)
    assert iso.mean_n_per_m == pytest.approx(5.597e8, rel=2e-3)
    assert iso.single_pair_n_per_m.max() == pytest.approx(3.898e8, rel=3e-3)
    pair, geom, op, _ = case("paper-gb2-stage2", "paper")
    st2 = mesh_stiffness(geom, pair, op)
    # 1.9 % above the reference's 4.995e8: the bores of the 47/58 pair are not given and gearwatch
    # takes r_int = r_f / 2 for both (the reference's choice for stage 2 is not stated).
    assert st2.mean_n_per_m == pytest.approx(4.99e8, rel=0.10)
    assert st2.peak_to_peak_ratio == pytest.approx(0.0225, abs=0.01)


def test_per_width_profile_and_components() -> None:
    pair, geom, _, _ = case("paper-gb2-stage1", "paper")
    s = np.linspace(geom.path_start_m, geom.path_end_m, 401)
    c = tooth_compliance(geom, pair, s)
    k = c.stiffness_per_width
    assert (k.mean(), k.max(), k.min()) == pytest.approx((9.63e9, 1.077e10, 7.24e9), rel=5e-3)
    mid = np.argmin(abs(s - (geom.path_start_m + geom.path_end_m) / 2))
    assert 1 / c.hertz[mid] == pytest.approx(1.7044e11, rel=1e-3)
    assert 1 / c.fillet[:, mid] == pytest.approx([3.1e10, 3.6e10], rel=0.05)
    assert 1 / c.shear[:, mid] == pytest.approx([1.1e11, 9.1e10], rel=0.05)
    assert 1 / c.bending[:, mid] == pytest.approx([4.8e11, 2.0e11], rel=0.05)


def test_spur_limit_is_the_spur_result() -> None:
    """With helix 0 every slice is the same spur contact: k_m = b sum_j k'(s0 + j p_bt)."""
    pair = GearPair(Gear(28), Gear(47), 3e-3, 0.0, 20e-3)
    geom = mesh_geometry(pair)
    op = OperatingPoint.from_rpm(1500, 150)
    settings = StiffnessSettings(slices=7, points_per_mesh=256)
    r = mesh_stiffness(geom, pair, op, settings)
    s0 = geom.path_start_m + (np.arange(256) / 256)[:, None] * geom.base_pitch_transverse_m \
        + np.arange(3) * geom.base_pitch_transverse_m
    on = s0 <= geom.path_end_m
    table_s = np.linspace(geom.path_start_m, geom.path_end_m, settings.table_points)
    table_k = tooth_compliance(geom, pair, table_s).stiffness_per_width
    spur = (np.where(on, np.interp(np.clip(s0, geom.path_start_m, geom.path_end_m), table_s, table_k), 0.0)
            * geom.face_width_m).sum(axis=1)
    assert r.total_n_per_m == pytest.approx(spur, rel=1e-12)
    # a spur mesh alternates between one and two pairs
    assert r.peak_to_peak_ratio > 0.3


def test_convergence_of_the_mean() -> None:
    """Slices, samples and quadrature refined by 2x change the mean by < 0.5 %."""
    pair, geom, op, _ = case("paper-gb2-stage1")
    base = mesh_stiffness(geom, pair, op).mean_n_per_m
    d = StiffnessSettings()
    for fine in (replace(d, slices=2 * d.slices), replace(d, points_per_mesh=2 * d.points_per_mesh),
                 replace(d, quadrature_nodes=2 * d.quadrature_nodes), replace(d, table_points=2 * d.table_points)):
        assert mesh_stiffness(geom, pair, op, fine).mean_n_per_m == pytest.approx(base, rel=5e-3)


def test_quadrature_against_scipy_quad() -> None:
    """Gauss-Legendre compliance integrals of both members match scipy.integrate.quad within 1e-6."""
    pair, geom, _, _ = case("paper-gb2-stage1")
    e, nu = 200e9, 0.28
    for member in (0, 1):
        rb, rf = geom.base_radius_m[member], geom.root_radius_m[member]
        gear = pair.driver if member == 0 else pair.driven
        a2 = half_tooth_angle_base(gear.teeth, geom.profile_shift[member], geom)
        a_up = upper_section_angle(rb, rf, a2)
        rho = np.linspace(geom.path_start_m, geom.path_end_m, 7)
        rho = rho if member == 0 else geom.line_of_action_m - rho
        a1 = rho / rb - a2
        ours = np.array(involute_compliance(a1, a2, a_up, rb, e, nu))
        ref = np.array([involute_compliance_quad(x, a2, a_up, e, nu) for x in a1]).T
        assert np.max(np.abs(ours / ref - 1)) < 1e-6


def test_wear_lowers_the_stiffness_monotonically() -> None:
    """Paper Fig. 12a: the mean stiffness falls with the wear states 0/180/360/540/720 h.

    The fall is tiny (~1e-4 at 720 h): 10 um off a ~4 mm tooth, at the pinion root only. What the
    wear does change is the static transmission error (the gap), which grows by ~3 um.
    """
    pair, geom, op, lub = case("paper-gb2-stage1")
    wear = simulate_wear(geom, pair, op, lub, [180, 360, 540, 720])
    healthy = mesh_stiffness(geom, pair, op)
    means, te = [healthy.mean_n_per_m], [healthy.static_te_m.mean()]
    for i in range(4):
        r = mesh_stiffness(geom, pair, op, wear=FlankWear(wear.profile_s_m, wear.width_z_m, wear.depth_m[i]))
        means.append(r.mean_n_per_m)
        te.append(r.static_te_m.mean())
    assert np.all(np.diff(means) < 0)
    assert np.all(np.diff(te) > 0)
    assert 0 < 1 - means[-1] / means[0] < 1e-3
    assert te[-1] - te[0] == pytest.approx(3.1e-6, rel=0.2)


def test_zero_wear_is_exactly_healthy() -> None:
    pair, geom, op, _ = case("paper-gb2-stage1")
    h = mesh_stiffness(geom, pair, op)
    z = mesh_stiffness(geom, pair, op, wear=FlankWear.uniform(geom, 0.0))
    assert np.array_equal(z.total_n_per_m, h.total_n_per_m)
    assert np.array_equal(z.static_te_m, h.static_te_m)


def test_uniform_removal_against_first_order_hand_calculation() -> None:
    """A uniform 10 um removal from both active flanks, checked against a first-order estimate.

    Hand calculation: thinning a section's half thickness h by dh raises the bending compliance
    integrand by 3 dh/h and the shear and axial ones by dh/h; dh = h_w/(2 cos alpha) where the
    section lies on the worn (active) flank, zero below it. Integrated with scipy.quad at mid path.
    """
    pair, geom, op, _ = case("paper-gb2-stage1")
    hw = 10e-6
    s_mid = 0.5 * (geom.path_start_m + geom.path_end_m)
    healthy = tooth_compliance(geom, pair, np.array([s_mid]))
    worn = tooth_compliance(geom, pair, np.array([[s_mid]]), wear=FlankWear.uniform(geom, hw), z_m=np.array([0.01]))
    e, nu = 200e9, 0.28
    d_total = 0.0
    for member in (0, 1):
        rb = geom.base_radius_m[member]
        gear = pair.driver if member == 0 else pair.driven
        a2 = half_tooth_angle_base(gear.teeth, geom.profile_shift[member], geom)
        rho = s_mid if member == 0 else geom.line_of_action_m - s_mid
        a1 = rho / rb - a2
        rho_lo = min(geom.path_start_m, geom.path_end_m) if member == 0 else geom.line_of_action_m - geom.path_end_m
        a_lo_flank = a2 - rho_lo / rb  # sections below the start of the active profile are unworn
        h = lambda a: math.sin(a) + (a2 - a) * math.cos(a)  # noqa: E731
        dh = lambda a: hw / (2 * rb * math.cos(a))  # noqa: E731
        d_b = integrate.quad(lambda a: 3 * (1 + math.cos(a1) * ((a2 - a) * math.sin(a) - math.cos(a))) ** 2
                             * (a2 - a) * math.cos(a) / (2 * e * h(a) ** 3) * 3 * dh(a) / h(a), -a1, a_lo_flank)[0]
        d_s = integrate.quad(lambda a: 1.2 * (1 + nu) * (a2 - a) * math.cos(a) * math.cos(a1) ** 2 / (e * h(a))
                             * dh(a) / h(a), -a1, a_lo_flank)[0]
        d_a = integrate.quad(lambda a: (a2 - a) * math.cos(a) * math.sin(a1) ** 2 / (2 * e * h(a)) * dh(a) / h(a),
                             -a1, a_lo_flank)[0]
        d_total += d_b + d_s + d_a
    model = worn.total[0, 0] - healthy.total[0]
    assert model == pytest.approx(d_total, rel=0.02)
    # and at mesh level the mean moves by the path average of that, a few 1e-4
    full = mesh_stiffness(geom, pair, op, wear=FlankWear.uniform(geom, hw)).mean_n_per_m
    change = 1 - full / mesh_stiffness(geom, pair, op).mean_n_per_m
    assert 1e-4 < change < 2e-3


def test_swap_roles_keeps_the_statistics() -> None:
    pair, geom, op, _ = case("paper-gb2-stage1")
    a = mesh_stiffness(geom, pair, op)
    swapped = pair.swapped()
    op2 = replace(op, speed_rpm=op.speed_rpm / pair.gear_ratio, torque_nm=op.torque_nm * pair.gear_ratio)
    b = mesh_stiffness(mesh_geometry(swapped), swapped, op2)
    assert b.mean_n_per_m == pytest.approx(a.mean_n_per_m, rel=1e-4)
    assert b.max_n_per_m == pytest.approx(a.max_n_per_m, rel=2e-3)
    assert b.min_n_per_m == pytest.approx(a.min_n_per_m, rel=2e-3)
    assert b.static_te_m.mean() == pytest.approx(a.static_te_m.mean(), rel=1e-3)


def test_bodies_and_damping() -> None:
    pair, geom, _, _ = case("paper-gb2-stage1", "paper")
    wheel = gear_body(geom, pair, 0)
    assert wheel.mass_kg == pytest.approx(2.98, rel=0.01)  # physics-reference 5.5
    assert wheel.inertia_kg_m2 == pytest.approx(5.93e-3, rel=0.01)
    me = equivalent_mass(5.93e-3, 1.41e-5, geom.base_radius_m[0], geom.base_radius_m[1])
    assert me == pytest.approx(0.086, rel=0.02)
    assert mesh_damping(5.16e8, 0.086, 0.07) == pytest.approx(930, rel=0.01)
    with pytest.raises(SpecError, match="damping_ratio"):
        mesh_damping(5e8, 0.1, 1.5)


def test_bad_wear_input() -> None:
    pair, geom, op, _ = case("paper-gb2-stage1")
    with pytest.raises(SpecError, match="wear depth must be >= 0"):
        FlankWear.uniform(geom, -1e-6)
    with pytest.raises(SpecError, match="shape"):
        FlankWear(np.array([0.01, 0.02]), np.array([0.0, 0.036]), np.zeros((2, 3, 2)))
    with pytest.raises(SpecError, match="finite"):
        FlankWear.uniform(geom, float("nan"))
    with pytest.raises(TwinError, match="wear deeper than the tooth"):
        mesh_stiffness(geom, pair, op, wear=FlankWear.uniform(geom, 3e-3))
    with pytest.raises(SpecError, match="slices"):
        StiffnessSettings(slices=0)
    with pytest.raises(SpecError, match="feasible path"):
        tooth_compliance(geom, pair, np.array([0.0]))


def test_normal_direction_conversion() -> None:
    pair, geom, op, _ = case("paper-gb2-stage1")
    r = mesh_stiffness(geom, pair, op)
    assert r.normal_n_per_m.mean() / r.mean_n_per_m == pytest.approx(1.047, abs=1e-3)  # 1 / cos^2(beta_b)


def test_a_shared_model_gives_each_wear_state_its_own_stiffness() -> None:
    """One model serves a curve's states in any order (deeper first, healthy last): each state's
    stiffness is the one a model of its own gives, so nothing of one state stays in the shared parts."""
    pair, geom, op, lub = case("paper-gb2-stage1")
    wear = simulate_wear(geom, pair, op, lub, [360, 720])
    states = [FlankWear(wear.profile_s_m, wear.width_z_m, wear.depth_m[i]) for i in (1, 0)] + [None]
    settings = StiffnessSettings(slices=40, points_per_mesh=128)
    model = mesh_stiffness_model(geom, pair, settings)
    shared = [model.of(op, w) for w in states]
    for w, k in zip(states, shared):
        own = mesh_stiffness(geom, pair, op, settings, wear=w)
        for name in ("total_n_per_m", "static_te_m", "single_pair_n_per_m", "slice_stiffness_n_per_m", "slice_gap_m"):
            assert np.array_equal(getattr(k, name), getattr(own, name)), name
    assert shared[0].static_te_m.mean() > shared[1].static_te_m.mean() > shared[2].static_te_m.mean()


def test_the_worn_table_matches_the_per_slice_compliance() -> None:
    """The model's worn table (the wear at every section and column in one sparse product) equals
    :func:`tooth_compliance` with the wear's own column at each slice, where the wear grid's columns
    are the slices themselves."""
    pair, geom, op, lub = case("paper-gb2-stage1")
    model = mesh_stiffness_model(geom, pair, StiffnessSettings(slices=12, points_per_mesh=64, table_points=101))
    run = simulate_wear(geom, pair, op, lub, [720], replace(WearSettings(), width_cells=12))
    depth = np.stack([np.stack([np.interp(model.z, run.width_z_m, row) for row in run.depth_m[0, m]]) for m in (0, 1)])
    wear = FlankWear(run.profile_s_m, model.z, depth)
    grid = np.broadcast_to(model.s_tab[:, None], (model.s_tab.size, model.z.size))
    per_slice = tooth_compliance(geom, pair, grid, wear=wear, z_m=model.z).stiffness_per_width
    assert np.max(np.abs(model._worn_table(wear) / per_slice - 1)) < 1e-12
    healthy = tooth_compliance(geom, pair, model.s_tab).stiffness_per_width
    assert np.max(np.abs(model.healthy_table / healthy - 1)) < 1e-12
    assert np.all(per_slice < healthy[:, None])  # worn flanks are thinner, so softer

