"""Presets for the paper's test rig (paper Table 1, Table 2, section 4.4; physics-reference 1.8, 2.4).

Rig: AC motor (15 kW) -> GB1 (49/55, then 13 drives 59) -> GB2 in reverse (59 drives 13, the
low-speed stage that wears, then 47 drives 58) -> DC generator. Test condition of section 4.4.2:
motor at 70 % speed, 1039 rpm, full load.

Assumed values (not in the paper), each inside a published range:

* Driver order **assumption A** (physics-reference 1.8): Table 2 writes driver/driven, so 49 drives
  55 in GB1. Then the wearing mesh (GB2 stage 1) runs at 200.56 Hz. (Assumption B, 55 drives 49,
  would give 252.68 Hz; the paper's text is contradictory.)
* "Full load" torque: the motor's rated 15 kW at 1484 rpm = 96.52 N m in the constant-torque range
  of the drive, lossless through the gears (physics-reference 2.4): 491.6 N m on the 59-tooth wheel.
* Bulk oil temperature 40 degC: Table 1's eta0 = 0.2883 Pa s is ISO VG 320 at 40 degC.
* Composite roughness R_e = 1.1 um as Table 1 states (Table 2's 0.8 um per flank would give 1.13).
* Bore of the 59-tooth wheel 35 mm (r_int = 17.5 mm, physics-reference 4.3); the other gears take
  the default r_int = r_f / 2 (the 13-tooth pinion is cut on its shaft). The mean mesh stiffness of
  stage 1 moves between 4.7e8 and 5.4e8 N/m over plausible bores (physics-reference 4.3).
* The 13-tooth pinion is cut on a 25 x 200 mm shaft that the dynamic model lumps with it
  (m = 0.93 kg, I = 7.4e-5 kg m^2 with the body; physics-reference 5.5); other gears: body only.
* Centre distance 74 mm for every pair (Table 2). With the ``iso`` convention the 13-tooth pinion
  takes x = +0.30 (undercut-free), the wheel the rest of the shift sum.
"""

from __future__ import annotations

import math
from dataclasses import replace

from twin.errors import SpecError
from twin.spec import Gear, Gearbox, GearPair, Lubricant, OperatingPoint

MOTOR_SPEED_RPM = 1039.0  # 70 % of 1484 rpm (paper section 4.4.2)
MOTOR_TORQUE_NM = 15e3 / (1484.0 * 2 * math.pi / 60)  # rated torque, 96.52 N m (assumed)
BULK_TEMPERATURE_C = 40.0  # assumed: the temperature of Table 1's viscosity (ISO VG 320)
CENTRE_DISTANCE_M = 74e-3
COMPOSITE_ROUGHNESS_M = 1.1e-6

_NOTES = (
    "driver order: assumption A (49 drives 55 in GB1; docs/model.md section 1)",
    "full load = 15 kW motor rated torque 96.52 N m at the motor, lossless (assumed; docs/model.md section 1)",
    "bulk oil temperature 40 degC, where ISO VG 320 has Table 1's 0.2883 Pa s (assumed)",
    "composite roughness 1.1 um as in Table 1",
)


WHEEL_59_BORE_RADIUS_M = 17.5e-3


PINION_13_SHAFT_M = (25e-3, 200e-3)  # diameter, length (physics-reference 5.5, assumed)


def _gear(z: int) -> Gear:
    if z == 59:
        return Gear(z, bore_radius_m=WHEEL_59_BORE_RADIUS_M)
    if z == 13:
        return Gear(z, shaft_diameter_m=PINION_13_SHAFT_M[0], shaft_length_m=PINION_13_SHAFT_M[1])
    return Gear(z)


def _pair(z1: int, z2: int, module_mm: float, helix_deg: float, width_mm: float, name: str) -> GearPair:
    return GearPair(
        driver=_gear(z1),
        driven=_gear(z2),
        normal_module_m=module_mm * 1e-3,
        helix_angle_rad=math.radians(helix_deg),
        face_width_m=width_mm * 1e-3,
        centre_distance_m=CENTRE_DISTANCE_M,
        composite_roughness_m=COMPOSITE_ROUGHNESS_M,
        name=name,
    )


GB1_STAGE1 = _pair(49, 55, 1.25, 27.0, 25.0, "GB1 stage 1 (49 drives 55)")
GB1_STAGE2 = _pair(13, 59, 2.0, 13.0, 36.0, "GB1 stage 2 (13 drives 59)")
GB2_STAGE1 = _pair(59, 13, 2.0, 13.0, 36.0, "GB2 stage 1 (59 drives 13), low-speed, wears")
GB2_STAGE2 = _pair(47, 58, 1.25, 27.0, 25.0, "GB2 stage 2 (47 drives 58), high-speed")


def _motor() -> OperatingPoint:
    return OperatingPoint.from_rpm(MOTOR_SPEED_RPM, MOTOR_TORQUE_NM, BULK_TEMPERATURE_C)


def _gb1() -> Gearbox:
    return Gearbox("paper-gb1", (GB1_STAGE1, GB1_STAGE2), _motor(), Lubricant(), 1,
                   "Paper GB1: motor -> 49/55 -> 13/59 (speed reducer)", _NOTES)


def _gb2() -> Gearbox:
    # GB2's input is GB1's output shaft: the 59-tooth wheel at 203.96 rpm and 491.6 N m.
    op = _gb1().stage_operating_point(1)
    out = replace(op, speed_rpm=op.speed_rpm / GB1_STAGE2.gear_ratio, torque_nm=op.torque_nm * GB1_STAGE2.gear_ratio)
    return Gearbox("paper-gb2", (GB2_STAGE1, GB2_STAGE2), out, Lubricant(), 0,
                   "Paper GB2: 59/13 (low-speed, wears) -> 47/58 (high-speed) -> generator", _NOTES)


def _single(box: Gearbox, index: int, name: str) -> Gearbox:
    # the other stage still meshes beside this one: keep it as a companion mesh for synthesis
    return Gearbox(name, (box.stages[index],), box.stage_operating_point(index), box.lubricant, 0,
                   f"{box.description}; stage {index + 1} alone", box.notes, box.other_mesh_orders(index))


def _build() -> dict[str, Gearbox]:
    gb1, gb2 = _gb1(), _gb2()
    return {
        "paper-gb2-stage1": _single(gb2, 0, "paper-gb2-stage1"),
        "paper-gb2-stage2": _single(gb2, 1, "paper-gb2-stage2"),
        "paper-gb1-stage1": _single(gb1, 0, "paper-gb1-stage1"),
        "paper-gb1-stage2": _single(gb1, 1, "paper-gb1-stage2"),
        "paper-gb2": gb2,
        "paper-gb1": gb1,
    }


PRESET_NAMES: tuple[str, ...] = tuple(_build())


def preset(name: str) -> Gearbox:
    """The gearbox preset ``name`` (one of :data:`PRESET_NAMES`)."""
    presets = _build()
    if name not in presets:
        raise SpecError("preset", name, f"unknown preset; choose one of {', '.join(PRESET_NAMES)}")
    return presets[name]
