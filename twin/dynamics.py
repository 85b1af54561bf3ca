"""Eight-degree-of-freedom dynamics of the wearing stage (paper section 3.3, Eq. 28-31;
physics-reference section 5).

Coordinates: three translations per gear centre (y along the transverse line of action, z axial,
x normal to the line of action in the transverse plane) and one rotation per gear. The two
rotations enter the mesh only through the dynamic transmission error d = r_bg theta_g - r_bp theta_p
(both measured in the sense of rotation); their sum is the rigid-body rotation, which the drive's
speed control fixes and which nothing else sees. The solvers therefore integrate 7 coordinates
``COORDINATES`` (6 translations and d, 14 states); :func:`natural_frequencies_hz` reports all eight
modes of the linearised system, the rigid one included.

Mesh force, per slice of every tooth pair in contact (the consistent projection of reference 5.2,
not the paper's printed Eq. 29, section 0 item 11):

    delta_N = (y_g - y_p + d) cos(beta_b) + (z_g - z_p) sin(beta_b)          (normal approach)
    F_k = k_n,k (delta_N - e_n,k) + c_k d(delta_N)/dt   while delta_N > e_n,k        (drive flank)
    F_k = k_n,k (delta_N + j_bn) + c_k d(delta_N)/dt    while delta_N < -j_bn        (back flank)
    F_k = 0                                              in between (across the backlash)
    F_y = F_n cos(beta_b), F_z = F_n sin(beta_b), F_x = mu sum_k s_k F_k      (F_n = sum_k F_k)

with k_n = k_m / cos^2(beta_b) per slice (the stiffness model is transverse), e_n,k the worn gap of
the slice along the normal, and s_k = sign(u1 - u2) reversing at the pitch point. The back flank is
the clearance non-linearity of Kahraman & Singh (J. Sound Vib. 138, 1990): the unworn coast flanks
with the drive side's stiffness, no friction, met when the approach falls below minus the normal
backlash j_bn. Friction acts per
contact with its own moment arms rho_g = s, rho_p = N1N2 - s (reference 5.3, section 0 item 12).

Departure from reference 5.3 (and the paper's Eq. 28): the friction moment on the driven member is
+ s mu F rho_p in its sense of rotation, not - s mu F rho_p. Derived from the contact kinematics,
this is the sign for which friction dissipates mu F |u1 - u2| (the printed sign would dissipate
mu F (u1 + u2)); see docs/model.md.

Mesh damping c_m(t) = 2 xi sqrt(k_m(t) m_e) (Eq. 27), shared among slices in proportion to their
stiffness, expressed along the normal; bearing damping c = 2 zeta sqrt(k m) per direction.

This module is the model (its parameters, the mesh excitation, the equations of motion and their
RK4 step, the response); the solvers are :mod:`twin.shooting` (the periodic orbit: linear
shooting, Newton on the one-period map, marching to settle what is not period-1) and
:mod:`twin.marching` (fixed-step time marching, the reference).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from twin.contact import mesh_frequency_hz, transmitted_forces
from twin.errors import SpecError
from twin.geometry import MeshGeometry
from twin.spec import GearPair, OperatingPoint
from twin.stiffness import MeshStiffness, equivalent_mass, gear_body

COORDINATES: tuple[str, ...] = ("driver_y", "driver_z", "driver_x", "driven_y", "driven_z", "driven_x", "dte")
TRANSLATIONS: tuple[str, ...] = COORDINATES[:6]
WearCoupling = Literal["paper", "full"]
WEAR_COUPLINGS: tuple[str, ...] = ("paper", "full")
#: Normal backlash of a spec made without a geometry, m (the AGMA 2002 minimum of a 74 mm, m 2 pair).
DEFAULT_BACKLASH_M = 105e-6


@dataclass(frozen=True, slots=True)
class DynamicsSpec:
    """Parameters of the dynamic model, SI. Defaults (:func:`default_dynamics_spec`) in docs/model.md.

    Bearings: radial stiffness acts in y and x, axial in z (physics-reference 5.5: 1e8-1e9 N/m
    radial, 1e8-5e8 axial; 5e8 default). Damping ratios: bearings 0.02-0.05, mesh 0.05-0.1;
    friction coefficient 0.03-0.08 (reference 5.4-5.5). ``backlash_m``: the normal backlash j_bn,
    the clearance the teeth cross before the back flanks meet (:func:`default_backlash_m` for a
    pair; :data:`DEFAULT_BACKLASH_M` for a spec made without one).
    """

    driver_mass_kg: float
    driver_inertia_kg_m2: float
    driven_mass_kg: float
    driven_inertia_kg_m2: float
    driver_bearing_radial_n_per_m: float = 5e8
    driver_bearing_axial_n_per_m: float = 5e8
    driven_bearing_radial_n_per_m: float = 5e8
    driven_bearing_axial_n_per_m: float = 5e8
    bearing_damping_ratio: float = 0.03
    mesh_damping_ratio: float = 0.07
    friction_coefficient: float = 0.05
    backlash_m: float = DEFAULT_BACKLASH_M

    UNITS: ClassVar[dict[str, str]] = {
        "driver_mass_kg": "kg",
        "driver_inertia_kg_m2": "kg m^2",
        "driven_mass_kg": "kg",
        "driven_inertia_kg_m2": "kg m^2",
        "driver_bearing_radial_n_per_m": "N/m",
        "driver_bearing_axial_n_per_m": "N/m",
        "driven_bearing_radial_n_per_m": "N/m",
        "driven_bearing_axial_n_per_m": "N/m",
        "bearing_damping_ratio": "1",
        "mesh_damping_ratio": "1",
        "friction_coefficient": "1",
        "backlash_m": "m",
    }

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SpecError(f.name, value, "must be a finite number")
            if f.name.endswith("_ratio"):
                if not 0 <= value < 1:
                    raise SpecError(f.name, value, "must be in [0, 1)")
            elif f.name == "friction_coefficient":
                if not 0 <= value < 1:
                    raise SpecError(f.name, value, "must be in [0, 1)")
            elif value <= 0:
                raise SpecError(f.name, value, "must be > 0")

    def parameters(self) -> dict[str, dict[str, float | str]]:
        """Every parameter with its value and unit (the ``twin params`` listing)."""
        return {name: {"value": float(getattr(self, name)), "unit": unit} for name, unit in self.UNITS.items()}

    def with_values(self, changes: dict[str, float]) -> DynamicsSpec:
        """A copy with some parameters changed by name (``--set NAME=VALUE``)."""
        unknown = sorted(set(changes) - set(self.UNITS))
        if unknown:
            raise SpecError("parameter", unknown[0], f"unknown; known parameters: {', '.join(self.UNITS)}")
        return replace(self, **{k: float(v) for k, v in changes.items()})


def default_backlash_m(geom: MeshGeometry) -> float:
    """The recommended minimum normal backlash of an industrial pair (AGMA 2002; the KHK technical
    reference): j_bn = 2/3 (0.06 + 0.0005 a + 0.03 m_n) mm, a the centre distance and m_n the normal
    module in mm. A gear file gives no tooth-thickness allowance, so this is the twin's backlash."""
    a_mm, m_mm = geom.centre_distance_m * 1e3, geom.normal_module_m * 1e3
    return 2.0 / 3.0 * (0.06 + 0.0005 * a_mm + 0.03 * m_mm) * 1e-3


def default_dynamics_spec(geom: MeshGeometry, pair: GearPair) -> DynamicsSpec:
    """Masses and inertias of the gear bodies with the shafts their specs lump (the 13-tooth pinion's
    25 x 200 mm shaft for the paper's rig), the backlash of :func:`default_backlash_m`, other
    parameters at their defaults."""
    g, p = gear_body(geom, pair, 0, with_shaft=True), gear_body(geom, pair, 1, with_shaft=True)
    return DynamicsSpec(g.mass_kg, g.inertia_kg_m2, p.mass_kg, p.inertia_kg_m2, backlash_m=default_backlash_m(geom))


@dataclass(frozen=True, slots=True)
class Sensor:
    """One accelerometer: a weighted sum of bearing-housing (gear-centre) accelerations, m/s^2.

    Default: the driven member's bearing along the line of action (``driven_y``).
    """

    weights: tuple[tuple[str, float], ...] = (("driven_y", 1.0),)

    def __post_init__(self) -> None:
        if not self.weights:
            raise SpecError("sensor", self.weights, "needs at least one (coordinate, weight)")
        for name, w in self.weights:
            if name not in TRANSLATIONS:
                raise SpecError("sensor", name, f"unknown coordinate; choose from {', '.join(TRANSLATIONS)}")
            if not math.isfinite(w):
                raise SpecError("sensor", w, "weights must be finite")

    @property
    def vector(self) -> NDArray[np.float64]:
        v = np.zeros(len(COORDINATES))
        for name, w in self.weights:
            v[COORDINATES.index(name)] += w
        return v

    @property
    def label(self) -> str:
        return " + ".join(f"{w:g}*{n}" for n, w in self.weights)

    @property
    def member(self) -> str:
        """The member whose x, y, z accelerations the Eq. 31 integral vibration combines."""
        return self.weights[0][0].split("_")[0]


@dataclass(frozen=True, slots=True)
class MeshExcitation:
    """The mesh as the dynamics sees it, sampled at ``phase`` (mesh periods, uniform over one period).

    Per slice contact (columns): ``stiffness_n`` along the normal of the plane of action (N/m),
    ``gap_n`` its worn gap along the normal (m), ``slide_sign`` s_k, and the friction moment arms
    ``arm_driver``/``arm_driven`` (m). ``path_stiffness_n`` is the sum over all slices on the path,
    which sets the mesh damping (Eq. 27).
    """

    phase: NDArray[np.float64]
    stiffness_n: NDArray[np.float64]
    gap_n: NDArray[np.float64]
    slide_sign: NDArray[np.float64]
    arm_driver: NDArray[np.float64]
    arm_driven: NDArray[np.float64]
    coupling: WearCoupling = "full"
    #: per phase row, the active-set sums of :meth:`EquationsOfMotion.sums` with every slice of the path in contact
    #: on the drive side (8, rows), and the widest gap of those slices (-inf on a row without any):
    #: the linear system that every load shares, computed once per excitation
    full_contact_sums: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    widest_gap_n: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        shape = self.stiffness_n.shape
        for name in ("gap_n", "slide_sign", "arm_driver", "arm_driven"):
            if getattr(self, name).shape != shape:
                raise SpecError(name, getattr(self, name).shape, f"must match stiffness_n {shape}")
        if self.phase.shape != shape[:1]:
            raise SpecError("phase", self.phase.shape, f"must have {shape[0]} samples")
        if np.any(self.stiffness_n < 0) or np.any(self.gap_n < 0):
            raise SpecError("stiffness_n/gap_n", "negative", "stiffness and gaps must be >= 0")
        if self.coupling not in WEAR_COUPLINGS:
            raise SpecError("wear_coupling", self.coupling, f"must be one of {WEAR_COUPLINGS}")
        on = self.stiffness_n > 0
        k = np.where(on, self.stiffness_n, 0.0)
        ke, sk = k * self.gap_n, self.slide_sign * k
        ske = sk * self.gap_n
        sums = np.empty((8, shape[0]))
        for j, x in enumerate((k, ke, sk, ske)):
            x.sum(1, out=sums[j])
        # the moment sums through one scratch array: a state's excitation is built once and these
        # (phase, slices) products are only summed
        for j, (x, arm) in enumerate(((sk, self.arm_driver), (ske, self.arm_driver), (sk, self.arm_driven),
                                      (ske, self.arm_driven)), start=4):
            np.multiply(x, arm, out=k)
            k.sum(1, out=sums[j])
        object.__setattr__(self, "full_contact_sums", sums)
        np.copyto(ke, self.gap_n)
        ke[~on] = -np.inf
        object.__setattr__(self, "widest_gap_n", ke.max(axis=1))

    @property
    def path_stiffness_n(self) -> NDArray[np.float64]:
        return self.stiffness_n.sum(axis=1)

    @classmethod
    def from_stiffness(cls, stiffness: MeshStiffness, geom: MeshGeometry, coupling: WearCoupling = "full") -> MeshExcitation:
        """Slice layout of a :class:`MeshStiffness` in the dynamics' terms.

        ``paper``: the worn flank only changes tooth thickness (the slice stiffness), no gap
        (paper Eq. 24-26). ``full``: also the worn gap, a transmission-error excitation with the load
        redistribution and contact loss it causes.
        """
        if coupling not in WEAR_COUPLINGS:
            raise SpecError("wear_coupling", coupling, f"must be one of {WEAR_COUPLINGS}")
        cos_bb = math.cos(stiffness.base_helix_angle_rad)
        k = stiffness.slice_stiffness_n_per_m
        used = np.any(k > 0, axis=0)  # drop slices that never touch the path
        cols = slice(None) if used.all() else used  # a packed layout uses every column: no copies then
        k = k[:, cols] / cos_bb**2
        off = ~(k > 0)
        pos = stiffness.slice_position_m[:, cols]
        gap = stiffness.slice_gap_m[:, cols] * cos_bb if coupling == "full" else np.zeros_like(k)
        gap[off] = 0.0
        # a slice's contact line crosses the pitch point over its LOA extent: its friction turns over
        # gradually (the mean sign over the strip); spur contact lines turn over at once
        half = stiffness.slice_half_width_m
        sign = pos - geom.pitch_point_m
        if half > 0:
            sign /= half
            np.clip(sign, -1.0, 1.0, out=sign)
        else:
            np.sign(sign, out=sign)
        sign[off] = 0.0
        return cls(stiffness.mesh_phase, k, gap, sign, pos, geom.line_of_action_m - pos, coupling)


@dataclass(frozen=True, slots=True)
class _System:
    """Constant parts of the equations of motion (7 coordinates, see module docstring)."""

    mass: NDArray[np.float64]  # (7,) masses; m_e for d
    k_bearing: NDArray[np.float64]
    c_bearing: NDArray[np.float64]
    g: NDArray[np.float64]  # delta_N = g . q
    b_normal: NDArray[np.float64]  # acceleration per unit normal force
    b_friction: NDArray[np.float64]  # per unit friction force
    b_moment_driver: NDArray[np.float64]  # per unit friction moment sum on the driver
    b_moment_driven: NDArray[np.float64]
    drive: NDArray[np.float64]  # constant acceleration from the transmitted torque
    mu: float
    damping_per_stiffness: NDArray[np.float64]  # (P,) c_k / k_k along the normal
    cos_bb: float
    sin_bb: float


def _system(spec: DynamicsSpec, geom: MeshGeometry, op: OperatingPoint, exc: MeshExcitation) -> _System:
    bb = geom.base_helix_angle_rad
    cb, sb = math.cos(bb), math.sin(bb)
    rbg, rbp = geom.base_radius_m
    mg, mp = spec.driver_mass_kg, spec.driven_mass_kg
    me = equivalent_mass(spec.driver_inertia_kg_m2, spec.driven_inertia_kg_m2, rbg, rbp)
    mass = np.array([mg, mg, mg, mp, mp, mp, me])
    kb = np.array([spec.driver_bearing_radial_n_per_m, spec.driver_bearing_axial_n_per_m,
                   spec.driver_bearing_radial_n_per_m, spec.driven_bearing_radial_n_per_m,
                   spec.driven_bearing_axial_n_per_m, spec.driven_bearing_radial_n_per_m, 0.0])
    cbear = 2 * spec.bearing_damping_ratio * np.sqrt(kb * mass)
    g = np.array([cb, sb, 0.0, -cb, -sb, 0.0, cb])
    b_normal = np.array([-cb / mg, -sb / mg, 0.0, cb / mp, sb / mp, 0.0, -cb / me])
    b_friction = np.array([0.0, 0.0, 1.0 / mg, 0.0, 0.0, -1.0 / mp, 0.0])
    b_md = np.zeros(7)
    b_md[6] = -rbg / spec.driver_inertia_kg_m2
    b_mp = np.zeros(7)
    b_mp[6] = -rbp / spec.driven_inertia_kg_m2
    _, force_bt, _ = transmitted_forces(geom, op)
    drive = np.zeros(7)
    drive[6] = force_bt / me
    # c_m = 2 xi sqrt(k_m m_e) along the transverse LOA; along the normal the effective mass of
    # delta_N is m_e / cos^2(beta_b), so c_n = 2 xi sqrt(k_n m_e) / cos(beta_b), shared by stiffness.
    k_path = exc.path_stiffness_n
    with np.errstate(divide="ignore", invalid="ignore"):
        c_per_k = np.where(k_path > 0, 2 * spec.mesh_damping_ratio * np.sqrt(me / k_path) / cb, 0.0)
    return _System(mass, kb, cbear, g, b_normal, b_friction, b_md, b_mp, drive, spec.friction_coefficient,
                   c_per_k, cb, sb)


def state_matrices(sys_: _System, sums: NDArray[np.float64], rows: NDArray[np.intp]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """State matrices A (n, 14, 14) and forcing b (n, 14) of the linear system at the given active sets."""
    n = sums.shape[1]
    cpk = sys_.damping_per_stiffness[rows]
    k_a, ke, sk, ske, sgk, sgke, spk, spke = sums
    mu = sys_.mu
    bk = (k_a[:, None] * sys_.b_normal + mu * (sk[:, None] * sys_.b_friction + sgk[:, None] * sys_.b_moment_driver
                                                 + spk[:, None] * sys_.b_moment_driven))
    bc = bk * cpk[:, None]  # damping sums are the stiffness sums times c/k
    be = (ke[:, None] * sys_.b_normal + mu * (ske[:, None] * sys_.b_friction + sgke[:, None] * sys_.b_moment_driver
                                                + spke[:, None] * sys_.b_moment_driven))
    a = np.zeros((n, 14, 14))
    a[:, :7, 7:] = np.eye(7)
    a[:, 7:, :7] = -np.diag(sys_.k_bearing / sys_.mass) + bk[:, :, None] * sys_.g[None, None, :]
    a[:, 7:, 7:] = -np.diag(sys_.c_bearing / sys_.mass) + bc[:, :, None] * sys_.g[None, None, :]
    b = np.zeros((n, 14))
    b[:, 7:] = sys_.drive - be
    return a, b


@dataclass(frozen=True, slots=True)
class SteadyResponse:
    """Steady response over one mesh period, sampled at ``steps`` equal steps.

    ``displacement_m``/``velocity_m_s``/``acceleration_m_s2`` have shape (7, steps) in
    :data:`COORDINATES` order (the last row is the dynamic transmission error d); ``mesh_force_n``
    (3, steps) is (F_y, F_z, F_x); ``sensor_m_s2`` the sensor signal. ``solver`` says which solver
    produced it, ``contact_loss`` whether any slice lost contact, ``back_contact`` whether the
    backlash closed (back-flank impacts). ``periodic``: the response is a stable period-1 orbit;
    False: it is not (subharmonic or irregular), and the arrays are the mesh-synchronous average
    over ``periods`` settled mesh periods (what a time-synchronous average of a record gives).
    ``floquet_multiplier``: the largest |mu| of the one-period map's monodromy at the orbit (< 1:
    stable; NaN where no orbit was found).
    """

    time_s: NDArray[np.float64]
    displacement_m: NDArray[np.float64]
    velocity_m_s: NDArray[np.float64]
    acceleration_m_s2: NDArray[np.float64]
    mesh_force_n: NDArray[np.float64]
    sensor_m_s2: NDArray[np.float64]
    sensor: Sensor
    mesh_frequency_hz: float
    solver: str
    contact_loss: bool
    periods: int
    back_contact: bool
    periodic: bool
    floquet_multiplier: float

    @property
    def dte_m(self) -> NDArray[np.float64]:
        return self.displacement_m[6]

    @property
    def states(self) -> NDArray[np.float64]:
        """The step states (steps, 14): positions in :data:`COORDINATES` order, then velocities."""
        return np.vstack([self.displacement_m, self.velocity_m_s]).T

    def harmonics(self, signal: NDArray[np.float64] | None = None, count: int = 4) -> NDArray[np.float64]:
        """Amplitudes of mesh harmonics 1..``count`` of ``signal`` (default: the sensor), synchronous,
        no window: A_k = 2 |FFT[k]| / N (physics-reference 5.7)."""
        x = self.sensor_m_s2 if signal is None else signal
        return 2 * np.abs(np.fft.rfft(x)[1:count + 1]) / x.size

    def spectrum(self, signal: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Amplitude spectrum of one period of ``signal`` (default: the sensor): frequencies (Hz, the
        mesh harmonics 0..N/2) and single-sided amplitudes."""
        x = self.sensor_m_s2 if signal is None else signal
        amp = 2 * np.abs(np.fft.rfft(x)) / x.size
        amp[0] /= 2
        return np.arange(amp.size) * self.mesh_frequency_hz, amp

    def integral_vibration(self, count: int = 4) -> NDArray[np.float64]:
        """Eq. 31 at mesh harmonics 1..count: sqrt((|X|^2 + |Y|^2 + |Z|^2) / 3) of the sensor member's
        bearing accelerations."""
        base = 0 if self.sensor.member == "driver" else 3
        amps = [self.harmonics(self.acceleration_m_s2[base + i], count) for i in range(3)]
        return np.sqrt((amps[0] ** 2 + amps[1] ** 2 + amps[2] ** 2) / 3)


class EquationsOfMotion:
    """The equations of motion of one excitation (one spec, operating point and sensor), shared by
    the solvers (:mod:`twin.shooting`, :mod:`twin.marching`): the RK4 step of the
    reference integrator, for one state (time marching) or for every step of a period at once
    (the shooting residual and its Jacobian). ``tables``: the excitation's per-slice tables, shared
    by the models of one excitation (they depend on it alone)."""

    def __init__(self, spec: DynamicsSpec, geom: MeshGeometry, pair: GearPair, op: OperatingPoint,
                 exc: MeshExcitation, sensor: Sensor, periods: int = 1, tables: dict | None = None) -> None:
        if op.speed_rad_s <= 0:
            raise SpecError("speed_rpm", op.speed_rpm, "the dynamics needs a turning gear: speed > 0")
        self.exc, self.sensor = exc, sensor
        self.sys = _system(spec, geom, op, exc)
        self.backlash_m = spec.backlash_m
        self.k_path = exc.path_stiffness_n
        self.f_mesh = mesh_frequency_hz(pair, op)
        self.samples = exc.phase.size
        if self.samples % 2:
            raise SpecError("phase samples", self.samples, "must be even (RK4 half steps)")
        self.steps = self.samples // 2
        # an excitation may span several mesh periods (one tooth's cycle perturbed among them)
        self.h = periods / (self.f_mesh * self.steps)
        self.force_bt_n = float(self.sys.drive[6] * self.sys.mass[6])
        self._shared: dict = {} if tables is None else tables

    def sums(self, rows: NDArray[np.intp], delta_n: NDArray[np.float64]) -> NDArray[np.float64]:
        """Active-set sums at phase ``rows`` for approaches ``delta_n``: (8, len(rows)) holding
        sum k, sum k e, sum s k, sum s k e, sum s k rho_g, sum s k e rho_g, sum s k rho_p, sum s k e rho_p.

        Drive side: the slices with delta_N > e_k, read off the sorted gaps (:meth:`lookup`, as time
        marching does). Back side (delta_N < -j_bn, the backlash closed): every slice of the path,
        unworn, without friction, so it adds k_path to sum k and -k_path j_bn to sum k e."""
        gaps, cum = self.lookup()
        count = (gaps[rows] < delta_n[:, None]).sum(axis=1)
        out = cum[rows, count].T.copy()
        back = delta_n < -self.backlash_m
        if np.any(back):
            kb = np.where(back, self.k_path[rows], 0.0)
            out[0] += kb
            out[1] -= kb * self.backlash_m
        return out

    def step_all(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One RK4 step from each of the period's step states ``xs`` (steps, 14), every stage with its
        own active set as in time marching: the next states Phi_n(x_n) and the Jacobians dPhi_n/dx_n
        (exact wherever no slice switches within the step: the field is affine per active set;
        compiled, :func:`twin.rk4_kernels.period_steps`)."""
        from twin.rk4_kernels import period_steps  # numba's import, only where a non-linear period is shot

        s = self.sys
        gaps, cum = self.lookup()
        return period_steps(np.ascontiguousarray(xs, dtype=float), float(self.h), int(self.samples), s.g, gaps, cum,
                            np.ascontiguousarray(self.k_path, dtype=float), float(self.backlash_m),
                            np.ascontiguousarray(s.damping_per_stiffness, dtype=float), s.k_bearing / s.mass,
                            s.c_bearing / s.mass, s.drive, s.b_normal, s.b_friction, s.b_moment_driver,
                            s.b_moment_driven, float(s.mu))

    def lookup(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per phase row, the slices' gaps in increasing order and the cumulative active-set sums
        (rows, slices + 1, 8): the drive-side sums of an approach delta are the row's sums up to
        the count of gaps below delta (:meth:`sums`; time marching, for one state at a time)."""
        if "lookup" not in self._shared:
            exc = self.exc
            k = exc.stiffness_n
            on = k > 0
            gap = np.where(on, exc.gap_n, np.inf)
            width = max(int(on.sum(1).max()), 1)
            order = np.argsort(gap, axis=1, kind="stable")[:, :width]
            pick = lambda x: np.take_along_axis(x, order, 1)  # noqa: E731
            kk, ee = pick(np.where(on, k, 0.0)), pick(np.where(on, exc.gap_n, 0.0))
            s, rg, rp = pick(exc.slide_sign), pick(exc.arm_driver), pick(exc.arm_driven)
            ke, sk = kk * ee, s * kk
            ske = sk * ee
            # the running sums along each row's contiguous slices, then laid out (rows, width + 1, 8)
            cum = np.zeros((k.shape[0], 8, width + 1))
            for j, x in enumerate((kk, ke, sk, ske, sk * rg, ske * rg, sk * rp, ske * rp)):
                np.cumsum(x, axis=1, out=cum[:, j, 1:])
            self._shared["lookup"] = (pick(gap), np.ascontiguousarray(cum.transpose(0, 2, 1)))
        return self._shared["lookup"]

    def flags(self, xs: NDArray[np.float64]) -> tuple[bool, bool]:
        """(contact loss, back contact) of the step states ``xs``: a slice of the path open on the
        drive side, the backlash closed."""
        delta = np.repeat(xs[:, :7] @ self.sys.g, 2)
        lost = bool(np.any(self.exc.widest_gap_n >= delta))  # some slice's gap at or past the approach
        return lost, bool(np.any(delta < -self.backlash_m))

    def response(self, states: NDArray[np.float64], solver: str, periods: int, *, periodic: bool = True,
                 floquet: float = math.nan, full_contact: bool = False) -> SteadyResponse:
        """The response at the step states; ``full_contact``: every slice of the path is known to be
        in contact on the drive side at every step (the active-set sums are the excitation's own)."""
        rows = np.arange(0, self.samples, 2)
        delta_n = states[:, :7] @ self.sys.g
        sums = self.exc.full_contact_sums[:, rows] if full_contact else self.sums(rows, delta_n)
        a, b = state_matrices(self.sys, sums, rows)
        deriv = np.einsum("nij,nj->ni", a, states) + b
        q, v, acc = states[:, :7].T, states[:, 7:].T, deriv[:, 7:].T
        dvn = self.sys.g @ v
        cpk = self.sys.damping_per_stiffness[rows]
        f_n = sums[0] * delta_n - sums[1] + sums[0] * cpk * dvn
        f_x = self.sys.mu * (sums[2] * delta_n - sums[3] + sums[2] * cpk * dvn)
        force = np.stack([f_n * self.sys.cos_bb, f_n * self.sys.sin_bb, f_x])
        sensor = self.sensor.vector @ acc
        t = np.arange(self.steps) * self.h
        lost, back = self.flags(states)
        return SteadyResponse(t, q, v, acc, force, sensor, self.sensor, self.f_mesh, solver, lost, periods, back,
                              periodic, floquet)


def natural_frequencies_hz(spec: DynamicsSpec, geom: MeshGeometry, mesh_stiffness_n_per_m: float) -> NDArray[np.float64]:
    """Natural frequencies (Hz) of the linearised 8-DOF system, undamped, with the transverse mesh
    stiffness k_m converted to the normal of the plane of action, k_n = k_m / cos^2(beta_b)
    (physics-reference 5.5). Includes the rigid-body rotation (0 Hz)."""
    from scipy.linalg import eigh

    bb = geom.base_helix_angle_rad
    cb, sb = math.cos(bb), math.sin(bb)
    rbg, rbp = geom.base_radius_m
    kn = mesh_stiffness_n_per_m / cb**2
    mass = np.diag([spec.driver_mass_kg] * 3 + [spec.driver_inertia_kg_m2] + [spec.driven_mass_kg] * 3
                   + [spec.driven_inertia_kg_m2])
    # order y, z, x, theta per gear; rotations as base-circle displacements in their sense of rotation
    g = np.array([cb, sb, 0.0, rbg * cb, -cb, -sb, 0.0, -rbp * cb])
    kb = np.diag([spec.driver_bearing_radial_n_per_m, spec.driver_bearing_axial_n_per_m,
                  spec.driver_bearing_radial_n_per_m, 0.0, spec.driven_bearing_radial_n_per_m,
                  spec.driven_bearing_axial_n_per_m, spec.driven_bearing_radial_n_per_m, 0.0])
    w2 = eigh(kn * np.outer(g, g) + kb, mass, eigvals_only=True)
    return np.sqrt(np.clip(w2, 0.0, None)) / (2 * math.pi)
