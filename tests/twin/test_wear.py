"""Wear acceptance (paper Fig. 6-7; physics-reference section 3) on the default ISO geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from twin.contact import contact_kinematics
from twin.errors import SpecError
from twin.geometry import mesh_geometry
from twin.presets import preset
from twin.wear import (
    WearSettings,
    asperity_load_ratio_pct,
    classify_region,
    fractional_film_defect,
    simulate_wear,
    wear_increment_per_pass,
)
from twin.spec import FilmDefect


@pytest.fixture(scope="module")
def stage1():
    box = preset("paper-gb2-stage1")
    pair = box.stage(0)
    return pair, mesh_geometry(pair), box.stage_operating_point(0), box.lubricant


@pytest.fixture(scope="module")
def paper_run(stage1):
    pair, geom, op, lub = stage1
    return simulate_wear(geom, pair, op, lub, [180, 360, 540, 720])


def test_paper_condition_depth_growth_and_location(paper_run) -> None:
    depth_um = paper_run.max_depth_m * 1e6
    assert np.all(np.diff(depth_um) > 0)
    assert depth_um[-1] == pytest.approx(10.0, rel=0.15)  # paper Fig. 7: about 10 um after 4 x 180 h
    assert paper_run.max_depth_region == "root"
    assert paper_run.max_depth_member == "driven"  # the 13-tooth pinion, near its root (paper Fig. 16a)


def test_dry_archard_is_far_larger(paper_run) -> None:
    ratio = paper_run.dry_archard_max_depth_m / paper_run.max_depth_m
    assert np.all(ratio >= 10)  # paper Fig. 6b vs 6a


def test_wear_grows_sublinearly_only_through_redistribution(stage1, paper_run) -> None:
    """Early on, doubling the hours doubles the depth; later the worn root sheds load.

    The relative approach of the teeth is ~11 um; once the pinion-root gap is a sizeable part of
    it, load moves to unworn regions and the depth grows more slowly (1.7x from 180 to 360 h).
    """
    pair, geom, op, lub = stage1
    early = simulate_wear(geom, pair, op, lub, [5, 10]).max_depth_m
    assert early[1] / early[0] == pytest.approx(2.0, rel=0.03)
    late = paper_run.max_depth_m
    assert 1.4 < late[1] / late[0] < 2.0


def test_zero_load_gives_zero_wear(stage1) -> None:
    pair, geom, op, lub = stage1
    result = simulate_wear(geom, pair, replace(op, torque_nm=0.0), lub, [720])
    assert np.all(result.depth_m == 0.0)
    assert np.all(result.dry_archard_depth_m == 0.0)


def test_zero_speed_gives_zero_wear(stage1) -> None:
    pair, geom, op, lub = stage1
    result = simulate_wear(geom, pair, replace(op, speed_rpm=0.0), lub, [720])
    assert np.all(result.depth_m == 0.0)


def test_zero_sliding_gives_zero_increment(stage1) -> None:
    pair, geom, op, _ = stage1
    assert np.all(wear_increment_per_pass(1e-16, 1.0, 1e5, 0.0, np.array([0.3, 0.4])) == 0.0)
    kin = contact_kinematics(geom, pair, op, [geom.pitch_point_m, geom.path_end_m])
    inc = wear_increment_per_pass(1e-16, 1.0, 1e5, kin.sliding_speed_m_s, kin.surface_speed_m_s)
    assert abs(kin.sliding_speed_m_s[0]) < 1e-12 * abs(kin.sliding_speed_m_s[1])
    assert np.all(inc[:, 0] < 1e-12 * inc[:, 1])


def test_increment_formula_hand_value() -> None:
    # k w |us| / u = 1e-16 * 2e5 * 0.2 / 0.4 = 1e-11 m per pass, times the asperity share
    assert wear_increment_per_pass(1e-16, 0.05, 2e5, 0.2, 0.4) == pytest.approx(5e-13)


def test_film_defect_limits() -> None:
    fd = FilmDefect()
    assert fractional_film_defect(1e-12, 300.0, fd) == pytest.approx(1.0)
    psi = fractional_film_defect(np.array([0.1, 0.5]), 320.0, fd)
    assert np.all((psi > 0) & (psi < 1)) and psi[0] > psi[1]
    hot, cold = fractional_film_defect(0.3, 360.0, fd), fractional_film_defect(0.3, 320.0, fd)
    assert hot > cold


def test_asperity_ratio_variants_and_trends() -> None:
    W, U, G, V = 1.5e-4, 1.2e-10, 4405.0, 0.0316
    c = asperity_load_ratio_pct(W, U, G, V, 2.9e-4, "C")
    a = asperity_load_ratio_pct(W, U, G, V, 2.9e-4, "A")
    assert 0 < a < c < 100
    assert asperity_load_ratio_pct(W, U, G, V, 5e-4) > c  # rougher: more asperity load
    assert asperity_load_ratio_pct(W, 3 * U, G, V, 2.9e-4) < c  # faster: thicker film
    with pytest.raises(SpecError):
        asperity_load_ratio_pct(W, U, G, V, 2.9e-4, "Z")


def test_regions() -> None:
    assert classify_region(10.0, 20.0, 10.0, "driver") == "root"
    assert classify_region(10.0, 20.0, 10.0, "driven") == "tip"
    assert classify_region(29.0, 20.0, 10.0, "driven") == "root"
    assert classify_region(20.5, 20.0, 10.0, "driven") == "pitch"


def test_bad_hours_and_settings(stage1) -> None:
    pair, geom, op, lub = stage1
    for hours in ([], [-1.0], [360, 180], [float("nan")]):
        with pytest.raises(SpecError, match="hours"):
            simulate_wear(geom, pair, op, lub, hours)
    with pytest.raises(SpecError, match="profile_cells"):
        WearSettings(profile_cells=2)
    with pytest.raises(SpecError, match="max_increment_m"):
        WearSettings(max_increment_m=0.0)


def test_paper_convention_runs_despite_clipped_end() -> None:
    box = preset("paper-gb2-stage1")
    pair = box.stage(0).with_convention("paper")
    result = simulate_wear(mesh_geometry(pair), pair, box.stage_operating_point(0), box.lubricant, [180])
    assert np.isfinite(result.depth_m).all() and result.max_depth_m[0] > 0


@pytest.mark.slow
def test_refinement_converges(stage1) -> None:
    """Grid x2 in both directions and half the update increment: the 720 h depth moves < 2 %."""
    pair, geom, op, lub = stage1
    base = simulate_wear(geom, pair, op, lub, [720]).max_depth_m[-1]
    fine = simulate_wear(geom, pair, op, lub, [720], WearSettings(profile_cells=80, width_cells=48,
                                                                    max_increment_m=0.125e-6)).max_depth_m[-1]
    assert fine == pytest.approx(base, rel=0.02)


def test_hertz_contact_reference_values(stage1) -> None:
    """physics-reference 3.5: stage 1 at w = F_n / L_mean = 1.618e5 N/m, the pitch point: a_h 85.2 um, p0 1.21 GPa
    (paper geometry); Eq. 12-13 with E* = E'/2."""
    from twin.contact import contact_kinematics, ehl_modulus, hertz_half_width, hertz_modulus, hertz_peak_pressure

    box = preset("paper-gb2-stage1")
    pair = box.stage(0).with_convention("paper")
    geom = mesh_geometry(pair)
    kin = contact_kinematics(geom, pair, box.stage_operating_point(0), [geom.pitch_point_m])
    e_star = hertz_modulus(pair.driver.material, pair.driven.material)
    assert e_star == pytest.approx(ehl_modulus(pair.driver.material, pair.driven.material) / 2)
    assert e_star == pytest.approx(108.5e9, rel=1e-3)
    assert hertz_half_width(1.618e5, kin.equivalent_radius_m, e_star)[0] == pytest.approx(85.2e-6, rel=0.01)
    assert hertz_peak_pressure(1.618e5, kin.equivalent_radius_m, e_star)[0] == pytest.approx(1.21e9, rel=0.01)
