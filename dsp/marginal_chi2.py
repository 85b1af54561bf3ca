"""The chi^2 surface of a wear fit: a record's log harmonics against a twin curve over (torque,
depth), with the Gaussian uncertainties of the calibration and of the model marginalised in closed
form. One way for a single sensor (:func:`dsp.wear.estimate_wear`) and for several
(:func:`dsp.wear_joint.estimate_joint`)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def torque_depth_chi2(target: NDArray[np.float64], on_grid: NDArray[np.float64], var: NDArray[np.float64],
                      columns: list[NDArray[np.float64]], lo: NDArray[np.intp], hi: NDArray[np.intp],
                      w: NDArray[np.float64], lt: NDArray[np.float64], torque_nm: float | None,
                      torque_uncertainty_pct: float) -> tuple[NDArray[np.float64], bool]:
    """chi^2 of a record's log harmonics ``target`` (k) over (torque node M, depth G), and whether a
    given torque's prior entered it. ``on_grid`` (k, T, G) holds the curve's own torques; the
    residual at node m is (1 - w) r_lo + w r_hi of theirs, so its quadratic forms follow from theirs
    (no (M, k, G) array is built). The Gaussian ``columns`` (G, k) each (gains, model discrepancies)
    are marginalised by the Woodbury identity, chi^2 - b^T (I + U^T V^-1 U)^-1 b, in two steps:
    the columns the same at every depth (gains, torque errors, shared model error) once into a
    dense precision P = (V + U_c U_c^T)^-1, then those that vary with depth (the alternatives')
    against P at each depth (the same chi^2, without a (G, J, J) inverse of every column)."""
    resid = (target[:, None] - on_grid).transpose(2, 0, 1)  # (G, T, k)
    constant = [c for c in columns if np.all(c == c[:1])]
    varying = [c for c in columns if not np.all(c == c[:1])]
    precision = np.diag(1 / var)
    if constant:
        u_c = np.stack([c[0] for c in constant], axis=1)  # (k, Jc)
        u_over = u_c / var[:, None]
        precision = precision - u_over @ np.linalg.solve(np.eye(u_c.shape[1]) + u_c.T @ u_over, u_over.T)
    s_tt = resid @ precision @ resid.transpose(0, 2, 1)  # (G, T, T)
    chi2 = ((1 - w) ** 2 * s_tt[:, lo, lo] + 2 * w * (1 - w) * s_tt[:, lo, hi] + w**2 * s_tt[:, hi, hi]).T  # (M, G)
    if varying:
        u = np.stack(varying, axis=2)  # (G, k, J)
        u_over = precision[None] @ u
        b_t = resid @ u_over  # (G, T, J)
        b = b_t[:, lo] * (1 - w)[None, :, None] + b_t[:, hi] * w[None, :, None]  # (G, M, J)
        a_mat = np.eye(u.shape[2])[None] + u_over.transpose(0, 2, 1) @ u
        chi2 = chi2 - np.sum((b @ np.linalg.inv(a_mat)) * b, axis=2).T
    given = torque_nm is not None and lt.size > 1
    if given:
        chi2 = chi2 + ((lt - math.log(torque_nm)) / math.log1p(torque_uncertainty_pct / 100))[:, None] ** 2
    return chi2, given
