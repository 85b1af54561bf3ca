"""Validated, frozen specifications of gears, gear pairs, gearboxes, lubricants and operating points.

Everything is SI inside (m, rad, Pa, N m, rad/s, K). Conversion from the user-facing units of a
gear file (mm, deg, rpm, degC) happens in :mod:`twin.gear_file`, the one edge where dicts (parsed
from JSON or TOML by the caller) become specs. Validation runs once, at construction, and
raises :class:`twin.errors.SpecError` naming the field and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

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
