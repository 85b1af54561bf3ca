"""Gear files read into specs: the one edge where dicts (JSON or TOML parsed by the caller), in a
gear file's user units (mm, deg, rpm, degC, GPa, um), become the SI specs of :mod:`twin.spec`.
Every key is checked against the keys its object allows, and a bad value raises
:class:`twin.errors.SpecError` naming the key's path in the file and the value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from twin.errors import SpecError
from twin.spec import (Bearing, FilmDefect, Gear, Gearbox, GearPair, GearTrain, Lubricant, Material,
                       MountedBearing, OperatingPoint, ToothPair)

_MATERIAL_KEYS = {
    "youngs_modulus_gpa": ("youngs_modulus_pa", 1e9),
    "poisson_ratio": ("poisson_ratio", 1.0),
    "hardness_pa": ("hardness_pa", 1.0),
    "roughness_um": ("roughness_rq_m", 1e-6),
    "thermal_effusivity": ("thermal_effusivity", 1.0),
    "density_kg_m3": ("density_kg_m3", 1.0),
}


def _take(data: Mapping[str, Any], where: str, allowed: set[str]) -> None:
    if not isinstance(data, Mapping):
        raise SpecError(where, data, "must be an object")
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise SpecError(f"{where}.{unknown[0]}", data[unknown[0]], f"unknown key; allowed: {sorted(allowed)}")


def _number(data: Mapping[str, Any], key: str, where: str) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{where}.{key}", value, "must be a number")
    return float(value)


def _material(data: Mapping[str, Any], where: str) -> Material:
    _take(data, where, set(_MATERIAL_KEYS))
    kwargs = {_MATERIAL_KEYS[k][0]: _number(data, k, where) * _MATERIAL_KEYS[k][1] for k in data}
    try:
        return Material(**kwargs)
    except SpecError as exc:
        key = next(k for k, (name, _) in _MATERIAL_KEYS.items() if name == exc.field)
        raise SpecError(f"{where}.{key}", data[key], exc.requirement) from None


_BEARING_KEYS = {"balls", "ball_diameter_mm", "pitch_diameter_mm", "contact_angle_deg", "name"}


def _bearing(data: Mapping[str, Any], where: str) -> Bearing:
    _take(data, where, _BEARING_KEYS)
    for key in ("balls", "ball_diameter_mm", "pitch_diameter_mm"):
        if key not in data:
            raise SpecError(f"{where}.{key}", None, "is required")
    balls = data["balls"]
    if isinstance(balls, float) and balls.is_integer():
        balls = int(balls)
    file_keys = {"balls": "balls", "ball_diameter_m": "ball_diameter_mm", "pitch_diameter_m": "pitch_diameter_mm",
                 "contact_angle_rad": "contact_angle_deg"}
    try:
        return Bearing(balls=balls, ball_diameter_m=_number(data, "ball_diameter_mm", where) * 1e-3,
                       pitch_diameter_m=_number(data, "pitch_diameter_mm", where) * 1e-3,
                       contact_angle_rad=math.radians(_number(data, "contact_angle_deg", where))
                       if "contact_angle_deg" in data else 0.0,
                       name=str(data.get("name", "")))
    except SpecError as exc:
        key = file_keys.get(exc.field, exc.field)
        raise SpecError(f"{where}.{key}", data.get(key, exc.value), exc.requirement) from None


def _bearings_of(stage: Mapping[str, Any], index: int, where: str) -> tuple[dict[str, Any], list[MountedBearing]]:
    """The stage's dict without its members' ``bearings`` lists, and those bearings."""
    if not isinstance(stage, Mapping):
        return stage, []
    out, mounted = dict(stage), []
    for member in ("driver", "driven"):
        gear = stage.get(member)
        if isinstance(gear, Mapping) and "bearings" in gear:
            listed = gear["bearings"]
            if not isinstance(listed, list):
                raise SpecError(f"{where}.{member}.bearings", listed, "must be a list of bearings")
            mounted += [MountedBearing(index, member, _bearing(b, f"{where}.{member}.bearings[{i + 1}]"))
                        for i, b in enumerate(listed)]
            out[member] = {k: v for k, v in gear.items() if k != "bearings"}
    return out, mounted


def _gear(data: Mapping[str, Any], where: str) -> Gear:
    _take(data, where, {"teeth", "profile_shift", "bore_radius_mm", "material", "shaft_diameter_mm", "shaft_length_mm"})
    if "teeth" not in data:
        raise SpecError(f"{where}.teeth", None, "is required")
    teeth = data["teeth"]
    if isinstance(teeth, float) and teeth.is_integer():
        teeth = int(teeth)
    shift = data.get("profile_shift")
    bore = data.get("bore_radius_mm")
    return Gear(
        teeth=teeth,
        profile_shift=None if shift is None else _number(data, "profile_shift", where),
        bore_radius_m=None if bore is None else _number(data, "bore_radius_mm", where) * 1e-3,
        material=_material(data.get("material", {}), f"{where}.material"),
        shaft_diameter_m=(_number(data, "shaft_diameter_mm", where) * 1e-3 if "shaft_diameter_mm" in data else None),
        shaft_length_m=(_number(data, "shaft_length_mm", where) * 1e-3 if "shaft_length_mm" in data else None),
    )


_PAIR_FILE_KEYS = {
    "normal_module_m": "normal_module_mm",
    "face_width_m": "face_width_mm",
    "centre_distance_m": "centre_distance_mm",
    "composite_roughness_m": "composite_roughness_um",
}


def pair_from_dict(data: Mapping[str, Any], where: str = "stage") -> GearPair:
    """Build a :class:`GearPair` from a dict in gear-file units (mm, deg)."""
    required = {"driver", "driven", "normal_module_mm", "helix_angle_deg", "face_width_mm"}
    optional = {
        "normal_pressure_angle_deg",
        "centre_distance_mm",
        "convention",
        "addendum_coefficient",
        "dedendum_coefficient",
        "composite_roughness_um",
        "name",
    }
    _take(data, where, required | optional)
    missing = sorted(required - set(data))
    if missing:
        raise SpecError(f"{where}.{missing[0]}", None, "is required")
    kwargs: dict[str, Any] = {
        "driver": _gear(data["driver"], f"{where}.driver"),
        "driven": _gear(data["driven"], f"{where}.driven"),
        "normal_module_m": _number(data, "normal_module_mm", where) * 1e-3,
        "helix_angle_rad": math.radians(_number(data, "helix_angle_deg", where)),
        "face_width_m": _number(data, "face_width_mm", where) * 1e-3,
    }
    if "helix_angle_deg" in data and not 0 <= data["helix_angle_deg"] < 45:
        raise SpecError(f"{where}.helix_angle_deg", data["helix_angle_deg"], "must be in [0, 45) deg")
    if "normal_pressure_angle_deg" in data:
        kwargs["normal_pressure_angle_rad"] = math.radians(_number(data, "normal_pressure_angle_deg", where))
    if data.get("centre_distance_mm") is not None:
        kwargs["centre_distance_m"] = _number(data, "centre_distance_mm", where) * 1e-3
    for key in ("addendum_coefficient", "dedendum_coefficient"):
        if key in data:
            kwargs[key] = _number(data, key, where)
    if data.get("composite_roughness_um") is not None:
        kwargs["composite_roughness_m"] = _number(data, "composite_roughness_um", where) * 1e-6
    if "convention" in data:
        kwargs["convention"] = data["convention"]
    if "name" in data:
        kwargs["name"] = str(data["name"])
    try:
        return GearPair(**kwargs)
    except SpecError as exc:
        file_key = _PAIR_FILE_KEYS.get(exc.field, exc.field)
        raise SpecError(f"{where}.{file_key}", data.get(file_key, exc.value), exc.requirement) from None


def gearbox_from_dict(data: Mapping[str, Any]) -> Gearbox:
    """Build a :class:`Gearbox` from a parsed gear file.

    Accepted shapes: a gearbox ``{"name", "stages": [pair, ...], "operating_point": {...},
    "lubricant": {...}, "monitored_stage": 1}`` (``monitored_stage`` 1-based), or a single pair at
    the top level (with an optional ``operating_point`` and ``lubricant``). ``operating_point`` is
    ``{"speed_rpm", "torque_nm", "bulk_temperature_c"}`` of the first stage's driver.
    """
    if not isinstance(data, Mapping):
        raise SpecError("gear file", type(data).__name__, "must hold an object at the top level")
    top = {"name", "description", "stages", "operating_point", "lubricant", "monitored_stage"}
    if "stages" in data:
        _take(data, "gearbox", top)
        stages_data = data["stages"]
        if not isinstance(stages_data, list) or not stages_data:
            raise SpecError("gearbox.stages", stages_data, "must be a non-empty list of gear pairs")
        parsed = [_bearings_of(s, i, f"stages[{i + 1}]") for i, s in enumerate(stages_data)]
        stages = tuple(pair_from_dict(s, f"stages[{i + 1}]") for i, (s, _) in enumerate(parsed))
        bearings = tuple(b for _, mounted in parsed for b in mounted)
    else:
        pair_keys = {f.name for f in fields(GearPair)} | {
            "normal_module_mm",
            "helix_angle_deg",
            "face_width_mm",
            "normal_pressure_angle_deg",
            "centre_distance_mm",
            "composite_roughness_um",
        }
        pair_data = {k: v for k, v in data.items() if k in pair_keys and k not in top}
        _take(data, "gear file", set(pair_data) | top)
        pair_data, mounted = _bearings_of(pair_data, 0, "pair")
        stages = (pair_from_dict(pair_data, "pair"),)
        bearings = tuple(mounted)
    op_data = data.get("operating_point")
    if op_data is None:
        raise SpecError("operating_point", None, "is required: {speed_rpm, torque_nm[, bulk_temperature_c]}")
    _take(op_data, "operating_point", {"speed_rpm", "torque_nm", "bulk_temperature_c"})
    for key in ("speed_rpm", "torque_nm"):
        if key not in op_data:
            raise SpecError(f"operating_point.{key}", None, "is required")
    op = OperatingPoint.from_rpm(
        _number(op_data, "speed_rpm", "operating_point"),
        _number(op_data, "torque_nm", "operating_point"),
        _number(op_data, "bulk_temperature_c", "operating_point") if "bulk_temperature_c" in op_data else 40.0,
    )
    lub_data = data.get("lubricant", {})
    _take(
        lub_data,
        "lubricant",
        {"viscosity_pa_s", "pressure_viscosity_pa_inv", "molecule_spacing_m", "vibration_period_s", "heat_of_adsorption_kj_mol"},
    )
    defect_kwargs: dict[str, float] = {}
    if "molecule_spacing_m" in lub_data:
        defect_kwargs["molecule_spacing_m"] = _number(lub_data, "molecule_spacing_m", "lubricant")
    if "vibration_period_s" in lub_data:
        defect_kwargs["vibration_period_s"] = _number(lub_data, "vibration_period_s", "lubricant")
    if "heat_of_adsorption_kj_mol" in lub_data:
        defect_kwargs["heat_of_adsorption_j_mol"] = _number(lub_data, "heat_of_adsorption_kj_mol", "lubricant") * 1e3
    lub_kwargs: dict[str, Any] = {"film_defect": FilmDefect(**defect_kwargs)}
    if "viscosity_pa_s" in lub_data:
        lub_kwargs["dynamic_viscosity_pa_s"] = _number(lub_data, "viscosity_pa_s", "lubricant")
    if "pressure_viscosity_pa_inv" in lub_data:
        lub_kwargs["pressure_viscosity_pa_inv"] = _number(lub_data, "pressure_viscosity_pa_inv", "lubricant")
    monitored = data.get("monitored_stage", 1)
    if isinstance(monitored, bool) or not isinstance(monitored, int):
        raise SpecError("monitored_stage", monitored, "must be a 1-based stage number")
    if not 1 <= monitored <= len(stages):
        raise SpecError("monitored_stage", monitored, f"must be 1..{len(stages)}")
    return Gearbox(
        name=str(data.get("name", "custom")),
        stages=stages,
        operating_point=op,
        lubricant=Lubricant(**lub_kwargs),
        monitored_stage=monitored - 1,
        description=str(data.get("description", "")),
        bearings=bearings,
    )


#: The keys of a stage's geometry: a stage without any of them is given by its tooth counts alone.
_PAIR_GEOMETRY_KEYS = {"normal_module_mm", "helix_angle_deg", "face_width_mm", "normal_pressure_angle_deg",
                       "centre_distance_mm", "convention", "addendum_coefficient", "dedendum_coefficient",
                       "composite_roughness_um"}


def _counts_only(stage: Any) -> bool:
    return isinstance(stage, Mapping) and not (set(stage) & _PAIR_GEOMETRY_KEYS)


def description_from_dict(data: Mapping[str, Any], *, speed_required: bool = True) -> Gearbox | GearTrain:
    """A machine description (a parsed gear file, an asset's ``gearbox``): a :class:`Gearbox` when
    every stage gives its geometry (:func:`gearbox_from_dict`), else a :class:`GearTrain`: stages
    with tooth counts only (``{"stages": [{"driver": {"teeth": 32}, "driven": {"teeth": 80}}],
    "operating_point": {"speed_rpm": 1800}}``; the last stage's ``driven`` may be left out), or
    no stages and ``bearings`` (a bearing-only machine: ``{"bearings": [{"balls", "ball_diameter_mm",
    "pitch_diameter_mm"[, "contact_angle_deg", "name"]}], "operating_point": {"speed_rpm"}}``).
    A train's ``operating_point.speed_rpm`` is required unless ``speed_required`` is False (the
    CLI's ``--teeth``, whose speed comes from its options); its ``torque_nm`` is optional.
    """
    if not isinstance(data, Mapping):
        raise SpecError("gear file", type(data).__name__, "must hold an object at the top level")
    stages_data = data.get("stages")
    partial = ("bearings" in data and "stages" not in data) or (
        isinstance(stages_data, list) and any(_counts_only(s) for s in stages_data))
    if not partial:
        return gearbox_from_dict(data)
    _take(data, "gearbox", {"name", "description", "stages", "operating_point", "monitored_stage", "bearings"})
    if "stages" in data:
        if "bearings" in data:
            raise SpecError("gearbox.bearings", data["bearings"], "with stages, give each bearing on its shaft's gear: "
                            "stages[i].driver.bearings or stages[i].driven.bearings")
        pairs, bearings, missing = [], [], []
        for i, stage in enumerate(stages_data):
            where = f"stages[{i + 1}]"
            stage, mounted = _bearings_of(stage, i, where)
            bearings += mounted
            if _counts_only(stage):
                _take(stage, where, {"driver", "driven", "name"})
                if "driver" not in stage:
                    raise SpecError(f"{where}.driver", None, "is required: {teeth}")
                last = i == len(stages_data) - 1
                if "driven" not in stage and not last:
                    raise SpecError(f"{where}.driven", None, "is required on every stage but the last: {teeth}")
                driven = _gear(stage["driven"], f"{where}.driven") if "driven" in stage else None
                pairs.append(ToothPair(_gear(stage["driver"], f"{where}.driver"), driven, str(stage.get("name", ""))))
                missing.append(i)
            else:  # a stage with its geometry, checked as such; the train keeps its counts
                pair = pair_from_dict(stage, where)
                pairs.append(ToothPair(pair.driver, pair.driven, pair.name))
    else:
        listed = data["bearings"]
        if not isinstance(listed, list) or not listed:
            raise SpecError("bearings", listed, "must be a non-empty list of bearings")
        pairs, missing = [], []
        bearings = [MountedBearing(0, "driver", _bearing(b, f"bearings[{i + 1}]")) for i, b in enumerate(listed)]
    op_data = data.get("operating_point", {})
    _take(op_data, "operating_point", {"speed_rpm", "torque_nm", "bulk_temperature_c"})
    if "speed_rpm" not in op_data and speed_required:
        raise SpecError("operating_point.speed_rpm", None, "is required: the machine's nominal speed (of the first "
                        "stage's driver shaft, or of the bearings' shaft), rpm")
    speed = _number(op_data, "speed_rpm", "operating_point") if "speed_rpm" in op_data else None
    torque = _number(op_data, "torque_nm", "operating_point") if "torque_nm" in op_data else None
    monitored = data.get("monitored_stage", 1)
    if isinstance(monitored, bool) or not isinstance(monitored, int):
        raise SpecError("monitored_stage", monitored, "must be a 1-based stage number")
    return GearTrain(str(data.get("name", "custom")), tuple(pairs), speed, torque, tuple(bearings), monitored - 1,
                     description=str(data.get("description", "")), geometry_missing=tuple(missing))
