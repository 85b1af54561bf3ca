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
    F_k = k_n,k (delta_N - e_n,k) + c_k d(delta_N)/dt   while delta_N > e_n,k, else 0
    F_y = F_n cos(beta_b), F_z = F_n sin(beta_b), F_x = mu sum_k s_k F_k      (F_n = sum_k F_k)

with k_n = k_m / cos^2(beta_b) per slice (the stiffness model is transverse), e_n,k the worn gap of
the slice along the normal, and s_k = sign(u1 - u2) reversing at the pitch point. Friction acts per
contact with its own moment arms rho_g = s, rho_p = N1N2 - s (reference 5.3, section 0 item 12).

Departure from reference 5.3 (and the paper's Eq. 28): the friction moment on the driven member is
+ s mu F rho_p in its sense of rotation, not - s mu F rho_p. Derived from the contact kinematics,
this is the sign for which friction dissipates mu F |u1 - u2| (the printed sign would dissipate
mu F (u1 + u2)); see docs/model.md.

Mesh damping c_m(t) = 2 xi sqrt(k_m(t) m_e) (Eq. 27), shared among slices in proportion to their
stiffness, expressed along the normal; bearing damping c = 2 zeta sqrt(k m) per direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from twin.contact import mesh_frequency_hz, transmitted_forces
from twin.errors import SpecError, TwinError
from twin.geometry import MeshGeometry
from twin.spec import GearPair, OperatingPoint
from twin.stiffness import MeshStiffness, equivalent_mass, gear_body

COORDINATES: tuple[str, ...] = ("driver_y", "driver_z", "driver_x", "driven_y", "driven_z", "driven_x", "dte")
TRANSLATIONS: tuple[str, ...] = COORDINATES[:6]
WearCoupling = Literal["paper", "full"]
WEAR_COUPLINGS: tuple[str, ...] = ("paper", "full")


@dataclass(frozen=True, slots=True)
class DynamicsSpec:
    """Parameters of the dynamic model, SI. Defaults (:func:`default_dynamics_spec`) in docs/model.md.

    Bearings: radial stiffness acts in y and x, axial in z (physics-reference 5.5: 1e8-1e9 N/m
    radial, 1e8-5e8 axial; 5e8 default). Damping ratios: bearings 0.02-0.05, mesh 0.05-0.1;
    friction coefficient 0.03-0.08 (reference 5.4-5.5).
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


def default_dynamics_spec(geom: MeshGeometry, pair: GearPair) -> DynamicsSpec:
    """Masses and inertias of the gear bodies with the shafts their specs lump (the 13-tooth pinion's
    25 x 200 mm shaft for the paper's rig), other parameters at their defaults."""
    g, p = gear_body(geom, pair, 0, with_shaft=True), gear_body(geom, pair, 1, with_shaft=True)
    return DynamicsSpec(g.mass_kg, g.inertia_kg_m2, p.mass_kg, p.inertia_kg_m2)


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
        k = k[:, used] / cos_bb**2
        pos = stiffness.slice_position_m[:, used]
        gap = stiffness.slice_gap_m[:, used] * cos_bb if coupling == "full" else np.zeros_like(k)
        # a slice's contact line crosses the pitch point over its LOA extent: its friction turns over
        # gradually (the mean sign over the strip); spur contact lines turn over at once
        half = stiffness.slice_half_width_m
        sign = np.clip((pos - geom.pitch_point_m) / half, -1.0, 1.0) if half > 0 else np.sign(pos - geom.pitch_point_m)
        return cls(stiffness.mesh_phase, k, np.where(k > 0, gap, 0.0), np.where(k > 0, sign, 0.0), pos,
                   geom.line_of_action_m - pos, coupling)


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


def _sums(exc: MeshExcitation, rows: NDArray[np.intp], delta_n: NDArray[np.float64]) -> NDArray[np.float64]:
    """Active-set sums at phase rows for approaches ``delta_n``: (8, len(rows)) holding
    sum k, sum k e, sum s k, sum s k e, sum s k rho_g, sum s k e rho_g, sum s k rho_p, sum s k e rho_p."""
    k = exc.stiffness_n[rows]
    e = exc.gap_n[rows]
    on = (k > 0) & (e < delta_n[:, None])
    ka = np.where(on, k, 0.0)
    ke = ka * e
    s = exc.slide_sign[rows]
    rg, rp = exc.arm_driver[rows], exc.arm_driven[rows]
    sk, ske = s * ka, s * ke
    return np.stack([ka.sum(1), ke.sum(1), sk.sum(1), ske.sum(1), (sk * rg).sum(1), (ske * rg).sum(1),
                     (sk * rp).sum(1), (ske * rp).sum(1)])


def _matrices(sys_: _System, sums: NDArray[np.float64], rows: NDArray[np.intp]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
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


def _rk4_maps(a: NDArray[np.float64], b: NDArray[np.float64], h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Affine one-step maps x_{n+1} = P_n x_n + q_n of classical RK4 for x' = A(t) x + b(t).

    ``a``/``b`` hold the 2N+1 stage samples (t_n, t_n + h/2, t_{n+1}) of N steps, even rows at steps.
    """
    a0, ah, a1 = a[0:-1:2], a[1::2], a[2::2]
    b0, bh, b1 = b[0:-1:2], b[1::2], b[2::2]
    eye = np.eye(a.shape[-1])
    k1, c1 = a0, b0
    k2, c2 = ah @ (eye + 0.5 * h * k1), np.einsum("nij,nj->ni", ah, 0.5 * h * c1) + bh
    k3, c3 = ah @ (eye + 0.5 * h * k2), np.einsum("nij,nj->ni", ah, 0.5 * h * c2) + bh
    k4, c4 = a1 @ (eye + h * k3), np.einsum("nij,nj->ni", a1, h * c3) + b1
    return eye + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)


@dataclass(frozen=True, slots=True)
class SteadyResponse:
    """Steady periodic response over one mesh period, sampled at ``steps`` equal steps.

    ``displacement_m``/``velocity_m_s``/``acceleration_m_s2`` have shape (7, steps) in
    :data:`COORDINATES` order (the last row is the dynamic transmission error d); ``mesh_force_n``
    (3, steps) is (F_y, F_z, F_x); ``sensor_m_s2`` the sensor signal. ``solver`` says which solver
    produced it, ``contact_loss`` whether any slice lost contact.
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

    @property
    def dte_m(self) -> NDArray[np.float64]:
        return self.displacement_m[6]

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


class _Model:
    """The equations of motion of one excitation, shared by the two solvers."""

    def __init__(self, spec: DynamicsSpec, geom: MeshGeometry, pair: GearPair, op: OperatingPoint,
                 exc: MeshExcitation, sensor: Sensor, periods: int = 1) -> None:
        if op.speed_rad_s <= 0:
            raise SpecError("speed_rpm", op.speed_rpm, "the dynamics needs a turning gear: speed > 0")
        self.exc, self.sensor = exc, sensor
        self.sys = _system(spec, geom, op, exc)
        self.f_mesh = mesh_frequency_hz(pair, op)
        self.samples = exc.phase.size
        if self.samples % 2:
            raise SpecError("phase samples", self.samples, "must be even (RK4 half steps)")
        self.steps = self.samples // 2
        # an excitation may span several mesh periods (one tooth's cycle perturbed among them)
        self.h = periods / (self.f_mesh * self.steps)

    def matrices_at(self, delta_n: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A, b at all 2N+1 stage samples (the last wraps to the period start) for approaches delta_n."""
        rows = np.arange(self.samples + 1) % self.samples
        return _matrices(self.sys, _sums(self.exc, rows, delta_n[rows]), rows)

    def rhs(self, x: NDArray[np.float64], row: int) -> NDArray[np.float64]:
        """x' for one state at phase sample ``row`` (time marching)."""
        r = np.array([row % self.samples])
        delta = np.array([self.sys.g @ x[:7]])
        a, b = _matrices(self.sys, _sums(self.exc, r, delta), r)
        return a[0] @ x + b[0]

    def response(self, states: NDArray[np.float64], delta_n: NDArray[np.float64], solver: str, periods: int,
                 contact_loss: bool) -> SteadyResponse:
        rows = np.arange(0, self.samples, 2)
        sums = _sums(self.exc, rows, delta_n[rows])
        a, b = _matrices(self.sys, sums, rows)
        deriv = np.einsum("nij,nj->ni", a, states) + b
        q, v, acc = states[:, :7].T, states[:, 7:].T, deriv[:, 7:].T
        dn = self.sys.g @ q
        dvn = self.sys.g @ v
        cpk = self.sys.damping_per_stiffness[rows]
        f_n = sums[0] * dn - sums[1] + sums[0] * cpk * dvn
        f_x = self.sys.mu * (sums[2] * dn - sums[3] + sums[2] * cpk * dvn)
        force = np.stack([f_n * self.sys.cos_bb, f_n * self.sys.sin_bb, f_x])
        sensor = self.sensor.vector @ acc
        t = np.arange(self.steps) * self.h
        return SteadyResponse(t, q, v, acc, force, sensor, self.sensor, self.f_mesh, solver, contact_loss, periods)

    def stage_deltas(self, x0: NDArray[np.float64], p: NDArray[np.float64], q: NDArray[np.float64],
                     a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """States at every step and the normal approach at every stage sample of the period."""
        n = self.steps
        xs = np.empty((n, 14))
        x = x0
        for i in range(n):
            xs[i] = x
            x = p[i] @ x + q[i]
        k1 = np.einsum("nij,nj->ni", a[0:-1:2], xs) + b[0:-1:2]
        half = xs + 0.5 * self.h * k1
        delta = np.empty(self.samples)
        delta[0::2] = xs[:, :7] @ self.sys.g
        delta[1::2] = half[:, :7] @ self.sys.g
        return xs, delta


def steady_response(
    exc: MeshExcitation,
    spec: DynamicsSpec,
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    sensor: Sensor | None = None,
    *,
    max_active_set_iterations: int = 30,
    periods: int = 1,
) -> SteadyResponse:
    """Periodic steady-state response by shooting on the exact RK4 one-period map.

    In contact the equations are linear with mesh-periodic coefficients, so each RK4 step of the
    reference integrator is an affine map x -> P_n x + q_n; the steady state is the fixed point of
    their product, solved directly: (I - Phi) x0 = q_total. Contact loss makes the active set
    depend on the response: it is iterated to a fixed point (each pass one linear solve), and if it
    does not settle the result comes from time marching. ``solver`` says which was used.
    The step is T_m / (samples / 2), the excitation's phase samples being the RK4 half steps;
    ``periods`` > 1: the excitation spans that many mesh periods (the step is scaled to match).
    """
    if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
        raise SpecError("periods", periods, "must be an integer >= 1")
    model = _Model(spec, geom, pair, op, exc, sensor or Sensor(), periods)
    # start from the static approach: the smallest delta_N carrying the load with rigid bearings
    delta = np.full(model.samples, np.inf)
    solver = "periodic (linear shooting)"
    contact_loss = False
    for iteration in range(max_active_set_iterations):
        a, b = model.matrices_at(delta)
        p, q = _rk4_maps(a, b, model.h)
        phi, acc = np.eye(14), np.zeros(14)
        for i in range(model.steps):
            phi = p[i] @ phi
            acc = p[i] @ acc + q[i]
        try:
            x0 = np.linalg.solve(np.eye(14) - phi, acc)
        except np.linalg.LinAlgError:
            raise TwinError("periodic solver: the one-period map is singular (an undamped resonance?)") from None
        xs, new_delta = model.stage_deltas(x0, p, q, a, b)
        active_old = exc.gap_n[np.arange(model.samples)] < delta[:, None]
        active_new = exc.gap_n < new_delta[:, None]
        lost = np.any((exc.stiffness_n > 0) & ~active_new)
        contact_loss = contact_loss or bool(lost)
        if np.array_equal(active_old | (exc.stiffness_n == 0), active_new | (exc.stiffness_n == 0)):
            if iteration:
                solver = f"periodic (shooting, {iteration + 1} active-set passes)"
            return model.response(xs, new_delta, solver, 1, bool(lost))
        delta = new_delta
    if periods > 1:
        raise TwinError(f"periodic solver: the active set did not settle in {max_active_set_iterations} passes "
                        f"over {periods} mesh periods")
    march = time_march(exc, spec, geom, pair, op, model.sensor, initial=xs[0])
    return replace(march, solver=f"time marching (active set did not settle in {max_active_set_iterations} passes)")


def _march(model: _Model, x: NDArray[np.float64]):
    """Fixed-step RK4, one mesh period per iteration: yields the states at the period's steps."""
    h, n = model.h, model.steps
    while True:
        xs = np.empty((n, 14))
        for i in range(n):
            xs[i] = x
            r = 2 * i
            k1 = model.rhs(x, r)
            k2 = model.rhs(x + 0.5 * h * k1, r + 1)
            k3 = model.rhs(x + 0.5 * h * k2, r + 1)
            k4 = model.rhs(x + h * k3, r + 2)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        yield xs


@dataclass(frozen=True, slots=True)
class TransientResponse:
    """States (steps, 14) of a fixed-length RK4 run: positions in :data:`COORDINATES` order, then
    velocities; ``time_s`` from the start."""

    time_s: NDArray[np.float64]
    states: NDArray[np.float64]


def transient(exc: MeshExcitation, spec: DynamicsSpec, geom: MeshGeometry, pair: GearPair, op: OperatingPoint,
              *, periods: int, initial: NDArray[np.float64] | None = None) -> TransientResponse:
    """``periods`` mesh periods of RK4 from ``initial`` (default: rest), e.g. to watch transients die out."""
    if isinstance(periods, bool) or not isinstance(periods, int) or not 1 <= periods <= 100_000:
        raise SpecError("periods", periods, "must be an integer in [1, 100000]")
    model = _Model(spec, geom, pair, op, exc, Sensor())
    march = _march(model, np.zeros(14) if initial is None else np.asarray(initial, dtype=float).copy())
    states = np.concatenate([next(march) for _ in range(periods)])
    return TransientResponse(np.arange(states.shape[0]) * model.h, states)


def time_march(
    exc: MeshExcitation,
    spec: DynamicsSpec,
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    sensor: Sensor | None = None,
    *,
    initial: NDArray[np.float64] | None = None,
    tolerance: float = 1e-3,
    harmonics: int = 4,
    min_periods: int = 3,
    max_periods: int = 2000,
) -> SteadyResponse:
    """Reference solver: fixed-step RK4 (step T_m / (samples / 2)) from ``initial`` (default: rest)
    until the sensor's harmonic amplitudes 1..``harmonics`` change by less than ``tolerance``
    (relative) from one mesh period to the next; returns the last period."""
    model = _Model(spec, geom, pair, op, exc, sensor or Sensor())
    march = _march(model, np.zeros(14) if initial is None else np.asarray(initial, dtype=float).copy())
    previous = None
    for period in range(1, max_periods + 1):
        xs = next(march)
        delta = np.repeat(xs[:, :7] @ model.sys.g, 2)
        lost = bool(np.any((exc.stiffness_n > 0) & (exc.gap_n >= delta[:, None])))
        resp = model.response(xs, delta, "time marching (RK4)", period, lost)
        amps = resp.harmonics(count=harmonics)
        if previous is not None and period >= min_periods:
            if np.max(np.abs(amps - previous) / np.maximum(np.abs(amps), 1e-300)) < tolerance:
                return resp
        previous = amps
    raise TwinError(f"time marching did not settle within {max_periods} mesh periods (tolerance {tolerance})")


SolverMethod = Literal["periodic", "time-marching"]


def solve_response(exc: MeshExcitation, spec: DynamicsSpec, geom: MeshGeometry, pair: GearPair,
                   op: OperatingPoint, sensor: Sensor | None = None, *,
                   method: SolverMethod = "periodic") -> SteadyResponse:
    """The steady response by either solver: ``periodic`` (:func:`steady_response`, what the service
    uses) or ``time-marching`` (:func:`time_march` from rest, the reference)."""
    if method == "periodic":
        return steady_response(exc, spec, geom, pair, op, sensor)
    if method == "time-marching":
        return time_march(exc, spec, geom, pair, op, sensor)
    raise SpecError("method", method, "must be 'periodic' or 'time-marching'")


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
