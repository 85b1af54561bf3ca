"""Kinematic orders of the train and bearing defect orders. The bearing tier checks the
formulas against a hand calculation for a 6205 deep-groove ball bearing (9 balls of 7.94 mm on a
39.04 mm pitch, 0 deg: the Case Western Reserve University bearing data's drive-end bearing, whose
published defect frequencies in multiples of the shaft speed are BPFI 5.4152, BPFO 3.5848, FTF
0.39828 and 2 x BSF 4.7135)."""

from __future__ import annotations

import math

import pytest

from twin.errors import SpecError
from twin.kinematics import defect_orders, shaft_orders, train_markers
from twin.presets import preset
from twin.gear_file import gearbox_from_dict
from twin.spec import Bearing

B6205 = Bearing(balls=9, ball_diameter_m=7.94e-3, pitch_diameter_m=39.04e-3, contact_angle_rad=0.0)


def test_6205_defect_orders_match_the_hand_calculation() -> None:
    # by hand: d/D = 7.94 / 39.04 = 0.203381...
    r = 7.94 / 39.04
    hand = {"bpfo": 9 / 2 * (1 - r), "bpfi": 9 / 2 * (1 + r), "bsf": 39.04 / (2 * 7.94) * (1 - r * r), "ftf": (1 - r) / 2}
    assert hand == pytest.approx({"bpfo": 3.5848, "bpfi": 5.4152, "bsf": 4.7135 / 2, "ftf": 0.39828}, rel=2e-4)
    got = defect_orders(B6205)
    for name, value in hand.items():
        assert getattr(got, name) == pytest.approx(value, rel=1e-3)  # 0.1 %


def test_contact_angle_moves_the_orders() -> None:
    angled = defect_orders(Bearing(9, 7.94e-3, 39.04e-3, math.radians(40.0)))
    r = 7.94 / 39.04 * math.cos(math.radians(40.0))
    assert angled.bpfo == pytest.approx(4.5 * (1 - r)) and angled.bpfi == pytest.approx(4.5 * (1 + r))
    # outer and inner ball passes always add up to the number of balls
    assert angled.bpfo + angled.bpfi == pytest.approx(9)


GEAR_FILE = {
    "name": "two-stage",
    "operating_point": {"speed_rpm": 1500, "torque_nm": 100},
    "monitored_stage": 2,
    "stages": [
        {"normal_module_mm": 3, "helix_angle_deg": 15, "face_width_mm": 30,
         "driver": {"teeth": 20, "bearings": [{"name": "6205", "balls": 9, "ball_diameter_mm": 7.94,
                                               "pitch_diameter_mm": 39.04, "contact_angle_deg": 0}]},
         "driven": {"teeth": 60}},
        {"normal_module_mm": 4, "helix_angle_deg": 10, "face_width_mm": 40,
         "driver": {"teeth": 25}, "driven": {"teeth": 50, "bearings": [{"balls": 12, "ball_diameter_mm": 12,
                                                                      "pitch_diameter_mm": 70}]}},
    ],
}


def test_gear_file_bearings_become_orders_of_the_monitored_shaft() -> None:
    box = gearbox_from_dict(GEAR_FILE)
    assert [(b.stage, b.member, b.bearing.balls) for b in box.bearings] == [(0, "driver", 9), (1, "driven", 12)]
    first = box.bearings[0].bearing
    assert (first.balls, first.name, first.contact_angle_rad) == (9, "6205", 0.0)
    assert (first.ball_diameter_m, first.pitch_diameter_m) == pytest.approx((7.94e-3, 39.04e-3))
    # shafts: input, intermediate (1/3), output (1/6) in input orders; the TSA is on stage 2's driver
    assert shaft_orders(box, 1) == pytest.approx((3.0, 1.0, 0.5))
    markers = train_markers(box, 1, 200.0)
    by = {m.label: m.order for m in markers}
    assert by["shaft 1"] == pytest.approx(3.0) and by["shaft 3"] == pytest.approx(0.5)
    assert by["1× mesh 1"] == pytest.approx(60.0) and by["1× mesh 2"] == pytest.approx(25.0)
    assert by["2× mesh 2 +1× shaft 3"] == pytest.approx(50.5) and by["1× mesh 1 −2× shaft 1"] == pytest.approx(54.0)
    d = defect_orders(B6205)
    assert by["BPFO 6205"] == pytest.approx(3 * d.bpfo, rel=1e-3) and by["FTF 6205"] == pytest.approx(3 * d.ftf, rel=1e-3)
    out = defect_orders(Bearing(12, 12e-3, 70e-3))
    assert by["BPFI stage 2 driven"] == pytest.approx(0.5 * out.bpfi)
    assert [m.order for m in markers] == sorted(m.order for m in markers) and max(by.values()) <= 200.0


def test_bearings_leave_the_twin_unchanged() -> None:
    bare = {**GEAR_FILE, "stages": [{**s, "driver": {k: v for k, v in s["driver"].items() if k != "bearings"},
                                     "driven": {k: v for k, v in s["driven"].items() if k != "bearings"}}
                                    for s in GEAR_FILE["stages"]]}
    assert gearbox_from_dict(bare).stages == gearbox_from_dict(GEAR_FILE).stages  # the curves' fingerprint
    stage1 = preset("paper-gb2-stage1")
    assert stage1.bearings == ()
    # a stage cut out of a larger gearbox marks the meshes a sensor on it hears from the others
    companions = sorted(m.order for m in train_markers(stage1, 0, 400.0) if "companion" in m.label)
    expected = sorted(k * o for o in stage1.companion_mesh_orders for k in range(1, 6) if k * o <= 400.0)
    assert expected and companions == pytest.approx(expected)


@pytest.mark.parametrize("bearing, field, words", [
    ({"balls": 2, "ball_diameter_mm": 7.94, "pitch_diameter_mm": 39.04}, "balls", "[3, 200]"),
    ({"balls": 9, "ball_diameter_mm": 40, "pitch_diameter_mm": 39.04}, "ball_diameter_mm", "below the pitch"),
    ({"balls": 9, "ball_diameter_mm": 7.94}, "pitch_diameter_mm", "is required"),
    ({"balls": 9, "ball_diameter_mm": 7.94, "pitch_diameter_mm": 39.04, "contact_angle_deg": 95}, "contact_angle_deg", "[0, pi/2)"),
    ({"balls": 9, "ball_diameter_mm": 7.94, "pitch_diameter_mm": 39.04, "rollers": 3}, "rollers", "unknown key"),
])
def test_bad_bearings_are_refused_naming_the_field(bearing, field, words) -> None:
    data = {**GEAR_FILE, "stages": [{**GEAR_FILE["stages"][0], "driver": {"teeth": 20, "bearings": [bearing]}},
                                    GEAR_FILE["stages"][1]]}
    with pytest.raises(SpecError) as exc:
        gearbox_from_dict(data)
    assert exc.value.field == f"stages[1].driver.bearings[1].{field}" and words in str(exc.value)


def test_a_description_of_counts_or_bearings_is_a_train_with_the_gearbox_orders() -> None:
    from twin.gear_file import description_from_dict
    from twin.spec import GearTrain

    full = gearbox_from_dict(GEAR_FILE)
    assert description_from_dict(GEAR_FILE) == full  # a full description is the gearbox
    counts = {"operating_point": {"speed_rpm": 1500}, "monitored_stage": 2,
              "stages": [{"driver": s["driver"], "driven": s["driven"]} for s in GEAR_FILE["stages"]]}
    train = description_from_dict(counts)
    assert isinstance(train, GearTrain) and train.geometry_missing == (0, 1)
    # the counts give the gearbox's own kinematics: its shafts, meshes, bearings and stage speeds
    assert train.bearings == full.bearings and train.other_mesh_orders(1) == full.other_mesh_orders(1)
    assert train_markers(train, 1, 200.0) == train_markers(full, 1, 200.0)
    assert train.stage_point(1) == pytest.approx((full.stage_operating_point(1).speed_rpm, None))
    assert "of stages 1 and 2, and operating_point.torque_nm," in train.missing_for_depth()
    # one stage given with its geometry, one by its counts: the train names the one without
    mixed = description_from_dict({**counts, "stages": [GEAR_FILE["stages"][0], counts["stages"][1]]})
    assert isinstance(mixed, GearTrain) and "of stage 2," in mixed.missing_for_depth()

    motor = description_from_dict({"bearings": [{"name": "6205", "balls": 9, "ball_diameter_mm": 7.94,
                                                 "pitch_diameter_mm": 39.04}], "operating_point": {"speed_rpm": 1797}})
    assert isinstance(motor, GearTrain) and motor.stages == () and motor.stage_point(0) == (1797.0, None)
    by = {m.label: m.order for m in train_markers(motor, 0, 10.0)}
    assert by == pytest.approx({"shaft 1": 1.0, **{f"{k.upper()} 6205": getattr(defect_orders(B6205), k)
                                                   for k in ("bpfo", "bpfi", "bsf", "ftf")}})
    # the CLI's --teeth: a driver's count alone, the speed from elsewhere
    lone = description_from_dict({"stages": [{"driver": {"teeth": 32}}]}, speed_required=False)
    assert lone.stages[0].driven is None and shaft_orders(lone, 0) == (1.0, None) and lone.speed_rpm is None


B6205_FILE = {"balls": 9, "ball_diameter_mm": 7.94, "pitch_diameter_mm": 39.04}


@pytest.mark.parametrize("data, field", [
    ({"stages": [{"driver": {"teeth": 32}}]}, "operating_point.speed_rpm"),
    ({"stages": [{"driver": {"teeth": 32}}, {"driver": {"teeth": 20}}], "operating_point": {"speed_rpm": 1}},
     "stages[1].driven"),
    ({"stages": [{"driven": {"teeth": 32}}], "operating_point": {"speed_rpm": 1}}, "stages[1].driver"),
    ({"stages": [{"driver": {"teeth": 3}}], "operating_point": {"speed_rpm": 1}}, "teeth"),
    ({"bearings": [], "operating_point": {"speed_rpm": 1}}, "bearings"),
    ({"bearings": [{"balls": 9}], "operating_point": {"speed_rpm": 1}}, "bearings[1].ball_diameter_mm"),
    ({"bearings": [B6205_FILE], "operating_point": {"speed_rpm": -5}}, "operating_point.speed_rpm"),
    ({"bearings": [B6205_FILE], "lubricant": {}, "operating_point": {"speed_rpm": 1}}, "gearbox.lubricant"),
    ({"bearings": [B6205_FILE], "monitored_stage": 2, "operating_point": {"speed_rpm": 1}}, "monitored_stage"),
])
def test_bad_partial_descriptions_are_refused_naming_the_field(data, field) -> None:
    from twin.gear_file import description_from_dict

    with pytest.raises(SpecError) as exc:
        description_from_dict(data)
    assert exc.value.field.startswith(field) or field in str(exc.value), str(exc.value)
