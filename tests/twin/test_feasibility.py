"""The twin's feasibility checks of a pair over an operating range: the paper's gearbox passes;
an undercut pinion, a pointed tip, an interfering tip and a full-film contact are refused naming
the parameter and the bound; the corner solves give finite amplitudes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from twin.feasibility import build_cost_check, check_pair, estimate_build, geometry_checks, range_corners
from twin.geometry import mesh_geometry
from twin.presets import preset
from twin.spec import Gear, GearPair, Lubricant, OperatingPoint


def _pair(z1, z2, x1=None, x2=None, **kw):
    return GearPair(Gear(z1, profile_shift=x1), Gear(z2, profile_shift=x2), normal_module_m=2e-3, helix_angle_rad=0.0,
                    face_width_m=20e-3, **kw)


def test_the_paper_gearbox_passes_every_check_and_solves_at_its_corners() -> None:
    box = preset("paper-gb2-stage1")
    op = box.stage_operating_point(0)
    f = check_pair(box.stage(0), box.lubricant, op, (op.speed_rpm * 0.5, op.speed_rpm * 1.5),
                   (op.torque_nm * 0.5, op.torque_nm * 1.5), where="stages[1]")
    assert f.ok, [c.message for c in f.refusals]
    assert {c.name for c in f.checks} >= {"transverse_contact_ratio", "undercut", "interference", "tip_thickness",
                                          "film_thickness_ratio", "dynamics"}
    assert len(f.corners) == 4
    assert all(math.isfinite(a) and a > 0 for c in f.corners for a in c.amplitudes_m_s2)


def test_an_unshifted_small_pinion_is_refused_as_undercut() -> None:
    checks, _ = geometry_checks(_pair(12, 40, x1=0.0), "stages[1]")
    bad = [c for c in checks if c.level == "refuse"]
    assert bad[0].name == "undercut"  # (the wheel's tip then also reaches the pinion's root below N1)
    assert bad[0].parameter == "stages[1].driver.profile_shift" and bad[0].bound.startswith(">= 0.29")
    # the undercut-free minimum of 20 deg spur teeth: 17.1 teeth unshifted
    assert "17.1" in bad[0].message
    checks, _ = geometry_checks(_pair(18, 40, x1=0.0), "stages[1]")
    assert not [c for c in checks if c.level == "refuse"]


def test_a_large_shift_leaves_a_tip_too_thin() -> None:
    checks, _ = geometry_checks(_pair(14, 40, x1=0.9), "stages[1]")
    tip = next(c for c in checks if c.name == "tip_thickness" and "driver" in c.parameter)
    assert tip.level == "refuse" and tip.value < 0.2 * 2.0 and "0.2 m_n" in tip.bound


def test_interference_refused_for_iso_and_a_warning_for_the_paper_convention() -> None:
    # a 10-tooth pinion against a rack-like wheel: the wheel tip passes the pinion's interference point
    iso = _pair(10, 80, x1=0.0, x2=0.0)
    checks, _ = geometry_checks(iso, "stages[1]")
    inter = [c for c in checks if c.name == "interference" and c.level != "ok"]
    assert inter and inter[0].level == "refuse" and "N1N2" in inter[0].bound
    checks, _ = geometry_checks(replace(iso, convention="paper"), "stages[1]")
    assert [c.level for c in checks if c.name == "interference" and c.level != "ok"] == ["warn"]


def test_a_contact_ratio_below_one_names_the_quantity_and_bound() -> None:
    pair = _pair(20, 20, addendum_coefficient=0.4, dedendum_coefficient=1.25)
    checks, geom = geometry_checks(pair, "stages[1]")
    assert geom is None and checks[0].parameter == "stages[1].transverse_contact_ratio" and checks[0].bound == ">= 1"
    assert checks[0].value < 1


def test_a_full_film_contact_is_refused_on_the_operating_point() -> None:
    box = preset("paper-gb2-stage1")
    op = box.stage_operating_point(0)
    thick = replace(box.lubricant, dynamic_viscosity_pa_s=box.lubricant.dynamic_viscosity_pa_s * 40)
    f = check_pair(box.stage(0), thick, op, (op.speed_rpm, op.speed_rpm), (op.torque_nm, op.torque_nm),
                   dynamics=False)
    lam = next(c for c in f.checks if c.name == "film_thickness_ratio")
    assert lam.level == "refuse" and lam.value > 3 and lam.bound == "<= 3" and lam.parameter == "operating_point"


@pytest.mark.parametrize("speeds, torques, n", [((100, 200), (5, 10), 4), ((100, 100), (5, 10), 2)])
def test_range_corners(speeds, torques, n) -> None:
    op = preset("paper-gb2-stage1").stage_operating_point(0)
    corners = range_corners(op, speeds, torques)
    assert len(corners) == n and all(c.bulk_temperature_k == op.bulk_temperature_k for c in corners)


DEPTHS_UM = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)


def _rig_estimate(torque_nm: float):
    pair = GearPair(Gear(32), Gear(80), 1.5e-3, 0.0, 12e-3)
    op = OperatingPoint.from_rpm(1800.0, torque_nm)
    torques = tuple(np.geomspace(torque_nm / 2, torque_nm * 1.5, 9))
    return estimate_build(mesh_geometry(pair), pair, Lubricant(), op, torques, torque_nm, DEPTHS_UM, 6)


def test_the_build_estimate_counts_the_solves_a_light_load_makes_non_linear() -> None:
    """The rig at 5 N m loses tooth contact in most worn solves (deep wear against a static approach
    of about a micrometre), at 50 N m in few: the estimate follows, is refused past the bound naming
    the torque range (its own cost, a fraction of a second, is in bench_solver.py's section)."""
    light, heavy = _rig_estimate(5.0), _rig_estimate(50.0)
    assert light.states == heavy.states == len(DEPTHS_UM)
    assert light.solves == heavy.solves == len(DEPTHS_UM) * 15
    assert light.contact_loss_solves > 0.6 * light.solves > 3 * heavy.contact_loss_solves
    assert light.cpu_s > heavy.cpu_s
    assert light.first_linear_torque_nm is None and heavy.first_linear_torque_nm is not None
    check = build_cost_check(light, bound_s=light.cpu_s / 2)
    assert check.level == "refuse" and check.parameter == "operating_range.torque_nm"
    assert "lose tooth contact" in check.message
    assert build_cost_check(light, bound_s=light.cpu_s * 2).level == "ok"


def test_a_pair_the_wear_model_barely_wears_is_refused_before_its_build() -> None:
    """A large-module pair at 1.5 % of its rated load wears a fraction of the curve's second depth
    in the wear model's longest horizon: no curve, so refused by the estimate, naming the load."""
    pair = GearPair(Gear(22), Gear(107), 8e-3, math.radians(20.6), 87.4e-3)
    op = OperatingPoint.from_rpm(2004.0, 98.6)
    est = estimate_build(mesh_geometry(pair), pair, Lubricant(), op, (49.3, 98.6, 147.9), 98.6, DEPTHS_UM, 0)
    assert est.states == 1 and est.reach_um < 0.5
    check = build_cost_check(est, bound_s=60.0)
    assert check.level == "refuse" and check.parameter == "operating_point.torque_nm"
