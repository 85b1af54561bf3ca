"""Validated, frozen specifications of gears, gear pairs, gearboxes, lubricants and operating points.

Everything is SI inside (m, rad, Pa, N m, rad/s, K). Conversion from the user-facing units of a
gear file (mm, deg, rpm, degC) happens in :func:`gearbox_from_dict`, the one edge where dicts
(parsed from JSON or TOML by the caller) become specs. Validation runs once, at construction, and
raises :class:`twin.errors.SpecError` naming the field and the value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from twin.errors import SpecError

Convention = Literal["iso", "paper"]
CONVENTIONS: tuple[str, ...] = ("iso", "paper")
Member = Literal["driver", "driven"]


def _positive(name: str, value: float, upper: float | None = None) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise SpecError(name, value, "must be a finite number > 0")
    if upper is not None and value > upper:
        raise SpecError(name, value, f"must be at most {upper:g} m (is the unit right?)")


def _nonnegative(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise SpecError(name, value, "must be a finite number >= 0")


@dataclass(frozen=True, slots=True)
class Material:
    """Material and surface of one gear.

    Defaults are the paper's Table 1/2 values for case-hardened steel (E = 200 GPa, nu = 0.28,
    Vickers hardness 6.865e9 Pa, roughness Rq 0.8 um). ``thermal_effusivity`` (sqrt(k rho c),
    W s^0.5 m^-2 K^-1) enters only the Blok flash temperature; 1.3e4 is steel's value
    (k = 46 W/m K, rho = 7850 kg/m^3, c = 470 J/kg K). The paper lists k_c without a value.
    """

    youngs_modulus_pa: float = 200e9
    poisson_ratio: float = 0.28
    hardness_pa: float = 6.865e9
    roughness_rq_m: float = 0.8e-6
    thermal_effusivity: float = 1.3e4
    density_kg_m3: float = 7850.0

    def __post_init__(self) -> None:
        _positive("youngs_modulus_pa", self.youngs_modulus_pa)
        _positive("density_kg_m3", self.density_kg_m3, 1e5)
        if not (isinstance(self.poisson_ratio, (int, float)) and 0 <= self.poisson_ratio < 0.5):
            raise SpecError("poisson_ratio", self.poisson_ratio, "must be in [0, 0.5)")
        _positive("hardness_pa", self.hardness_pa)
        _nonnegative("roughness_rq_m", self.roughness_rq_m)
        _positive("thermal_effusivity", self.thermal_effusivity)


@dataclass(frozen=True, slots=True)
class Gear:
    """One member of a pair.

    ``profile_shift`` is the ISO 21771 coefficient x; ``None`` lets the ``iso`` convention choose
    it (see :func:`twin.geometry.resolve_profile_shifts`). ``bore_radius_m`` is the inner rim
    radius of the gear body: it sets the fillet-foundation stiffness (h_f = r_f / r_int, Sainsot
    et al. 2004) and the body's mass and inertia. ``None`` means r_int = r_f / 2 (h_f = 2, a gear
    cut on its shaft or a solid body; inside the fit's validity range 1.4..7).
    ``shaft_diameter_m``/``shaft_length_m``: a solid shaft lumped with the gear in the dynamic model
    (mass and inertia the bearings carry); ``None``: the gear body alone.
    """

    teeth: int
    profile_shift: float | None = None
    bore_radius_m: float | None = None
    material: Material = field(default_factory=Material)
    shaft_diameter_m: float | None = None
    shaft_length_m: float | None = None

    def __post_init__(self) -> None:
        if (self.shaft_diameter_m is None) != (self.shaft_length_m is None):
            raise SpecError("shaft_diameter_m/shaft_length_m", (self.shaft_diameter_m, self.shaft_length_m),
                            "give both or neither")
        if self.shaft_diameter_m is not None:
            _positive("shaft_diameter_m", self.shaft_diameter_m, 5.0)
            _positive("shaft_length_m", self.shaft_length_m, 50.0)
        if isinstance(self.teeth, bool) or not isinstance(self.teeth, int) or not 5 <= self.teeth <= 2000:
            raise SpecError("teeth", self.teeth, "must be an integer in [5, 2000]")
        if self.profile_shift is not None and not (
            isinstance(self.profile_shift, (int, float)) and -1.5 <= self.profile_shift <= 1.5
        ):
            raise SpecError("profile_shift", self.profile_shift, "must be in [-1.5, 1.5] or null")
        if self.bore_radius_m is not None:
            _positive("bore_radius_m", self.bore_radius_m, 20.0)


@dataclass(frozen=True, slots=True)
class GearPair:
    """A helical (or spur, helix 0) external gear pair; ``driver`` drives ``driven``.

    ``centre_distance_m`` ``None`` means the standard (unshifted) centre distance a0.
    ``convention`` selects the tip/root geometry (see :mod:`twin.geometry`): ``iso`` (ISO 21771,
    addendum ha* m_n with profile shift at the real centre distance) or ``paper`` (the transverse
    section treated as a spur gear of module m_t at a0, which reproduces the paper's Table 2).
    ``composite_roughness_m`` overrides R_e = sqrt(Rq1^2 + Rq2^2) (the paper's Table 1 states
    1.1 um while Table 2's 0.8 um per flank gives 1.13 um).
    """

    driver: Gear
    driven: Gear
    normal_module_m: float
    helix_angle_rad: float
    face_width_m: float
    normal_pressure_angle_rad: float = math.radians(20.0)
    centre_distance_m: float | None = None
    convention: Convention = "iso"
    addendum_coefficient: float = 1.0
    dedendum_coefficient: float = 1.25
    composite_roughness_m: float | None = None
    name: str = ""

    def __post_init__(self) -> None:
        # Upper bounds catch unit slips (mm given as m) long before the numbers overflow.
        _positive("normal_module_m", self.normal_module_m, 0.1)
        if not (isinstance(self.helix_angle_rad, (int, float)) and 0 <= self.helix_angle_rad < math.radians(45)):
            raise SpecError(
                "helix_angle_deg", round(math.degrees(self.helix_angle_rad), 6), "must be in [0, 45) deg"
            )
        if not (
            isinstance(self.normal_pressure_angle_rad, (int, float))
            and math.radians(10) <= self.normal_pressure_angle_rad <= math.radians(35)
        ):
            raise SpecError(
                "normal_pressure_angle_deg",
                round(math.degrees(self.normal_pressure_angle_rad), 6),
                "must be in [10, 35] deg",
            )
        _positive("face_width_m", self.face_width_m, 5.0)
        if self.centre_distance_m is not None:
            _positive("centre_distance_m", self.centre_distance_m, 50.0)
        if self.convention not in CONVENTIONS:
            raise SpecError("convention", self.convention, f"must be one of {CONVENTIONS}")
        _positive("addendum_coefficient", self.addendum_coefficient)
        _positive("dedendum_coefficient", self.dedendum_coefficient)
        if self.dedendum_coefficient <= self.addendum_coefficient:
            raise SpecError(
                "dedendum_coefficient", self.dedendum_coefficient, "must exceed addendum_coefficient (tip clearance)"
            )
        if self.composite_roughness_m is not None:
            _nonnegative("composite_roughness_m", self.composite_roughness_m)

    @property
    def gear_ratio(self) -> float:
        """z_driven / z_driver (> 1 for a reduction)."""
        return self.driven.teeth / self.driver.teeth

    def member(self, which: Member) -> Gear:
        if which not in ("driver", "driven"):
            raise SpecError("member", which, "must be 'driver' or 'driven'")
        return self.driver if which == "driver" else self.driven

    def swapped(self) -> GearPair:
        """The same pair with the roles of driver and driven exchanged."""
        return replace(self, driver=self.driven, driven=self.driver)

    def with_convention(self, convention: Convention) -> GearPair:
        return replace(self, convention=convention)

    @property
    def effective_composite_roughness_m(self) -> float:
        if self.composite_roughness_m is not None:
            return self.composite_roughness_m
        return math.hypot(self.driver.material.roughness_rq_m, self.driven.material.roughness_rq_m)


@dataclass(frozen=True, slots=True)
class FilmDefect:
    """Parameters of the fractional film defect (paper Eq. 7; physics-reference 3.3).

    The paper does not state them. Defaults are chosen inside the published ranges
    (Stolarski, *Tribology in Machine Design*: X ~ 1e-9 m, t0 ~ 1e-13..1e-12 s, E_a ~ 10..60 kJ/mol)
    so that the paper's condition gives the paper's wear depth; see ``docs/model.md``.
    X = 1e-9 m (Stolarski's molecular-size estimate) and t0 = 1e-13 s (the fast end of the range)
    are kept; E_a = 34.0 kJ/mol is the one value calibrated: with it ``paper-gb2-stage1`` at the
    test condition reaches 10.0 um maximum depth after 720 h (paper Fig. 7: about 10 um). The
    physics-reference's illustrative 40 kJ/mol gives 1.7 um.
    """

    molecule_spacing_m: float = 1.0e-9
    vibration_period_s: float = 1.0e-13
    heat_of_adsorption_j_mol: float = 34.0e3

    def __post_init__(self) -> None:
        _positive("molecule_spacing_m", self.molecule_spacing_m)
        _positive("vibration_period_s", self.vibration_period_s)
        _positive("heat_of_adsorption_j_mol", self.heat_of_adsorption_j_mol)


@dataclass(frozen=True, slots=True)
class Lubricant:
    """Lubricant at the operating temperature (paper Table 1).

    The paper's eta0 = 0.2883 Pa s is ISO VG 320 gear oil at 40 degC (320 mm^2/s x ~900 kg/m^3),
    which is why the preset bulk temperature is 40 degC.
    """

    dynamic_viscosity_pa_s: float = 0.2883
    pressure_viscosity_pa_inv: float = 2.03e-8
    film_defect: FilmDefect = field(default_factory=FilmDefect)

    def __post_init__(self) -> None:
        _positive("dynamic_viscosity_pa_s", self.dynamic_viscosity_pa_s)
        _positive("pressure_viscosity_pa_inv", self.pressure_viscosity_pa_inv)


@dataclass(frozen=True, slots=True)
class OperatingPoint:
    """Speed and torque of the driving member of one pair, and the bulk oil temperature. The speed is
    kept in rpm as a gear file and a plant give it, so that it reads back exactly (1000 rpm, not
    1000.0000000000001); the physics takes :attr:`speed_rad_s`."""

    speed_rpm: float
    torque_nm: float
    bulk_temperature_k: float = 313.15

    def __post_init__(self) -> None:
        _nonnegative("speed_rpm", self.speed_rpm)
        _nonnegative("torque_nm", self.torque_nm)
        if not (isinstance(self.bulk_temperature_k, (int, float)) and 200 <= self.bulk_temperature_k <= 500):
            raise SpecError("bulk_temperature_k", self.bulk_temperature_k, "must be in [200, 500] K")

    @classmethod
    def from_rpm(cls, speed_rpm: float, torque_nm: float, bulk_temperature_c: float = 40.0) -> OperatingPoint:
        return cls(speed_rpm, torque_nm, bulk_temperature_c + 273.15)

    @property
    def speed_rad_s(self) -> float:
        return self.speed_rpm * 2 * math.pi / 60


@dataclass(frozen=True, slots=True)
class Bearing:
    """A rolling-element bearing: ``balls`` rolling elements of ``ball_diameter_m`` on
    ``pitch_diameter_m``, at ``contact_angle_rad`` (0 for a deep-groove ball bearing under radial
    load). Its defect orders: :func:`twin.kinematics.defect_orders`."""

    balls: int
    ball_diameter_m: float
    pitch_diameter_m: float
    contact_angle_rad: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.balls, bool) or not isinstance(self.balls, int) or not 3 <= self.balls <= 200:
            raise SpecError("balls", self.balls, "must be a whole number in [3, 200]")
        _positive("ball_diameter_m", self.ball_diameter_m, 1.0)
        _positive("pitch_diameter_m", self.pitch_diameter_m, 10.0)
        if not self.ball_diameter_m < self.pitch_diameter_m:
            raise SpecError("ball_diameter_m", self.ball_diameter_m,
                            f"must be below the pitch diameter ({self.pitch_diameter_m} m)")
        if not (math.isfinite(self.contact_angle_rad) and 0 <= self.contact_angle_rad < math.pi / 2):
            raise SpecError("contact_angle_rad", self.contact_angle_rad, "must be in [0, pi/2)")


@dataclass(frozen=True, slots=True)
class MountedBearing:
    """A bearing on the shaft of stage ``stage``'s (0-based) ``member``. Bearings are kept apart from
    the gears: they do not enter the mesh dynamics, so a twin curve is the same with or without them."""

    stage: int
    member: Member
    bearing: Bearing


@dataclass(frozen=True, slots=True)
class Gearbox:
    """Stages in series: the driven member of stage k shares a shaft with the driver of stage k+1.

    ``operating_point`` is that of the first stage's driver; the stages' own operating points follow
    from the tooth ratios without losses (:meth:`stage_operating_point`). ``monitored_stage`` is the
    0-based index of the stage that wears (the CLI's ``--stage`` is 1-based).
    ``companion_mesh_orders``: meshes of stages outside this specification that a sensor on it
    hears (a single stage cut out of a larger gearbox), in orders of the first stage's driver shaft.
    ``bearings``: the rolling-element bearings the gear file gives, on the shafts of the stages' members.
    """

    name: str
    stages: tuple[GearPair, ...]
    operating_point: OperatingPoint
    lubricant: Lubricant = field(default_factory=Lubricant)
    monitored_stage: int = 0
    description: str = ""
    notes: tuple[str, ...] = ()
    companion_mesh_orders: tuple[float, ...] = ()
    #: the bearings the gear file gives (``[[stages.driver.bearings]]``), for their defect orders
    bearings: tuple[MountedBearing, ...] = ()

    def __post_init__(self) -> None:
        if any(not (isinstance(o, (int, float)) and math.isfinite(o) and o > 0) for o in self.companion_mesh_orders):
            raise SpecError("companion_mesh_orders", self.companion_mesh_orders, "must be positive orders")
        if not self.stages:
            raise SpecError("stages", list(self.stages), "must hold at least one gear pair")
        if not (isinstance(self.monitored_stage, int) and 0 <= self.monitored_stage < len(self.stages)):
            raise SpecError(
                "monitored_stage", self.monitored_stage, f"must index one of the {len(self.stages)} stages"
            )

    def stage_operating_point(self, index: int) -> OperatingPoint:
        """Operating point of stage ``index``'s driver (lossless kinematics and torque)."""
        if not (0 <= index < len(self.stages)):
            raise SpecError("stage", index + 1, f"must be 1..{len(self.stages)}")
        speed, torque = self.operating_point.speed_rpm, self.operating_point.torque_nm
        for pair in self.stages[:index]:
            speed /= pair.gear_ratio
            torque *= pair.gear_ratio
        return replace(self.operating_point, speed_rpm=speed, torque_nm=torque)

    def other_mesh_orders(self, index: int) -> tuple[float, ...]:
        """Mesh orders of every other stage (and the companions) relative to stage ``index``'s driver shaft."""
        self.stage(index)  # SpecError for a stage the gearbox lacks
        return self.train.other_mesh_orders(index)

    @property
    def train(self) -> GearTrain:
        """The gearbox's kinematics alone: its tooth counts, bearings and operating point."""
        op = self.operating_point
        return GearTrain(self.name, tuple(ToothPair(p.driver, p.driven, p.name) for p in self.stages), op.speed_rpm,
                         op.torque_nm, self.bearings, self.monitored_stage, self.companion_mesh_orders, self.description)

    def stage(self, index: int) -> GearPair:
        if not (0 <= index < len(self.stages)):
            raise SpecError("stage", index + 1, f"must be 1..{len(self.stages)}")
        return self.stages[index]


@dataclass(frozen=True, slots=True)
class ToothPair:
    """A stage known by its tooth counts (its gears' other data optional): enough for its orders,
    not for its mesh dynamics. ``driven`` None: the output gear's count is not known (the last
    stage of a train only: the shaft after it has no order)."""

    driver: Gear
    driven: Gear | None
    name: str = ""

    @property
    def gear_ratio(self) -> float | None:
        """z_driven / z_driver, None when the driven count is not known."""
        return None if self.driven is None else self.driven.teeth / self.driver.teeth


@dataclass(frozen=True, slots=True)
class GearTrain:
    """A machine known by its kinematics: stages by their tooth counts (possibly none), the
    rolling-element bearings on its shafts, a nominal speed of the first stage's driver shaft
    (``speed_rpm``, None where the caller gives the speed otherwise) and its torque where known.
    Every gearbox has one (:attr:`Gearbox.train`); a machine described only so (tooth counts, or a
    bearing-only machine) has no twin. Without stages the one shaft is the bearings' (stage 0's
    ``driver``). ``geometry_missing``: the 0-based stages given without their geometry."""

    name: str
    stages: tuple[ToothPair, ...]
    speed_rpm: float | None
    torque_nm: float | None = None
    bearings: tuple[MountedBearing, ...] = ()
    monitored_stage: int = 0
    companion_mesh_orders: tuple[float, ...] = ()
    description: str = ""
    geometry_missing: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not self.stages and not self.bearings:
            raise SpecError("stages", [], "give at least one stage (tooth counts) or, for a machine without gears, bearings")
        if any(p.driven is None for p in self.stages[:-1]):
            raise SpecError("driven", None, "is required on every stage but the last (the next stage's driver turns with it)")
        if self.speed_rpm is not None:
            _positive("operating_point.speed_rpm", self.speed_rpm)
        if self.torque_nm is not None:
            _nonnegative("operating_point.torque_nm", self.torque_nm)
        if not (isinstance(self.monitored_stage, int) and 0 <= self.monitored_stage < max(1, len(self.stages))):
            raise SpecError("monitored_stage", self.monitored_stage + 1, f"must be 1..{max(1, len(self.stages))}")

    def stage(self, index: int) -> ToothPair:
        if not (0 <= index < len(self.stages)):
            raise SpecError("stage", index + 1, f"must be 1..{len(self.stages)}" if self.stages else
                            "a machine without gears has no stage")
        return self.stages[index]

    def shaft_speeds(self) -> tuple[float | None, ...]:
        """Every shaft's speed (the first stage's driver shaft, then each stage's driven shaft) in
        orders of the first one; None after a stage whose driven count is not known."""
        speeds: list[float | None] = [1.0]
        for pair in self.stages:
            last, ratio = speeds[-1], pair.gear_ratio
            speeds.append(None if last is None or ratio is None else last / ratio)
        return tuple(speeds)

    def stage_point(self, index: int) -> tuple[float | None, float | None]:
        """(speed in rpm, torque in N m) of stage ``index``'s driver shaft (lossless; None where the
        train does not give it). A machine without gears: its one shaft's."""
        if self.stages:
            self.stage(index)
        elif index != 0:
            raise SpecError("stage", index + 1, "a machine without gears has no stage")
        factor = self.shaft_speeds()[index] if self.stages else 1.0
        return (None if self.speed_rpm is None else self.speed_rpm * factor,
                None if self.torque_nm is None else self.torque_nm / factor)

    def other_mesh_orders(self, index: int) -> tuple[float, ...]:
        """Mesh orders of every other stage (and the companions) relative to stage ``index``'s driver shaft."""
        speeds = self.shaft_speeds()
        base = speeds[index] if self.stages else 1.0
        orders = [pair.driver.teeth * speeds[j] / base for j, pair in enumerate(self.stages) if j != index]
        return tuple(orders) + tuple(o / base for o in self.companion_mesh_orders)

    def missing_for_depth(self) -> str:
        """What the description lacks for a wear depth, in gear-file keys: the geometry of the
        stages given by their counts alone (or the stages themselves), and the torque."""
        geometry = "normal_module_mm, face_width_mm, helix_angle_deg (and normal_pressure_angle_deg, default 20)"
        torque = "" if self.torque_nm is not None else ", and operating_point.torque_nm,"
        if not self.stages:
            return (f"a machine without gears has no mesh to wear: for a wear depth describe its gear stages with "
                    f"their teeth, {geometry}{torque.rstrip(',')}")
        numbers = [str(i + 1) for i in (self.geometry_missing or range(len(self.stages)))]
        which = f"stage {numbers[0]}" if len(numbers) == 1 else f"stages {', '.join(numbers[:-1])} and {numbers[-1]}"
        return f"give {geometry} of {which}{torque} for a wear depth (tooth counts give the orders, not the wear)"


# ----------------------------------------------------------------------------------------------
# The dict edge: gear files (JSON/TOML parsed by the caller) in user units.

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
