"""Kinematics and Hertzian contact along the transverse line of action.

Paper Eq. 12-17 with the corrections of physics-reference 2.1-2.3 and 3.5: surface speeds are
u_i = omega_i rho_i (Eq. 16-17 written from N1 rather than from the pitch point), and the Hertz
half width and pressure use the Hertz modulus E* explicitly (section 0, item 6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.geometry import MeshGeometry
from twin.spec import GearPair, Material, OperatingPoint


def ehl_modulus(m1: Material, m2: Material) -> float:
    """E' with 2/E' = (1-nu1^2)/E1 + (1-nu2^2)/E2, Pa (paper Table 1; 217.0 GPa for the paper's steel)."""
    return 2.0 / ((1 - m1.poisson_ratio**2) / m1.youngs_modulus_pa + (1 - m2.poisson_ratio**2) / m2.youngs_modulus_pa)


def hertz_modulus(m1: Material, m2: Material) -> float:
    """E* with 1/E* = (1-nu1^2)/E1 + (1-nu2^2)/E2 = E'/2, Pa (physics-reference 2.3)."""
    return ehl_modulus(m1, m2) / 2.0


def hertz_half_width(load_per_length_n_m: ArrayLike, radius_m: ArrayLike, hertz_modulus_pa: float) -> NDArray[np.float64]:
    """a_h = sqrt(4 w R / (pi E*)), m (paper Eq. 12 with E = E*, physics-reference 3.5)."""
    w = np.asarray(load_per_length_n_m, dtype=float)
    return np.sqrt(4.0 * w * np.asarray(radius_m, dtype=float) / (math.pi * hertz_modulus_pa))


def hertz_peak_pressure(load_per_length_n_m: ArrayLike, radius_m: ArrayLike, hertz_modulus_pa: float) -> NDArray[np.float64]:
    """p0 = 2 w / (pi a_h) = sqrt(w E* / (pi R)), Pa (paper Eq. 13, the peak Hertz pressure)."""
    w = np.asarray(load_per_length_n_m, dtype=float)
    return np.sqrt(w * hertz_modulus_pa / (math.pi * np.asarray(radius_m, dtype=float)))


@dataclass(frozen=True, slots=True)
class ContactKinematics:
    """Kinematics at LOA positions ``s_m`` (arrays over positions; (2, n) arrays are driver, driven).

    ``surface_speed_m_s`` u_i = omega_i rho_i; ``sliding_speed_m_s`` u1 - u2 (changes sign at the
    pitch point); ``rolling_speed_m_s`` the mean entrainment speed (u1 + u2)/2;
    ``slide_to_roll`` SRR = u_s / u_r; ``equivalent_radius_m`` the transverse R_t = rho1 rho2/(rho1+rho2).
    """

    s_m: NDArray[np.float64]
    radius_of_curvature_m: NDArray[np.float64]
    surface_speed_m_s: NDArray[np.float64]
    sliding_speed_m_s: NDArray[np.float64]
    rolling_speed_m_s: NDArray[np.float64]
    slide_to_roll: NDArray[np.float64]
    equivalent_radius_m: NDArray[np.float64]


def angular_speeds(pair: GearPair, op: OperatingPoint) -> tuple[float, float]:
    """(omega_driver, omega_driven), rad/s."""
    return op.speed_rad_s, op.speed_rad_s / pair.gear_ratio


def mesh_frequency_hz(pair: GearPair, op: OperatingPoint) -> float:
    """f_m = z1 n1 / 60 (physics-reference 1.7)."""
    return pair.driver.teeth * op.speed_rad_s / (2 * math.pi)


def contact_kinematics(geom: MeshGeometry, pair: GearPair, op: OperatingPoint, s_m: ArrayLike) -> ContactKinematics:
    """Rolling and sliding speeds along the LOA (paper Eq. 16-17; physics-reference 2.1-2.2)."""
    s = np.asarray(s_m, dtype=float)
    rho = geom.radii_of_curvature(s)
    w1, w2 = angular_speeds(pair, op)
    u = np.stack([w1 * rho[0], w2 * rho[1]])
    us = u[0] - u[1]
    ur = 0.5 * (u[0] + u[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        srr = np.where(ur > 0, us / ur, 0.0)
        radius = np.where(rho.sum(axis=0) > 0, rho[0] * rho[1] / rho.sum(axis=0), 0.0)
    return ContactKinematics(s, rho, u, us, ur, srr, radius)


def transmitted_forces(geom: MeshGeometry, op: OperatingPoint) -> tuple[float, float, float]:
    """(F_t, F_bt, F_n), N: tangential force at the operating pitch circle T1/r_w1, the force along
    the transverse LOA T1/r_b1, and the normal tooth force F_bt / cos(beta_b) (physics-reference 2.2)."""
    f_bt = op.torque_nm / geom.base_radius_m[0]
    return op.torque_nm / geom.operating_pitch_radius_m[0], f_bt, f_bt / math.cos(geom.base_helix_angle_rad)
