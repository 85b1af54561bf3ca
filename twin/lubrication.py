"""Film thickness and lubrication regime (paper Eq. 3, Fig. 4; physics-reference 2.4).

The paper reports lambda ~ 1.48 (low-speed stage) and ~ 5 (high-speed stage). At its stated
inputs Eq. 3 gives 0.34 and 0.94 instead, under every convention checked (physics-reference
section 0, item 4). gearwatch implements the equation as printed and reports the paper's values
beside its own as a known discrepancy; no input is tuned to reach them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.contact import contact_kinematics, ehl_modulus, transmitted_forces
from twin.errors import SpecError
from twin.geometry import MeshGeometry
from twin.spec import GearPair, Lubricant, OperatingPoint

FilmFormula = Literal["dh1966", "dh1977"]
Regime = Literal["boundary", "mixed", "full"]

#: Regime thresholds on lambda (Stribeck curve, paper section 2.2): boundary < 1 <= mixed <= 3 < full.
MIXED_LAMBDA, FULL_LAMBDA = 1.0, 3.0

#: The paper's own values of lambda (Fig. 4), by stage speed class; a known discrepancy.
PAPER_LAMBDA = {"low-speed stage (GB2 stage 1)": 1.48, "high-speed stage (GB2 stage 2)": 5.0}


def minimum_film_thickness(
    rolling_speed_m_s: ArrayLike,
    radius_m: ArrayLike,
    load_per_length_n_m: ArrayLike,
    viscosity_pa_s: float,
    pressure_viscosity_pa_inv: float,
    ehl_modulus_pa: float,
    formula: FilmFormula = "dh1966",
) -> NDArray[np.float64]:
    """Dowson-Higginson minimum film thickness h_min, m.

    ``dh1966``: paper Eq. 3 as printed, h = 1.6 a^0.6 (eta0 u)^0.7 E'^0.03 R^0.43 / w^0.13.
    ``dh1977``: H = 2.65 U^0.70 G^0.54 W^-0.13, i.e. E'^-0.03 (physics-reference 2.4).
    """
    u = np.asarray(rolling_speed_m_s, dtype=float)
    r = np.asarray(radius_m, dtype=float)
    w = np.asarray(load_per_length_n_m, dtype=float)
    if formula == "dh1966":
        coeff, a_exp, e_exp = 1.6, 0.6, 0.03
    elif formula == "dh1977":
        coeff, a_exp, e_exp = 2.65, 0.54, -0.03
    else:
        raise SpecError("film_formula", formula, "must be 'dh1966' or 'dh1977'")
    with np.errstate(divide="ignore", invalid="ignore"):
        h = coeff * pressure_viscosity_pa_inv**a_exp * (viscosity_pa_s * u) ** 0.7 * ehl_modulus_pa**e_exp * r**0.43 / w**0.13
    return np.where(w > 0, h, np.inf)


def regime(lambda_value: float) -> Regime:
    """``boundary`` below 1, ``mixed`` from 1 to 3, ``full`` above 3."""
    if lambda_value < MIXED_LAMBDA:
        return "boundary"
    if lambda_value <= FULL_LAMBDA:
        return "mixed"
    return "full"


@dataclass(frozen=True, slots=True)
class LubricationResult:
    """Film-thickness ratio along the feasible path and at the pitch point.

    Convention (that of physics-reference 2.4's table): mean rolling speed, transverse equivalent
    radius R_t, load per unit length w = F_t / b with F_t at the operating pitch circle, composite
    roughness R_e of the pair. The same w is used along the path so that the curve passes through
    ``lambda_pitch`` at the pitch point.
    """

    s_m: NDArray[np.float64]
    film_thickness_m: NDArray[np.float64]
    lambda_: NDArray[np.float64]
    lambda_pitch: float
    film_thickness_pitch_m: float
    composite_roughness_m: float
    load_per_length_n_m: float
    formula: FilmFormula
    regime: Regime

    @property
    def lambda_min(self) -> float:
        return float(np.min(self.lambda_))

    @property
    def lambda_max(self) -> float:
        return float(np.max(self.lambda_))


def lubrication_along_path(
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    lubricant: Lubricant,
    *,
    points: int = 101,
    formula: FilmFormula = "dh1966",
) -> LubricationResult:
    """lambda = h_min / R_e along the path of contact (paper Eq. 3, Fig. 4)."""
    if points < 3:
        raise SpecError("points", points, "must be >= 3")
    # Node spacing keeps both ends inside the path: at a clipped end rho -> 0 and lambda -> 0.
    g = geom.path_length_m
    s = geom.path_start_m + g * (np.arange(points) + 0.5) / points
    if op.torque_nm <= 0 or op.speed_rad_s <= 0:
        raise SpecError("torque_nm/speed", (op.torque_nm, op.speed_rpm),
                        "the film thickness needs a loaded, turning contact: give torque and speed > 0")
    e_prime = ehl_modulus(pair.driver.material, pair.driven.material)
    f_t, _, _ = transmitted_forces(geom, op)
    w = f_t / geom.face_width_m
    re = pair.effective_composite_roughness_m
    if re <= 0:
        raise SpecError("composite_roughness_m", re, "must be > 0 to form the film-thickness ratio")

    def film(s_points: NDArray[np.float64]) -> NDArray[np.float64]:
        kin = contact_kinematics(geom, pair, op, s_points)
        return minimum_film_thickness(
            kin.rolling_speed_m_s,
            kin.equivalent_radius_m,
            np.full_like(s_points, w),
            lubricant.dynamic_viscosity_pa_s,
            lubricant.pressure_viscosity_pa_inv,
            e_prime,
            formula,
        )

    h = film(s)
    h_pitch = float(film(np.array([geom.pitch_point_m]))[0])
    lam_pitch = h_pitch / re
    return LubricationResult(s, h, h / re, lam_pitch, h_pitch, re, w, formula, regime(lam_pitch))
