"""Literature tier for the geometry: the paper's Table 2 (Sun et al., Mathematics 2021, 9, 213)
and the reference numbers of physics-reference sections 1.5, 1.6 and 1.8."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.contact import mesh_frequency_hz
from twin.geometry import mesh_geometry, total_contact_line_length
from twin.presets import preset


def sig4(value: float) -> float:
    return float(f"{value:.4g}")


TABLE2 = {
    # preset: (transverse pressure angle deg, overlap ratio, transverse contact ratio)
    "paper-gb1-stage1": (22.22, 2.8902, 1.6514),
    "paper-gb1-stage2": (20.48, 1.2889, 1.5927),
    "paper-gb2-stage1": (20.48, 1.2889, 1.5927),
    "paper-gb2-stage2": (22.22, 2.8902, 1.6518),
}


@pytest.mark.parametrize("name", sorted(TABLE2))
def test_table2_paper_convention(name: str) -> None:
    box = preset(name)
    geom = mesh_geometry(box.stage(0).with_convention("paper"))
    alpha_t, eps_beta, eps_alpha = TABLE2[name]
    assert round(math.degrees(geom.transverse_pressure_angle_rad), 2) == alpha_t
    assert sig4(geom.overlap_ratio) == sig4(eps_beta)
    assert sig4(geom.transverse_contact_ratio) == sig4(eps_alpha)


def test_gb2_stage1_reference_numbers_paper_convention() -> None:
    g = mesh_geometry(preset("paper-gb2-stage1").stage(0).with_convention("paper"))
    assert g.transverse_module_m == pytest.approx(2.0526e-3, rel=1e-4)
    assert g.reference_radius_m == pytest.approx((60.5519e-3, 13.3420e-3), rel=1e-5)
    assert g.base_radius_m == pytest.approx((56.7237e-3, 12.4984e-3), rel=1e-5)
    assert g.base_pitch_transverse_m == pytest.approx(6.0408e-3, rel=1e-4)
    assert g.base_pitch_normal_m == pytest.approx(5.9043e-3, rel=1e-4)
    assert math.degrees(g.base_helix_angle_rad) == pytest.approx(12.2035, abs=1e-4)
    assert g.standard_centre_distance_m == pytest.approx(73.8939e-3, rel=1e-6)
    # The wheel tip passes the pinion's interference point: detected, reported, clipped.
    assert g.start_of_contact_m == pytest.approx(16.870e-3, abs=1e-6)
    assert g.end_of_contact_m == pytest.approx(26.491e-3, abs=1e-6)
    assert g.line_of_action_m == pytest.approx(25.858e-3, abs=1e-6)
    assert g.interference
    assert g.path_end_m == g.line_of_action_m
    assert g.transverse_contact_ratio_feasible == pytest.approx(1.4879, abs=1e-4)
    assert any("interference point N2" in w for w in g.warnings)


def test_gb2_stage1_iso_geometry() -> None:
    g = mesh_geometry(preset("paper-gb2-stage1").stage(0))
    assert g.convention == "iso"
    assert g.profile_shift[1] == pytest.approx(0.30)
    assert sum(g.profile_shift) == pytest.approx(0.0533, abs=1e-4)
    assert math.degrees(g.operating_pressure_angle_rad) == pytest.approx(20.7017, abs=1e-4)
    assert g.transverse_contact_ratio_feasible == pytest.approx(1.4747, abs=1e-4)
    assert not g.interference
    assert g.path_end_m < g.line_of_action_m  # no radius of curvature reaches zero on the flank


def test_gb2_stage2_reference_numbers() -> None:
    g = mesh_geometry(preset("paper-gb2-stage2").stage(0).with_convention("paper"))
    assert g.transverse_module_m == pytest.approx(1.4029e-3, rel=1e-4)
    assert g.base_radius_m == pytest.approx((30.5201e-3, 37.6631e-3), rel=1e-5)
    assert g.base_pitch_transverse_m == pytest.approx(4.0801e-3, rel=1e-4)
    assert math.degrees(g.base_helix_angle_rad) == pytest.approx(25.2527, abs=1e-4)
    assert not g.interference


@pytest.mark.parametrize("name, eps_alpha", [("paper-gb2-stage1", 1.5927), ("paper-gb2-stage2", 1.6518)])
def test_contact_line_length_reference(name: str, eps_alpha: float) -> None:
    """physics-reference 1.6 quotes L(t) with the paper's (formula) eps_alpha; the mean is eps_alpha b / cos(beta_b)."""
    g = mesh_geometry(preset(name).stage(0).with_convention("paper"))
    ref = {"paper-gb2-stage1": (58.66, 62.03, 53.77), "paper-gb2-stage2": (45.66, 46.34, 45.29)}[name]
    from dataclasses import replace

    g_formula = replace(g, path_start_m=g.start_of_contact_m, path_end_m=g.end_of_contact_m,
                        transverse_contact_ratio_feasible=g.transverse_contact_ratio)
    length = total_contact_line_length(g_formula, np.linspace(0, 1, 20000, endpoint=False)) * 1e3
    assert (length.mean(), length.max(), length.min()) == pytest.approx(ref, abs=0.01)
    assert g.transverse_contact_ratio == pytest.approx(eps_alpha, abs=1e-4)


def test_rig_kinematics_assumption_a() -> None:
    """physics-reference 1.8: f_m3 = 200.56 Hz, f_m4 = 725.10 Hz, f_m1 = 848.52 Hz; shafts 203.958 / 925.65 rpm."""
    cases = {"paper-gb2-stage1": 200.56, "paper-gb2-stage2": 725.10, "paper-gb1-stage1": 848.52, "paper-gb1-stage2": 200.56}
    for name, f_ref in cases.items():
        box = preset(name)
        assert mesh_frequency_hz(box.stage(0), box.stage_operating_point(0)) == pytest.approx(f_ref, rel=2e-5), name
    st1 = preset("paper-gb2").stage_operating_point(0)
    assert st1.speed_rpm == pytest.approx(203.958, rel=1e-5)
    assert st1.torque_nm == pytest.approx(491.6, rel=1e-3)
    assert preset("paper-gb2").stage_operating_point(1).speed_rpm == pytest.approx(925.65, rel=1e-5)
    assert preset("paper-gb2").stage_operating_point(1).torque_nm == pytest.approx(108.3, rel=1e-3)
