"""Time-varying mesh stiffness of healthy and worn helical gears by the potential-energy method.

Paper section 3.1-3.2 (Eq. 19-27) in the form of physics-reference section 4:

* per unit face width, each member's tooth is a non-uniform cantilever on the base circle with
  bending, shear and axial-compression compliances (Eq. 20-22, closed integrands of reference 4.2,
  Gauss-Legendre quadrature), a constant-thickness shank between base and root circle where the
  root lies below the base circle, and the fillet-foundation compliance of Sainsot, Velex &
  Duverger (2004) (Eq. 23, reference 4.3); Hertzian contact after Yang & Lin (Eq. 19) with the EHL
  modulus E' for dissimilar materials; all in series (Eq. 25);
* the helical pair is a stack of staggered spur slices (Fig. 9, Eq. 26): a tooth pair whose z = 0
  face sits at LOA position s0 puts slice z at s0 - z tan(beta_b); a slice is in contact on the
  feasible path of contact;
* worn flanks (Eq. 24, reference 4.6): material removed along the profile normal thins each slice's
  loaded flank by h_w / cos(alpha) at the section of the worn point, and the worn depth of both
  flanks opens a gap that takes slices out of contact under load (reference 4.6-4.7).

Direction: every stiffness here acts along the **transverse line of action** (the slice sum of
reference 4.5, the convention of its reference numbers). The normal of the plane of action is
k_n = k_m / cos^2(beta_b); the dynamic model converts.

Simplifications, each documented in docs/model.md: the load application point on a worn flank is
kept at its unworn LOA position (wear moves it by h_w / cos(beta_b), under 0.1 % of the path), and
the section's centroid shift from one-sided thinning is neglected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from twin.contact import ehl_modulus, transmitted_forces
from twin.errors import SpecError, TwinError
from twin.geometry import MeshGeometry, involute
from twin.loadshare import solve_approach
from twin.spec import Gear, GearPair, OperatingPoint

#: Sainsot et al. (2004) fillet-foundation fit X* = A/theta_f^2 + B h_f^2 + C h_f/theta_f + D/theta_f
#: + E h_f + F, rows L*, M*, P*, Q*; columns A..F (physics-reference 4.3, checked against ROSS).
SAINSOT_COEFFICIENTS = np.array([
    [-5.574e-5, -1.9986e-3, -2.3015e-4, 4.7702e-3, 0.0271, 6.8045],
    [60.111e-5, 28.100e-3, -83.431e-4, -9.9256e-3, 0.1624, 0.9086],
    [-50.952e-5, 185.50e-3, 0.0538e-4, 53.300e-3, 0.2895, 0.9236],
    [-6.2042e-5, 9.0889e-3, -4.0964e-4, 7.8297e-3, -0.1472, 0.6904],
])
DEFAULT_DAMPING_RATIO = 0.07  # mesh damping ratio xi, inside the published 0.03-0.1 (reference 4.8)
Member = Literal[0, 1]


@dataclass(frozen=True, slots=True)
class StiffnessSettings:
    """Numerics of the stiffness model.

    ``slices`` across the face (reference: 100-200 suffice), ``points_per_mesh`` samples per mesh
    period, ``quadrature_nodes`` Gauss-Legendre nodes per compliance integral, ``table_points``
    LOA positions at which the per-width stiffness is tabulated and then interpolated.
    """

    slices: int = 120
    points_per_mesh: int = 512
    quadrature_nodes: int = 40
    table_points: int = 801

    def __post_init__(self) -> None:
        for name, low in (("slices", 1), ("points_per_mesh", 8), ("quadrature_nodes", 4), ("table_points", 8)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 100_000:
                raise SpecError(name, value, f"must be an integer in [{low}, 100000]")


@dataclass(frozen=True, slots=True)
class FlankWear:
    """Normal wear depth (m) of both flanks on a grid: ``depth_m`` (2, profile, width), member 0 the
    driver; ``profile_s_m`` the LOA positions (from N1) of the profile nodes, ``width_z_m`` the face
    positions. This is what :class:`twin.wear.WearResult` produces at one operating hour."""

    profile_s_m: NDArray[np.float64]
    width_z_m: NDArray[np.float64]
    depth_m: NDArray[np.float64]

    def __post_init__(self) -> None:
        s = np.asarray(self.profile_s_m, dtype=float)
        z = np.asarray(self.width_z_m, dtype=float)
        d = np.asarray(self.depth_m, dtype=float)
        if d.shape != (2, s.size, z.size):
            raise SpecError("depth_m", d.shape, f"must have shape (2, {s.size}, {z.size})")
        if s.size < 2 or np.any(np.diff(s) <= 0) or z.size < 1 or np.any(np.diff(z) <= 0):
            raise SpecError("profile_s_m/width_z_m", (s.size, z.size), "must be increasing grids (>= 2 profile nodes)")
        if not np.all(np.isfinite(d)):
            raise SpecError("depth_m", "non-finite", "wear depths must be finite")
        if np.any(d < 0):
            raise SpecError("depth_m", float(d.min()), "wear depth must be >= 0 (material is removed, not added)")

    @classmethod
    def uniform(cls, geom: MeshGeometry, depth_m: float | tuple[float, float]) -> FlankWear:
        """The same depth everywhere on the active flank of each member."""
        d = np.broadcast_to(np.asarray(depth_m, dtype=float), (2,))
        s = np.array([geom.path_start_m, geom.path_end_m])
        z = np.array([0.0, geom.face_width_m])
        return cls(s, z, np.broadcast_to(d[:, None, None], (2, 2, 2)).copy())

    def column(self, member: int, z_m: ArrayLike) -> NDArray[np.float64]:
        """Depth profile (profile nodes x len(z)) of ``member`` interpolated across the face."""
        z = np.asarray(z_m, dtype=float)
        d = self.depth_m[member]
        if self.width_z_m.size == 1:
            return np.repeat(d, z.size, axis=1)
        idx = np.clip(np.searchsorted(self.width_z_m, z) - 1, 0, self.width_z_m.size - 2)
        w = np.clip((z - self.width_z_m[idx]) / (self.width_z_m[idx + 1] - self.width_z_m[idx]), 0.0, 1.0)
        return d[:, idx] * (1 - w) + d[:, idx + 1] * w

    @property
    def max_depth_m(self) -> float:
        return float(self.depth_m.max())


@dataclass(frozen=True, slots=True)
class ToothCompliance:
    """Per-unit-width compliances (m^2/N, i.e. 1/(N/m per m of width)) at LOA positions ``s_m``.

    ``bending``, ``shear``, ``axial``, ``fillet`` have shape (2, n) for driver and driven;
    ``hertz`` shape (n,). ``stiffness_per_width`` is 1 / (sum of all), N/m^2 (Eq. 25).
    """

    s_m: NDArray[np.float64]
    hertz: NDArray[np.float64]
    bending: NDArray[np.float64]
    shear: NDArray[np.float64]
    axial: NDArray[np.float64]
    fillet: NDArray[np.float64]

    @property
    def total(self) -> NDArray[np.float64]:
        return self.hertz + (self.bending + self.shear + self.axial + self.fillet).sum(axis=0)

    @property
    def stiffness_per_width(self) -> NDArray[np.float64]:
        return 1.0 / self.total


def half_tooth_angle_base(gear_teeth: int, profile_shift: float, geom: MeshGeometry) -> float:
    """alpha_2 = (pi/2 + 2 x tan(alpha_n)) / z + inv(alpha_t): half tooth angle on the base circle
    of the transverse section (physics-reference 4.2)."""
    return (math.pi / 2 + 2 * profile_shift * math.tan(geom.normal_pressure_angle_rad)) / gear_teeth + float(
        involute(geom.transverse_pressure_angle_rad))


def bore_radius(gear: Gear, root_radius_m: float) -> float:
    """r_int: the gear's bore, or r_f / 2 where none is given (h_f = 2)."""
    return gear.bore_radius_m if gear.bore_radius_m is not None else root_radius_m / 2


def sainsot_coefficients(theta_f: ArrayLike, h_f: float) -> NDArray[np.float64]:
    """(L*, M*, P*, Q*) of the fillet-foundation fit (paper Eq. 23; Sainsot et al. 2004), shape (4, ...)."""
    t = np.asarray(theta_f, dtype=float)
    a, b, c, d, e, f = (SAINSOT_COEFFICIENTS[:, i].reshape((4,) + (1,) * t.ndim) for i in range(6))
    return a / t**2 + b * h_f**2 + c * h_f / t + d / t + e * h_f + f


def member_compliance(
    geom: MeshGeometry,
    pair: GearPair,
    member: int,
    rho_m: ArrayLike,
    *,
    nodes: int = 40,
    wear_depth_m: NDArray[np.float64] | None = None,
    wear_rho_m: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Bending, shear, axial and fillet compliance per unit width (m^2/N) of one member's tooth loaded
    at radius of curvature ``rho_m`` (paper Eq. 20-23; physics-reference 4.2-4.3).

    ``wear_depth_m`` (n_rho_wear, ...) with ``wear_rho_m`` (n_rho_wear,) gives the normal wear of the
    loaded flank as a function of the flank's radius of curvature (columns broadcast against
    ``rho_m``'s trailing axes); it thins the sections it passes (reference 4.6).
    """
    tooth = _MemberTooth.of(geom, pair, member, rho_m)
    bending, shear, axial = involute_compliance(tooth.load_angle, tooth.a2, tooth.a_up, tooth.rb, tooth.e_mod,
                                                tooth.nu, nodes=nodes, member=member, wear_depth_m=wear_depth_m,
                                                wear_rho_m=wear_rho_m)
    shank_bending, shank_shear, shank_axial, fillet = tooth.root_compliance()
    return bending + shank_bending, shear + shank_shear, axial + shank_axial, fillet


@dataclass(frozen=True, slots=True)
class _MemberTooth:
    """One member's tooth loaded at load angles ``load_angle`` (alpha_1 = rho / r_b - alpha_2)."""

    geom: MeshGeometry
    gear: Gear
    member: int
    load_angle: NDArray[np.float64]
    a2: float
    a_up: float
    rb: float
    e_mod: float
    nu: float

    @classmethod
    def of(cls, geom: MeshGeometry, pair: GearPair, member: int, rho_m: ArrayLike) -> _MemberTooth:
        gear = pair.member("driver" if member == 0 else "driven")
        rb, rf = geom.base_radius_m[member], geom.root_radius_m[member]
        a2 = half_tooth_angle_base(gear.teeth, geom.profile_shift[member], geom)
        a1 = np.asarray(rho_m, dtype=float) / rb - a2  # load angle at the contact (reference 4.2)
        return cls(geom, gear, member, a1, a2, upper_section_angle(rb, rf, a2), rb, gear.material.youngs_modulus_pa,
                   gear.material.poisson_ratio)

    def root_compliance(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The parts wear does not reach: the shank's bending, shear and axial compliance (zero where
        the root lies above the base circle) and the fillet foundation's (Eq. 23)."""
        e_mod, nu, rb, a2 = self.e_mod, self.nu, self.rb, self.a2
        rf = self.geom.root_radius_m[self.member]
        a1 = self.load_angle
        ca1, sa1 = np.cos(a1), np.sin(a1)
        zero = np.zeros_like(a1)
        if rf < rb:
            # constant-thickness shank from the base circle down to the root circle (reference 4.2)
            hb = rb * math.sin(a2)
            x1 = rb * math.cos(a2) - math.sqrt(rf**2 - hb**2)
            a0 = rb * (1 - ca1 * math.cos(a2))
            shank = (((a0 + x1 * ca1) ** 3 - a0**3) / (2 * ca1 * e_mod * hb**3), 1.2 * (1 + nu) * ca1**2 * x1 / (e_mod * hb),
                     sa1**2 * x1 / (2 * e_mod * hb))
            theta_f = math.asin(hb / rf)
        else:
            shank = (zero, zero, zero)
            theta_f = a2 - float(involute(math.acos(rb / rf)))
        h_f = rf / bore_radius(self.gear, rf)
        lstar, mstar, pstar, qstar = sainsot_coefficients(np.asarray(theta_f), h_f)
        u_f = rb / ca1 - rf
        s_f = 2 * rf * theta_f
        fillet = ca1**2 / e_mod * (lstar * (u_f / s_f) ** 2 + mstar * (u_f / s_f) + pstar * (1 + qstar * np.tan(a1) ** 2))
        return (*shank, fillet)


@dataclass(frozen=True, slots=True)
class _Sections:
    """The Gauss-Legendre sections of the involute part of a tooth (physics-reference 4.2), (..., nodes):
    the healthy half thickness over r_b, the flank's radius of curvature where each section meets
    it (wear there thins the section), cos(alpha), and the integrands' weights without the
    thickness: bending sum(w_b / h^3), shear sum(w_s / h), axial sum(w_a / h)."""

    h_over_rb: NDArray[np.float64]
    flank_rho_m: NDArray[np.float64]
    cos_alpha: NDArray[np.float64]
    bending_weight: NDArray[np.float64]
    shear_weight: NDArray[np.float64]
    axial_weight: NDArray[np.float64]

    @classmethod
    def of(cls, load_angle: NDArray[np.float64], a2: float, a_up: float, rb: float, e_mod: float, nu: float,
           nodes: int) -> _Sections:
        a1 = np.asarray(load_angle, dtype=float)
        gx, gw = np.polynomial.legendre.leggauss(nodes)
        lo = -a1
        half = 0.5 * (a_up - lo)
        alpha = lo[..., None] + half[..., None] * (gx + 1.0)  # (..., nodes)
        weight = half[..., None] * gw
        roll = a2 - alpha
        cos_alpha = np.cos(alpha)
        ca1 = np.cos(a1)[..., None]
        sa1 = np.sin(a1)[..., None]
        dx = roll * cos_alpha
        arm = 1.0 + ca1 * (roll * np.sin(alpha) - cos_alpha)
        return cls(np.sin(alpha) + roll * cos_alpha, rb * roll, cos_alpha, 3 * arm**2 * dx / (2 * e_mod) * weight,
                   1.2 * (1 + nu) * dx * ca1**2 / e_mod * weight, dx * sa1**2 / (2 * e_mod) * weight)

    def thinned(self, wear_m: NDArray[np.float64], rb: float, member: int) -> NDArray[np.float64]:
        """h / r_b with the normal wear ``wear_m`` at the sections (h_w / cos(alpha) off the section's
        thickness, reference 4.6); ``wear_m`` may hold a trailing axis of columns after the nodes."""
        extra = wear_m.ndim - self.h_over_rb.ndim
        at = lambda x: x.reshape(x.shape + (1,) * extra)  # noqa: E731
        h = wear_m / (2 * rb * at(self.cos_alpha))
        np.subtract(at(self.h_over_rb), h, out=h)  # in place: a worn table is (table, nodes, columns)
        if np.any(h <= 0):
            raise TwinError(
                f"wear deeper than the tooth: the worn {('driver', 'driven')[member]} section thickness reaches zero "
                f"(max wear {float(np.max(wear_m)) * 1e6:.1f} um)")
        return h

    def integrals(self, h: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Bending, shear and axial compliance per unit width (m^2/N) of sections of thickness h / r_b
        (columns after the nodes as in :meth:`thinned`)."""
        path = "...n,...nc->...c" if h.ndim > self.h_over_rb.ndim else "...n,...n->..."
        inv = 1.0 / h
        cube = inv * inv
        cube *= inv
        return (np.einsum(path, self.bending_weight, cube), np.einsum(path, self.shear_weight, inv),
                np.einsum(path, self.axial_weight, inv))


def involute_compliance(
    load_angle: NDArray[np.float64], a2: float, a_up: float, rb: float, e_mod: float, nu: float, *,
    nodes: int = 40, member: int = 0, wear_depth_m: NDArray[np.float64] | None = None,
    wear_rho_m: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Bending, shear and axial compliance per unit width (m^2/N) of the involute part of the tooth,
    from the contact (alpha = -alpha_1) to ``a_up``: the closed integrands of physics-reference 4.2
    (paper Eq. 20-22) by ``nodes``-point Gauss-Legendre quadrature, vectorised over contacts."""
    a1 = np.asarray(load_angle, dtype=float)
    sec = _Sections.of(a1, a2, a_up, rb, e_mod, nu, nodes)
    h = sec.h_over_rb
    if wear_depth_m is not None:
        h = sec.thinned(_interp_wear(sec.flank_rho_m, wear_rho_m, wear_depth_m, a1.shape), rb, member)
    return sec.integrals(h)


def involute_compliance_quad(load_angle: float, a2: float, a_up: float, e_mod: float, nu: float,
                             epsrel: float = 1e-12) -> tuple[float, float, float]:
    """The same three integrals as :func:`involute_compliance`, written out separately and integrated
    adaptively with ``scipy.integrate.quad``: the oracle the quadrature is checked against."""
    from scipy import integrate

    a1 = float(load_angle)
    h = lambda a: math.sin(a) + (a2 - a) * math.cos(a)  # noqa: E731
    opts = dict(epsabs=0.0, epsrel=epsrel, limit=200)
    bending = integrate.quad(lambda a: 3 * (1 + math.cos(a1) * ((a2 - a) * math.sin(a) - math.cos(a))) ** 2
                             * (a2 - a) * math.cos(a) / (2 * e_mod * h(a) ** 3), -a1, a_up, **opts)[0]
    shear = integrate.quad(lambda a: 1.2 * (1 + nu) * (a2 - a) * math.cos(a) * math.cos(a1) ** 2 / (e_mod * h(a)),
                           -a1, a_up, **opts)[0]
    axial = integrate.quad(lambda a: (a2 - a) * math.cos(a) * math.sin(a1) ** 2 / (2 * e_mod * h(a)),
                           -a1, a_up, **opts)[0]
    return bending, shear, axial


def upper_section_angle(rb: float, rf: float, a2: float) -> float:
    """alpha_up: the integral runs to the base circle (alpha_2) where the root lies below it, else to
    the root circle, alpha_2 - sqrt((r_f/r_b)^2 - 1) (physics-reference 4.2)."""
    return a2 if rf <= rb else a2 - math.sqrt((rf / rb) ** 2 - 1.0)


def _interp_wear(rho_q: NDArray[np.float64], rho_nodes: NDArray[np.float64] | None,
                 depth: NDArray[np.float64], lead_shape: tuple[int, ...] | None) -> NDArray[np.float64]:
    """Wear depth at flank radii ``rho_q`` (lead..., nodes); ``depth`` (n_nodes, cols) with the
    columns matching the last lead axis (``lead_shape``), or with ``lead_shape`` None every column
    at every radius (lead..., nodes, cols), or a single profile. Zero outside the worn (active) profile."""
    if rho_nodes is None:
        raise SpecError("wear_rho_m", None, "is required with wear_depth_m")
    order = np.argsort(rho_nodes)
    r = rho_nodes[order]
    d = depth[order]
    q = np.interp(rho_q, r, np.arange(r.size, dtype=float))
    i0 = np.minimum(q.astype(np.intp), r.size - 2)
    f = q - i0
    inside = (rho_q >= r[0]) & (rho_q <= r[-1])
    if d.ndim == 1:
        return np.where(inside, d[i0] * (1 - f) + d[i0 + 1] * f, 0.0)
    if lead_shape is None:  # every column: one sparse product with the interpolation weights
        n = rho_q.size
        weights = sparse.csr_matrix((np.stack([(1 - f) * inside, f * inside], axis=-1).ravel(),
                                     (np.repeat(np.arange(n), 2), np.stack([i0, i0 + 1], axis=-1).ravel())),
                                    shape=(n, r.size))
        return (weights @ d).reshape(rho_q.shape + d.shape[1:])
    shape = tuple(lead_shape) + rho_q.shape[-1:]
    i0, f, inside = (np.broadcast_to(x, shape) for x in (i0, f, inside))
    col = np.arange(d.shape[1])[:, None]  # the last lead axis
    return np.where(inside, d[i0, col] * (1 - f) + d[i0 + 1, col] * f, 0.0)


def hertz_compliance_per_width(pair: GearPair) -> float:
    """1/k_h per unit width with k_h = pi E' L / 4 (paper Eq. 19, Yang & Lin; E' = E/(1-nu^2) for equal materials)."""
    return 4.0 / (math.pi * ehl_modulus(pair.driver.material, pair.driven.material))


def tooth_compliance(geom: MeshGeometry, pair: GearPair, s_m: ArrayLike, *, nodes: int = 40,
                     wear: FlankWear | None = None, z_m: ArrayLike | None = None) -> ToothCompliance:
    """Per-width compliances of the pair at LOA positions ``s_m`` (Eq. 19-25).

    With ``wear``, ``s_m`` has shape (n_s, n_z) matching the face positions ``z_m`` (n_z,): each
    column is one slice with its own worn profile.
    """
    s = np.asarray(s_m, dtype=float)
    if np.any(s < geom.path_start_m - 1e-9) or np.any(s > geom.path_end_m + 1e-9):
        raise SpecError("s_m", (float(s.min()), float(s.max())), "contact positions must lie on the feasible path of contact")
    rho = geom.radii_of_curvature(s)
    parts = []
    for m in (0, 1):
        if wear is None:
            parts.append(member_compliance(geom, pair, m, rho[m], nodes=nodes))
        else:
            if z_m is None or s.ndim != 2:
                raise SpecError("z_m", z_m, "give the slice positions and s of shape (n_s, n_z) with wear")
            cols = wear.column(m, z_m)  # (profile nodes, n_z)
            rho_nodes = geom.radii_of_curvature(wear.profile_s_m)[m]
            parts.append(member_compliance(geom, pair, m, rho[m], nodes=nodes, wear_depth_m=cols, wear_rho_m=rho_nodes))
    bending, shear, axial, fillet = (np.stack([parts[0][i], parts[1][i]]) for i in range(4))
    return ToothCompliance(s, np.full(s.shape, hertz_compliance_per_width(pair)), bending, shear, axial, fillet)


@dataclass(frozen=True, slots=True)
class MeshStiffness:
    """Mesh stiffness over one mesh period, along the **transverse line of action** (N/m).

    ``total_n_per_m``: tangent stiffness under the transmitted load, the sum over slices in contact
    (a worn gap larger than the approach takes a slice out); for healthy flanks it equals
    ``geometric_n_per_m``, the sum over every slice on the path (thickness effect only, the
    paper's coupling). ``static_te_m``: loaded static transmission error (approach) along the
    transverse LOA. ``single_pair_*``: one tooth pair over its whole engagement, phase in mesh
    periods from its first contact. ``slice_*`` arrays (phase, contacts) are the layout the
    dynamic model needs: per-slice stiffness (N/m), worn gap (m, transverse LOA) and LOA position of
    the slices on the path at each phase (packed: a column is not one slice throughout, and the
    padding has zero stiffness); ``slice_half_width_m`` is half the LOA extent of one slice's contact line (0 for spur gears).
    ``compliance_mean`` gives each component's mean per-width compliance over the path (m^2/N).
    ``direction`` says which direction the stiffness acts in; k_n = k_m / cos^2(beta_b).
    """

    mesh_phase: NDArray[np.float64]
    total_n_per_m: NDArray[np.float64]
    geometric_n_per_m: NDArray[np.float64]
    static_te_m: NDArray[np.float64]
    single_pair_phase: NDArray[np.float64]
    single_pair_n_per_m: NDArray[np.float64]
    slice_stiffness_n_per_m: NDArray[np.float64]
    slice_gap_m: NDArray[np.float64]
    slice_position_m: NDArray[np.float64]
    compliance_mean: dict[str, float]
    transmitted_force_n: float
    base_helix_angle_rad: float
    slice_half_width_m: float = 0.0
    direction: str = "transverse line of action"

    @property
    def mean_n_per_m(self) -> float:
        return float(self.total_n_per_m.mean())

    @property
    def max_n_per_m(self) -> float:
        return float(self.total_n_per_m.max())

    @property
    def min_n_per_m(self) -> float:
        return float(self.total_n_per_m.min())

    @property
    def peak_to_peak_ratio(self) -> float:
        """(max - min) / mean, a fraction."""
        return (self.max_n_per_m - self.min_n_per_m) / self.mean_n_per_m

    @property
    def normal_n_per_m(self) -> NDArray[np.float64]:
        """Stiffness along the normal of the plane of action, k_n = k_m / cos^2(beta_b) (reference 4.5, 5.2)."""
        return self.total_n_per_m / math.cos(self.base_helix_angle_rad) ** 2

    def harmonics(self, orders: int = 4) -> NDArray[np.float64]:
        """Amplitudes of mesh orders 1..``orders`` of ``total_n_per_m`` (N/m)."""
        spec = np.fft.rfft(self.total_n_per_m) / self.total_n_per_m.size
        return 2 * np.abs(spec[1:orders + 1])


@dataclass(frozen=True, slots=True)
class _Layout:
    """Where the slices' contact lines sit at each sample, for the contacts on the path only: per
    sample (row) its contacts packed in slice order, ``pos`` (samples, width) on the LOA (the
    padding at the path's start, with zero stiffness); per contact (flat ``on`` into samples x
    width) the in-path fraction ``inside`` of its strip, its slice ``col`` and the stiffness
    table's row ``i0`` and weight ``frac`` at its position; ``cell`` its entry i0 x slices + col in a
    worn (table, slices) table, flattened."""

    pos: NDArray[np.float64]
    on: NDArray[np.intp]
    inside: NDArray[np.float64]
    i0: NDArray[np.intp]
    frac: NDArray[np.float64]
    col: NDArray[np.intp]
    cell: NDArray[np.intp]

    @classmethod
    def of(cls, geom: MeshGeometry, s_tab: NDArray[np.float64], z: NDArray[np.float64], s0: NDArray[np.float64]) -> _Layout:
        dz = geom.face_width_m / z.size
        tb = math.tan(geom.base_helix_angle_rad)
        start, end = geom.path_start_m, geom.path_end_m
        pos = s0[..., None] - z * tb
        half = 0.5 * dz * tb  # a slice is a strip: its contact line spans +-half around its centre on the LOA
        if half > 0:
            # the strip enters and leaves the path gradually (its in-path fraction), so the total
            # stiffness has no artificial steps at the slice-passing rate (which would excite and
            # alias into the mesh harmonics of the dynamic response)
            inside = np.clip((np.minimum(pos + half, end) - np.maximum(pos - half, start)) / (2 * half), 0.0, 1.0)
        else:
            tol = 1e-12 * geom.path_length_m
            inside = ((pos >= start - tol) & (pos <= end + tol)).astype(float)  # spur: the whole line at once
        col = np.broadcast_to(np.arange(z.size), pos.shape)
        rows = pos.shape[0]
        pos, inside, col = pos.reshape(rows, -1), inside.reshape(rows, -1), col.reshape(rows, -1)
        row, full_col = np.nonzero(inside > 0)  # row-major: each row's contacts in slice order
        counts = np.bincount(row, minlength=rows)
        width = max(int(counts.max()), 1)
        rank = np.arange(row.size) - np.repeat(np.cumsum(counts) - counts, counts)
        on = row * width + rank
        packed = np.full(rows * width, start)
        packed[on] = pos[row, full_col]
        q = np.clip((np.clip(packed[on], start, end) - s_tab[0]) / (s_tab[1] - s_tab[0]), 0.0, s_tab.size - 1.0)
        i0 = np.minimum(q.astype(np.intp), s_tab.size - 2)
        contact_col = col[row, full_col]
        return cls(packed.reshape(rows, width), on, inside[row, full_col], i0, q - i0, contact_col,
                   i0 * z.size + contact_col)

    def stiffness(self, table: NDArray[np.float64], dz: float) -> NDArray[np.float64]:
        """Slice stiffness (N/m) from the per-width table: (table,) healthy, (table, slices) worn."""
        if table.ndim == 1:
            lo, hi = table[self.i0], table[self.i0 + 1]
        else:
            flat = table.ravel()
            lo, hi = flat[self.cell], flat[table.shape[1]:][self.cell]  # rows i0 and i0 + 1
        k = np.zeros(self.pos.size)
        k[self.on] = self.inside * (lo * (1 - self.frac) + hi * self.frac) * dz
        return k.reshape(self.pos.shape)


@dataclass(frozen=True, slots=True)
class MeshStiffnessModel:
    """What the stiffness of every wear state of one pair shares (:func:`mesh_stiffness_model`): the
    compliance integrals' sections at the table's LOA positions (wear only thins them), the
    shank, fillet and Hertz compliance (wear leaves them), the healthy table and stiffness, and
    the slice layouts over a mesh period and over one pair's engagement. :meth:`of` gives the
    stiffness of a wear state at an operating point."""

    geom: MeshGeometry
    settings: StiffnessSettings
    z: NDArray[np.float64]
    s_tab: NDArray[np.float64]
    healthy_table: NDArray[np.float64]
    sections: tuple[_Sections, _Sections]
    #: per member and table position: the compliance wear does not change, Hertz counted once in member 0
    fixed_compliance: NDArray[np.float64]
    mesh: _Layout
    single: _Layout
    healthy_k: NDArray[np.float64]
    healthy_single_n_per_m: NDArray[np.float64]
    compliance_mean: dict[str, float]
    #: the last wear profile grid's weights (:meth:`_profile_weights`)
    profile_cache: dict = field(default_factory=dict, repr=False, compare=False)

    def of(self, op: OperatingPoint, wear: FlankWear | None = None) -> MeshStiffness:
        """TVMS of the helical pair, healthy or worn (paper Eq. 24-26, Fig. 12a; physics-reference
        4.4-4.7); ``op`` supplies the transmitted load for load sharing and the static transmission error."""
        geom, settings = self.geom, self.settings
        if wear is not None and wear.max_depth_m == 0.0:
            wear = None  # zero wear is the healthy flank, by the same arithmetic
        n_t, n_s = settings.points_per_mesh, self.z.size
        dz = geom.face_width_m / n_s
        if wear is None:
            k, single = self.healthy_k, self.healthy_single_n_per_m
            gap = np.zeros_like(k)
        else:
            table = self._worn_table(wear)
            k = self.mesh.stiffness(table, dz)
            single = self.single.stiffness(table, dz).sum(axis=-1)
            # the worn depth of both flanks at each contact on the path, along the transverse LOA
            cols = wear.column(0, self.z) + wear.column(1, self.z)  # (profile nodes, slices)
            i0, f, inside = self._profile_weights(wear.profile_s_m)
            flat, n = cols.ravel(), cols.shape[1]
            depth = np.where(inside, flat[i0 * n + self.mesh.col] * (1 - f) + flat[(i0 + 1) * n + self.mesh.col] * f, 0.0)
            gap = np.zeros(k.size)
            gap[self.mesh.on] = depth / math.cos(geom.base_helix_angle_rad)
            gap = gap.reshape(k.shape)
        _, force_bt, _ = transmitted_forces(geom, op)
        geometric = k.sum(axis=1)
        if force_bt > 0:
            delta = solve_approach(k, gap, force_bt)
            total = np.where(delta[:, None] > gap, k, 0.0).sum(axis=1)
        else:
            delta = np.zeros(n_t)
            total = np.where(gap <= 0, k, 0.0).sum(axis=1)
        n_eng = math.ceil(geom.total_contact_ratio)
        half = 0.5 * dz * math.tan(geom.base_helix_angle_rad)
        return MeshStiffness(np.arange(n_t) / n_t, total, geometric, delta, np.arange(n_eng * n_t) / n_t, single, k,
                             gap, self.mesh.pos, self.compliance_mean, force_bt, geom.base_helix_angle_rad, half)

    def _profile_weights(self, s_nodes: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
        """Where the contacts on the path fall on a wear map's profile grid (node, weight, on the
        grid); a curve's states share their grid, so the last one is kept."""
        key = s_nodes.tobytes()
        if self.profile_cache.get("key") != key:
            pos = np.clip(self.mesh.pos.ravel()[self.mesh.on], self.geom.path_start_m, self.geom.path_end_m)
            q = np.interp(pos, s_nodes, np.arange(s_nodes.size, dtype=float))
            i0 = np.minimum(q.astype(np.intp), s_nodes.size - 2)
            self.profile_cache.update(key=key, weights=(i0, q - i0, (pos >= s_nodes[0]) & (pos <= s_nodes[-1])))
        return self.profile_cache["weights"]

    def _worn_table(self, wear: FlankWear) -> NDArray[np.float64]:
        """k'(s) (N/m^2) on the table positions, per slice (table, slices): the compliance integrals
        run per wear-grid column (Eq. 24), the slices interpolate between columns."""
        geom = self.geom
        zc = np.unique(np.clip(wear.width_z_m, 0.0, geom.face_width_m))
        compliance = self.fixed_compliance.sum(axis=0)[:, None]
        for m in (0, 1):
            sec = self.sections[m]
            rho_nodes = geom.radii_of_curvature(wear.profile_s_m)[m]
            hw = _interp_wear(sec.flank_rho_m, rho_nodes, wear.column(m, zc), None)  # (table, nodes, columns)
            bending, shear, axial = sec.integrals(sec.thinned(hw, geom.base_radius_m[m], m))
            compliance = compliance + bending + shear + axial
        k_cols = 1.0 / compliance
        if zc.size == 1:
            return np.repeat(k_cols, self.z.size, axis=1)
        idx = np.clip(np.searchsorted(zc, self.z) - 1, 0, zc.size - 2)
        w = np.clip((self.z - zc[idx]) / (zc[idx + 1] - zc[idx]), 0.0, 1.0)
        return k_cols[:, idx] * (1 - w) + k_cols[:, idx + 1] * w


def mesh_stiffness_model(geom: MeshGeometry, pair: GearPair, settings: StiffnessSettings | None = None) -> MeshStiffnessModel:
    """The parts of :func:`mesh_stiffness` that do not depend on the wear or the load, computed once."""
    settings = settings or StiffnessSettings()
    n_s, n_t, nodes = settings.slices, settings.points_per_mesh, settings.quadrature_nodes
    start, end = geom.path_start_m, geom.path_end_m
    z = (np.arange(n_s) + 0.5) * geom.face_width_m / n_s
    s_tab = np.linspace(start, end, settings.table_points)
    rho = geom.radii_of_curvature(s_tab)
    teeth = [_MemberTooth.of(geom, pair, m, rho[m]) for m in (0, 1)]
    sections = tuple(_Sections.of(t.load_angle, t.a2, t.a_up, t.rb, t.e_mod, t.nu, nodes) for t in teeth)
    fixed = np.stack([sum(t.root_compliance()) for t in teeth])
    fixed[0] += hertz_compliance_per_width(pair)
    healthy = 1.0 / (fixed.sum(axis=0) + sum(sum(sec.integrals(sec.h_over_rb)) for sec in sections))
    pbt = geom.base_pitch_transverse_m
    n_pairs = math.ceil((geom.path_length_m + geom.face_width_m * math.tan(geom.base_helix_angle_rad)) / pbt) + 1
    phase = np.arange(n_t) / n_t
    mesh = _Layout.of(geom, s_tab, z, start + (phase[:, None] + np.arange(n_pairs)) * pbt)  # pair j entered j periods ago
    single = _Layout.of(geom, s_tab, z, start + np.arange(math.ceil(geom.total_contact_ratio) * n_t) / n_t * pbt)
    dz = geom.face_width_m / n_s
    comp = tooth_compliance(geom, pair, np.linspace(start, end, 201), nodes=nodes)
    means = {
        "hertz": float(comp.hertz.mean()),
        **{f"{name}_{who}": float(getattr(comp, name)[i].mean())
           for name in ("bending", "shear", "axial", "fillet") for i, who in enumerate(("driver", "driven"))},
    }
    return MeshStiffnessModel(geom, settings, z, s_tab, healthy, sections, fixed, mesh, single,
                              mesh.stiffness(healthy, dz), single.stiffness(healthy, dz).sum(axis=-1), means)


def mesh_stiffness(
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    settings: StiffnessSettings | None = None,
    *,
    wear: FlankWear | None = None,
) -> MeshStiffness:
    """TVMS of the helical pair, healthy or worn (:meth:`MeshStiffnessModel.of`); for many wear
    states of one pair build the model once (:func:`mesh_stiffness_model`)."""
    return mesh_stiffness_model(geom, pair, settings).of(op, wear)


def equivalent_mass(inertia_driver: float, inertia_driven: float, rb_driver: float, rb_driven: float) -> float:
    """m_e = I1 I2 / (I1 rb2^2 + I2 rb1^2), kg (physics-reference 4.8)."""
    return inertia_driver * inertia_driven / (inertia_driver * rb_driven**2 + inertia_driven * rb_driver**2)


def mesh_damping(stiffness_n_per_m: ArrayLike, equivalent_mass_kg: float,
                 damping_ratio: float = DEFAULT_DAMPING_RATIO) -> NDArray[np.float64]:
    """c_m(t) = 2 xi sqrt(k_m(t) m_e), N s/m (paper Eq. 27 in its standard form; reference 4.8)."""
    if not 0 <= damping_ratio < 1:
        raise SpecError("damping_ratio", damping_ratio, "must be in [0, 1)")
    return 2 * damping_ratio * np.sqrt(np.asarray(stiffness_n_per_m, dtype=float) * equivalent_mass_kg)


@dataclass(frozen=True, slots=True)
class GearBody:
    """Mass (kg) and polar moment of inertia (kg m^2) of a gear body: a disk of the reference radius
    and the face width with the bore removed (physics-reference 5.5)."""

    mass_kg: float
    inertia_kg_m2: float


def gear_body(geom: MeshGeometry, pair: GearPair, member: int, *, with_shaft: bool = False) -> GearBody:
    """The gear body (a disk of the reference radius, bore removed); with ``with_shaft``, plus the
    solid shaft the gear spec lumps with it (the 13-tooth pinion cut on its shaft)."""
    gear = pair.member("driver" if member == 0 else "driven")
    r_out = geom.reference_radius_m[member]
    rho = gear.material.density_kg_m3
    if with_shaft and gear.shaft_diameter_m is not None:
        # a pinion cut on its shaft: a solid body plus the whole shaft, as physics-reference 5.5 lumps it
        r_s = gear.shaft_diameter_m / 2
        body = rho * math.pi * geom.face_width_m * r_out**2
        shaft = rho * math.pi * gear.shaft_length_m * r_s**2
        return GearBody(body + shaft, 0.5 * body * r_out**2 + 0.5 * shaft * r_s**2)
    r_in = bore_radius(gear, geom.root_radius_m[member])
    mass = rho * math.pi * geom.face_width_m * (r_out**2 - r_in**2)
    return GearBody(mass, 0.5 * mass * (r_out**2 + r_in**2))
