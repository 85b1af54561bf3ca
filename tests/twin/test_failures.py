"""Ill-formed input to the twin: a clear error that names the field and the value."""

from __future__ import annotations

import math

import pytest

from twin.errors import GeometryError, SpecError, TwinError
from twin.geometry import mesh_geometry
from twin.presets import preset
from twin.gear_file import gearbox_from_dict
from twin.spec import Gear, Gearbox, GearPair, Material, OperatingPoint


def pair(**kw):
    args = dict(driver=Gear(59), driven=Gear(13), normal_module_m=2e-3, helix_angle_rad=math.radians(13),
                face_width_m=36e-3, centre_distance_m=74e-3)
    args.update(kw)
    return GearPair(**args)


@pytest.mark.parametrize("make, field", [
    (lambda: Gear(0), "teeth"),
    (lambda: Gear(3), "teeth"),
    (lambda: Gear(13.5), "teeth"),
    (lambda: Gear(13, profile_shift=4.0), "profile_shift"),
    (lambda: pair(helix_angle_rad=math.radians(45)), "helix_angle_deg"),
    (lambda: pair(helix_angle_rad=-0.1), "helix_angle_deg"),
    (lambda: pair(normal_module_m=-2e-3), "normal_module_m"),
    (lambda: pair(normal_module_m=float("nan")), "normal_module_m"),
    (lambda: pair(normal_module_m=2.0), "normal_module_m"),  # 2 m: mm given as m
    (lambda: Gear(20000), "teeth"),
    (lambda: pair(face_width_m=0.0), "face_width_m"),
    (lambda: pair(centre_distance_m=-1.0), "centre_distance_m"),
    (lambda: pair(convention="metric"), "convention"),
    (lambda: Material(poisson_ratio=0.6), "poisson_ratio"),
    (lambda: OperatingPoint(-1.0, 10.0), "speed_rpm"),
    (lambda: OperatingPoint(1.0, -10.0), "torque_nm"),
    (lambda: OperatingPoint.from_rpm(100, 10, bulk_temperature_c=-200), "bulk_temperature_k"),
])
def test_bad_spec_values(make, field: str) -> None:
    with pytest.raises(SpecError) as info:
        make()
    assert info.value.field == field
    assert field in str(info.value)


def test_pair_that_cannot_reach_its_centre_distance() -> None:
    with pytest.raises(GeometryError, match="centre_distance_mm=60"):
        mesh_geometry(pair(centre_distance_m=60e-3))
    with pytest.raises(GeometryError, match="cannot mesh at that centre distance"):
        mesh_geometry(pair(centre_distance_m=90e-3))


def test_inconsistent_shifts() -> None:
    with pytest.raises(GeometryError, match="do not match the shift sum"):
        mesh_geometry(pair(driver=Gear(59, profile_shift=0.5), driven=Gear(13, profile_shift=0.5)))


def test_contact_ratio_below_one() -> None:
    with pytest.raises(GeometryError, match="contact ratio"):
        mesh_geometry(GearPair(Gear(20), Gear(20), 2e-3, 0.0, 10e-3, addendum_coefficient=0.4,
                               dedendum_coefficient=0.7))


def test_zero_load_has_no_film() -> None:
    from dataclasses import replace

    from twin.lubrication import lubrication_along_path

    box = preset("paper-gb2-stage1")
    p = box.stage(0)
    with pytest.raises(SpecError, match="loaded, turning contact"):
        lubrication_along_path(mesh_geometry(p), p, replace(box.stage_operating_point(0), torque_nm=0.0), box.lubricant)


def test_gearbox_and_dict_errors() -> None:
    with pytest.raises(SpecError, match="stages"):
        Gearbox("x", (), OperatingPoint(1.0, 1.0))
    with pytest.raises(SpecError, match="monitored_stage"):
        Gearbox("x", (pair(),), OperatingPoint(1.0, 1.0), monitored_stage=3)
    with pytest.raises(SpecError, match="preset"):
        preset("paper-gb3")
    base = {"driver": {"teeth": 59}, "driven": {"teeth": 13}, "normal_module_mm": 2, "helix_angle_deg": 13,
            "face_width_mm": 36, "operating_point": {"speed_rpm": 200, "torque_nm": 400}}
    assert gearbox_from_dict(base).stages[0].driver.teeth == 59
    for broken, match in [
        ({**base, "helix_angle_deg": 50}, "helix_angle_deg"),
        ({**base, "normal_module_mm": "two"}, "normal_module_mm"),
        ({**base, "driver": {"teeth": 0}}, "teeth"),
        ({**base, "colour": "red"}, "colour"),
        ({k: v for k, v in base.items() if k != "operating_point"}, "operating_point"),
        ({k: v for k, v in base.items() if k != "face_width_mm"}, "face_width_mm"),
        ({**base, "operating_point": {"speed_rpm": 200}}, "torque_nm"),
        ({**base, "driver": {"teeth": 59, "material": {"youngs_modulus_gpa": -1}}}, r"driver\.material\.youngs_modulus_gpa"),
    ]:
        with pytest.raises(TwinError, match=match):
            gearbox_from_dict(broken)
