"""Archard wear under mixed EHL on a grid over each flank, over operating hours.

Paper section 2.2-2.3 (Eq. 4-11, 18) in the form of physics-reference section 3:

* per pass, a flank point of member i loses Delta h_i = k Psi (L_a/100) w |u1 - u2| / u_i
  (the exact pressure integral through the Hertz band, section 3.6; the paper's p0 * S_i is larger
  by 4/pi and is not used);
* Psi is the fractional film defect (Eq. 7) at the contact temperature bulk + Blok flash
  temperature (section 3.7); L_a the asperity load ratio (Eq. 8) whose prefactor exponent signs the
  text lost (section 3.4): a documented switch, :data:`ASPERITY_EXPONENTS`;
* the local load per unit length w comes from load sharing among every slice of every tooth pair
  in mesh, with the potential-energy slice stiffness and the worn gap of both flanks opening the
  contact (section 4.7), so wear redistributes the load as it grows;
* the grid has nodes over the feasible active profile (LOA coordinate s, from N1; ends
  included, :func:`profile_nodes`) times the face width (z, edges included); a cell is in contact when the pair's contact line passes it,
  s_pair(t) - z tan(beta_b) = s (section 3.8); every tooth of a member is taken to wear alike;
* accumulation over hours is explicit in time with an adaptive wear-update interval: each update
  may add at most ``max_increment_m`` anywhere, so the redistribution is resolved
  (Flodin & Andersson 1997; Bajpai, Kahraman & Anderson 2004).

The dry Archard reference (paper Fig. 6b) is Psi = 1, L_a = 100 % on the unworn load distribution,
linear in hours: dry wear would reach millimetres, where redistribution by a small-wear model
means nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.contact import contact_kinematics, ehl_modulus, transmitted_forces
from twin.errors import SpecError
from twin.geometry import MeshGeometry
from twin.loadshare import solve_approach
from twin.stiffness import tooth_compliance
from twin.spec import FilmDefect, GearPair, Lubricant, OperatingPoint

GAS_CONSTANT = 8.314462618  # J/(mol K)

AsperityVariant = Literal["C", "A", "B"]
#: Exponents (a, b, c) of W, U, G in the prefactor of paper Eq. 8 (physics-reference 3.4).
#: ``C`` (-0.408, -0.088, -0.103) is the working default (unverified against Masjedi & Khonsari
#: 2012); ``A`` (-0.408, +0.088, +0.103); ``B`` (-0.408, -0.088, +0.103), the variant that gives
#: classic load-sharing magnitudes. The wear coefficient is calibrated with ``C``.
ASPERITY_EXPONENTS: dict[str, tuple[float, float, float]] = {
    "C": (-0.408, -0.088, -0.103),
    "A": (-0.408, 0.088, 0.103),
    "B": (-0.408, -0.088, 0.103),
}
Region = Literal["root", "pitch", "tip"]


def fractional_film_defect(sliding_speed_m_s: ArrayLike, contact_temperature_k: ArrayLike, defect: FilmDefect) -> NDArray[np.float64]:
    """Psi = 1 - exp[-(X / (|u_s| t0)) exp(-E_a / (R_g T_s))] (paper Eq. 7, physics-reference 3.3).

    Psi -> 1 as u_s -> 0 (no sliding, but then no wear either).
    """
    us = np.abs(np.asarray(sliding_speed_m_s, dtype=float))
    ts = np.asarray(contact_temperature_k, dtype=float)
    arrhenius = np.exp(-defect.heat_of_adsorption_j_mol / (GAS_CONSTANT * ts))
    with np.errstate(divide="ignore", over="ignore"):
        exponent = defect.molecule_spacing_m / (us * defect.vibration_period_s) * arrhenius
    return -np.expm1(-exponent)


def asperity_load_ratio_pct(
    load: ArrayLike, speed: ArrayLike, materials: float, hardness: float, roughness: ArrayLike,
    variant: AsperityVariant = "C",
) -> NDArray[np.float64]:
    """L_a (%) of paper Eq. 8 (Masjedi & Khonsari 2012, line contact), clipped to [0, 100].

    Dimensionless inputs: W = w/(E'R), U = eta0 u_r/(E'R), G = alpha E', V = H/E', sigma = R_e/R.
    """
    if variant not in ASPERITY_EXPONENTS:
        raise SpecError("asperity_variant", variant, f"must be one of {sorted(ASPERITY_EXPONENTS)}")
    a, b, c = ASPERITY_EXPONENTS[variant]
    W = np.asarray(load, dtype=float)
    U = np.asarray(speed, dtype=float)
    sig = np.asarray(roughness, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inner = 4470.0 * sig**6.015 * hardness**1.168 * W**0.485 * U**-3.741 * materials**-2.898
        la = 0.005 * W**a * U**b * materials**c * np.log1p(inner)
    return np.clip(np.where(W > 0, la, 0.0), 0.0, 100.0)


def flash_temperature_k(
    friction: float, load_per_length_n_m: ArrayLike, u1: ArrayLike, u2: ArrayLike, half_width_m: ArrayLike, effusivity: float,
) -> NDArray[np.float64]:
    """Blok flash temperature 1.11 mu w |sqrt(u1) - sqrt(u2)| / (B sqrt(2 a_h)), K (physics-reference 3.7)."""
    w = np.asarray(load_per_length_n_m, dtype=float)
    ah = np.asarray(half_width_m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = 1.11 * friction * w * np.abs(np.sqrt(u1) - np.sqrt(u2)) / (effusivity * np.sqrt(2 * ah))
    return np.where(ah > 0, dt, 0.0)


def wear_increment_per_pass(
    wear_coefficient_m2_n: float, asperity_share: ArrayLike, load_per_length_n_m: ArrayLike,
    sliding_speed_m_s: ArrayLike, surface_speed_m_s: ArrayLike,
) -> NDArray[np.float64]:
    """Wear depth (m) one flank point loses in one pass through the contact.

    Delta h_i = k (Psi L_a/100) w |u1 - u2| / u_i: paper Eq. 11 and 18 with the pressure integrated
    exactly through the Hertz band (physics-reference 3.6). ``asperity_share`` is Psi L_a / 100
    (1 for dry Archard, Eq. 4-5). Zero where the point does not move (u_i = 0).
    """
    u = np.asarray(surface_speed_m_s, dtype=float)
    slide = np.abs(np.asarray(sliding_speed_m_s, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(u > 0, slide / u, 0.0)
    return wear_coefficient_m2_n * np.asarray(asperity_share) * np.asarray(load_per_length_n_m) * ratio


@dataclass(frozen=True, slots=True)
class WearSettings:
    """Numerics and model switches of the wear simulation (defaults documented in docs/model.md).

    ``friction_coefficient`` enters only the flash temperature. Load sharing uses the
    potential-energy stiffness per unit width of the healthy flank (:mod:`twin.stiffness`).
    """

    profile_cells: int = 40
    width_cells: int = 24
    wear_coefficient_m2_n: float = 1.0e-16
    asperity_variant: AsperityVariant = "C"
    friction_coefficient: float = 0.05
    max_increment_m: float = 0.25e-6
    max_update_hours: float = 36.0

    def __post_init__(self) -> None:
        for name in ("profile_cells", "width_cells"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 4 <= value <= 2000:
                raise SpecError(name, value, "must be an integer in [4, 2000]")
        for name in ("wear_coefficient_m2_n", "max_increment_m", "max_update_hours"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SpecError(name, value, "must be a finite number > 0")
        if not (isinstance(self.friction_coefficient, (int, float)) and 0 <= self.friction_coefficient < 1):
            raise SpecError("friction_coefficient", self.friction_coefficient, "must be in [0, 1)")
        if self.asperity_variant not in ASPERITY_EXPONENTS:
            raise SpecError("asperity_variant", self.asperity_variant, f"must be one of {sorted(ASPERITY_EXPONENTS)}")


@dataclass(frozen=True, slots=True)
class WearResult:
    """Wear depth maps at the requested operating hours.

    ``depth_m`` has shape (hours, 2, profile, width): member 0 is the driver, 1 the driven; depths
    are normal to the flank. ``profile_s_m`` are the LOA positions (from N1) of the profile cells,
    ``width_z_m`` the face positions. ``load_per_length_n_m`` is the local w on the unworn flank
    (profile x width). ``max_depth_region`` classifies the deepest point of ``max_depth_member``
    at the last hour: ``pitch`` within 10 % of the active profile length of the pitch point,
    ``root`` towards that member's root, ``tip`` towards its tip.
    """

    hours: NDArray[np.float64]
    depth_m: NDArray[np.float64]
    dry_archard_depth_m: NDArray[np.float64]
    profile_s_m: NDArray[np.float64]
    width_z_m: NDArray[np.float64]
    load_per_length_n_m: NDArray[np.float64]
    pitch_point_m: float
    path_start_m: float
    path_end_m: float
    updates: int
    mean_update_cycles: float
    settings: WearSettings
    max_depth_member: Literal["driver", "driven"] = field(init=False)
    max_depth_region: Region = field(init=False)
    max_depth_position_m: float = field(init=False)

    def __post_init__(self) -> None:
        last = self.depth_m[-1]
        member = int(np.argmax(last.reshape(2, -1).max(axis=1)))
        i, _ = np.unravel_index(np.argmax(last[member]), last[member].shape)
        s = float(self.profile_s_m[i])
        object.__setattr__(self, "max_depth_member", "driver" if member == 0 else "driven")
        object.__setattr__(self, "max_depth_position_m", s)
        object.__setattr__(self, "max_depth_region", classify_region(
            s, self.pitch_point_m, self.path_end_m - self.path_start_m, self.max_depth_member))

    @property
    def max_depth_m(self) -> NDArray[np.float64]:
        """Largest depth of either member at each hour, m."""
        return self.depth_m.reshape(len(self.hours), -1).max(axis=1)

    @property
    def dry_archard_max_depth_m(self) -> NDArray[np.float64]:
        return self.dry_archard_depth_m.reshape(len(self.hours), -1).max(axis=1)


def classify_region(s_m: float, pitch_point_m: float, path_length_m: float, member: str) -> Region:
    """``pitch`` within 10 % of the path length of the pitch point; else root or tip of ``member``.

    The driver's root meets the mate near N1 (small s), the driven member's root near N2 (large s).
    """
    if abs(s_m - pitch_point_m) <= 0.1 * path_length_m:
        return "pitch"
    below = s_m < pitch_point_m
    return "root" if below == (member == "driver") else "tip"


@dataclass(frozen=True, slots=True)
class _Mesh:
    """Precomputed contact layout: for each grid cell (profile, width), every contact in mesh at the
    instant the reference tooth pair's contact line passes that cell, the cell's own contact first
    (last axis), the others on the path after it (padded with contacts of zero stiffness)."""

    s: NDArray[np.float64]
    z: NDArray[np.float64]
    weight: NDArray[np.float64]
    idx0: NDArray[np.intp]
    frac: NDArray[np.float64]
    column: NDArray[np.intp]
    stiffness: NDArray[np.float64]


def profile_nodes(geom: MeshGeometry, cells: int) -> NDArray[np.float64]:
    """LOA positions (m) of the profile grid: ``cells`` nodes spanning the feasible path, ends included.

    The deepest wear sits at an end of the path (the driven member's root), so the ends are grid
    nodes and the maximum does not drift with refinement. Where the path is clipped at an
    interference point (N1 or N2) the radius of curvature there is zero and the wear rate infinite:
    that end node moves half a node spacing inward (only the ``paper`` convention of the 59/13 pair).
    """
    start, end = geom.path_start_m, geom.path_end_m
    half = 0.5 * (end - start) / (cells - 1)
    if start <= 0.0:
        start += half
    if end >= geom.line_of_action_m:
        end -= half
    return np.linspace(start, end, cells)


def _layout(geom: MeshGeometry, settings: WearSettings, stiffness_per_width: NDArray[np.float64]) -> _Mesh:
    n_p, n_w = settings.profile_cells, settings.width_cells
    s = profile_nodes(geom, n_p)
    ds = (s[-1] - s[0]) / (n_p - 1)
    z = np.linspace(0.0, geom.face_width_m, n_w)
    weight = np.full(n_w, geom.face_width_m / (n_w - 1))
    weight[[0, -1]] *= 0.5  # trapezoidal slice widths: the edge slices are half slices
    tb = math.tan(geom.base_helix_angle_rad)
    g = geom.path_length_m
    n_max = math.ceil((g + geom.face_width_m * tb) / geom.base_pitch_transverse_m)
    offsets = np.arange(-n_max, n_max + 1) * geom.base_pitch_transverse_m
    # contact (n, k) at the instant cell (i, j) is in contact: s_i + (z_j - z_k) tan(beta_b) + n p_bt
    pos = (s[:, None, None, None] + (z[:, None] - z[None, :])[None, :, None, :] * tb + offsets[None, None, :, None])
    tol = 1e-9 * g
    active = (pos >= geom.path_start_m - tol) & (pos <= geom.path_end_m + tol)
    q = np.clip((pos - s[0]) / ds, 0.0, n_p - 1.0)
    idx0 = np.minimum(np.floor(q).astype(np.intp), n_p - 2)
    frac = q - idx0
    k_local = stiffness_per_width[idx0] * (1 - frac) + stiffness_per_width[idx0 + 1] * frac
    stiffness = np.where(active, k_local * weight[None, None, None, :], 0.0)
    column = np.broadcast_to(np.arange(n_w)[None, None, None, :], pos.shape)
    shape = (n_p, n_w, offsets.size * n_w)
    # only the contacts on the path share the load: keep those (most of the offsets x slices are
    # off it at any instant), the cell's own (offset 0, slice j) first
    own = (int(n_max) * n_w + np.arange(n_w))[None, :, None]
    rank = np.where(np.arange(shape[2]) == own, 0, np.where(active.reshape(shape), 1, 2))
    order = np.argsort(rank, axis=-1, kind="stable")[..., : int((rank < 2).sum(axis=-1).max())]
    keep = lambda x: np.take_along_axis(np.ascontiguousarray(x).reshape(shape), order, axis=-1)  # noqa: E731
    return _Mesh(s, z, weight, keep(idx0), keep(frac), keep(column), keep(stiffness))


def _local_load(mesh: _Mesh, gap_m: NDArray[np.float64], force_n: float) -> NDArray[np.float64]:
    """Local w (N/m) at every node for gap map ``gap_m`` (profile x width), by exact load sharing."""
    e = gap_m[mesh.idx0, mesh.column] * (1 - mesh.frac) + gap_m[mesh.idx0 + 1, mesh.column] * mesh.frac
    delta = solve_approach(mesh.stiffness, e, force_n)
    return mesh.stiffness[..., 0] * np.clip(delta - e[..., 0], 0.0, None) / mesh.weight[None, :]


@dataclass(frozen=True, slots=True)
class LoadHistory:
    """Piecewise-constant operating points: ``points[i]`` runs from ``start_hours[i]`` to the next
    start (the last to the end of the simulation). The first start is 0 h."""

    start_hours: tuple[float, ...]
    points: tuple[OperatingPoint, ...]

    def __post_init__(self) -> None:
        starts = np.asarray(self.start_hours, dtype=float)
        if starts.size == 0 or starts.size != len(self.points):
            raise SpecError("load_history", (starts.size, len(self.points)), "needs one start hour per operating point, at least one")
        if not np.all(np.isfinite(starts)) or starts[0] != 0.0 or np.any(np.diff(starts) <= 0):
            raise SpecError("load_history.start_hours", starts.tolist(), "must start at 0 and increase strictly")

    def index_at(self, seconds: float) -> int:
        """The segment in force at ``seconds`` (a boundary belongs to the segment it starts)."""
        return int(np.searchsorted(np.asarray(self.start_hours) * 3600.0, seconds * (1 + 1e-12), side="right") - 1)


def simulate_wear(
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    lubricant: Lubricant,
    hours: Sequence[float] | ArrayLike,
    settings: WearSettings | None = None,
    *,
    stiffness_per_width_n_per_m2: ArrayLike | None = None,
    progress: Callable[[float], None] | None = None,
    load_history: LoadHistory | None = None,
    stop_depth_m: float | None = None,
) -> WearResult:
    """Mixed-EHL wear of both flanks after each of ``hours`` (paper Eq. 6-11, 18; Fig. 6-7).

    ``stiffness_per_width_n_per_m2`` optionally gives the slice stiffness per unit width (N/m^2) at
    the profile nodes; default: the potential-energy profile of the healthy pair
    (:func:`twin.stiffness.tooth_compliance`). ``progress`` is called with the fraction done.
    ``load_history`` runs the flanks through piecewise-constant operating points instead of ``op``
    alone, the worn profile carried across each change (no update straddles one); ``op`` then only
    sets the unworn ``load_per_length_n_m`` and the dry reference. With ``stop_depth_m`` the run
    ends at the first of ``hours`` where the largest depth has passed it (the result holds the
    hours up to that one).
    """
    settings = settings or WearSettings()
    h_req = np.asarray(hours, dtype=float).ravel()
    if h_req.size == 0 or not np.all(np.isfinite(h_req)) or np.any(h_req < 0):
        raise SpecError("hours", h_req.tolist(), "must be a non-empty list of finite values >= 0")
    if np.any(np.diff(h_req) < 0):
        raise SpecError("hours", h_req.tolist(), "must be in increasing order")
    n_p, n_w = settings.profile_cells, settings.width_cells
    if stiffness_per_width_n_per_m2 is None:
        k_profile = tooth_compliance(geom, pair, profile_nodes(geom, n_p)).stiffness_per_width
    else:
        k_profile = np.asarray(stiffness_per_width_n_per_m2, dtype=float)
        if k_profile.shape != (n_p,) or not np.all(np.isfinite(k_profile)) or np.any(k_profile <= 0):
            raise SpecError("stiffness_per_width_n_per_m2", k_profile.shape, f"must be {n_p} finite values > 0")
    mesh = _layout(geom, settings, k_profile)
    history = load_history or LoadHistory((0.0,), (op,))
    rates = [_rate_model(mesh, geom, pair, p, lubricant, settings) for p in history.points]
    changes = np.asarray(history.start_hours[1:], dtype=float) * 3600.0
    rev_hz = np.array([op.speed_rad_s, op.speed_rad_s / pair.gear_ratio]) / (2 * math.pi)

    depth = np.zeros((2, n_p, n_w))
    dry_rate, w0 = _rate_model(mesh, geom, pair, op, lubricant, settings)(depth, False)
    out = np.empty((h_req.size, 2, n_p, n_w))
    t, updates, end = 0.0, 0, float(h_req[-1]) * 3600.0
    for n, target in enumerate(h_req * 3600.0):
        while t < target * (1 - 1e-12):
            segment = history.index_at(t)
            rate, _ = rates[segment](depth, True)
            peak = float(rate.max())
            dt = target - t
            if segment < changes.size:
                dt = min(dt, changes[segment] - t)
            dt = min(dt, settings.max_update_hours * 3600.0)
            if peak > 0:
                dt = min(dt, settings.max_increment_m / peak)
            depth = depth + rate * dt
            t += dt
            updates += 1
            if progress is not None and end > 0:
                progress(min(t / end, 1.0))
        out[n] = depth
        if stop_depth_m is not None and float(depth.max()) >= stop_depth_m:
            h_req, out = h_req[: n + 1], out[: n + 1]
            break
    if progress is not None:
        progress(1.0)
    dry = dry_rate[None] * (h_req * 3600.0)[:, None, None, None]
    mesh_hz = rev_hz[0] * pair.driver.teeth
    cycles = end * mesh_hz / updates if updates else 0.0
    return WearResult(h_req, out, dry, mesh.s, mesh.z, w0, geom.pitch_point_m, geom.path_start_m,
                      geom.path_end_m, updates, cycles, settings)


RateModel = Callable[[NDArray[np.float64], bool], tuple[NDArray[np.float64], NDArray[np.float64]]]


def _rate_model(mesh: _Mesh, geom: MeshGeometry, pair: GearPair, op: OperatingPoint, lubricant: Lubricant,
                settings: WearSettings) -> RateModel:
    """Wear rate dh/dt (m/s) of both members, and the local w, for given depth maps at ``op``."""
    _, force_bt, _ = transmitted_forces(geom, op)
    kin = contact_kinematics(geom, pair, op, mesh.s)
    u = kin.surface_speed_m_s  # (2, n_p)
    us = np.abs(kin.sliding_speed_m_s)
    radius = kin.equivalent_radius_m
    m1, m2 = pair.driver.material, pair.driven.material
    e_prime = ehl_modulus(m1, m2)
    rev_hz = np.array([op.speed_rad_s, op.speed_rad_s / pair.gear_ratio]) / (2 * math.pi)
    hardness = min(m1.hardness_pa, m2.hardness_pa)
    effusivity = math.sqrt(m1.thermal_effusivity * m2.thermal_effusivity)
    speed_group = lubricant.dynamic_viscosity_pa_s * kin.rolling_speed_m_s / (e_prime * radius)
    material_group = lubricant.pressure_viscosity_pa_inv * e_prime
    roughness_group = pair.effective_composite_roughness_m / radius
    cos_bb = math.cos(geom.base_helix_angle_rad)

    def wear_rate(depth: NDArray[np.float64], lubricated: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        w = _local_load(mesh, (depth[0] + depth[1]) / cos_bb, force_bt)  # (n_p, n_w)
        if lubricated:
            ah = np.sqrt(8 * w * radius[:, None] / (math.pi * e_prime))
            t_s = op.bulk_temperature_k + flash_temperature_k(
                settings.friction_coefficient, w, u[0][:, None], u[1][:, None], ah, effusivity)
            psi = fractional_film_defect(us[:, None], t_s, lubricant.film_defect)
            la = asperity_load_ratio_pct(w / (e_prime * radius[:, None]), speed_group[:, None], material_group,
                                         hardness / e_prime, roughness_group[:, None], settings.asperity_variant)
            share = psi * la / 100.0
        else:
            share = np.ones_like(w)
        per_pass = wear_increment_per_pass(settings.wear_coefficient_m2_n, share[None], w[None], us[None, :, None],
                                           u[:, :, None])
        return per_pass * rev_hz[:, None, None], w

    return wear_rate
