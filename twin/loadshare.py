"""Load sharing among the contacts of a mesh (physics-reference 4.7).

With rigid gear bodies every contact in the mesh sees the same approach delta along the transverse
LOA; contact k carries F_k = k_k max(0, delta - e_k), where e_k is its local gap (worn depth of both
flanks). The total must equal the transmitted force F. The force balance is piecewise linear and
increasing in delta, so it is solved exactly: sort the gaps, and for m active contacts
delta_m = (F + sum_{i<=m} k_i e_i) / sum_{i<=m} k_i, valid where e_(m) <= delta_m <= e_(m+1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from twin.errors import TwinError


def solve_approach(stiffness: ArrayLike, gap: ArrayLike, force: ArrayLike) -> NDArray[np.float64]:
    """Approach delta (m) with sum_k k_k max(0, delta - e_k) = F, over the last axis.

    ``stiffness`` (N/m) and ``gap`` (m) broadcast to (..., n); ``force`` (N) to (...). Contacts with
    zero stiffness take no load. Raises :class:`TwinError` where some case has no stiffness at all
    but a positive force.
    """
    k = np.asarray(stiffness, dtype=float)
    e = np.asarray(gap, dtype=float)
    k, e = np.broadcast_arrays(k, e)
    f = np.broadcast_to(np.asarray(force, dtype=float), k.shape[:-1])
    e_eff = np.where(k > 0, e, np.inf)
    order = np.argsort(e_eff, axis=-1)
    e_sorted = np.take_along_axis(e_eff, order, axis=-1)
    k_sorted = np.take_along_axis(k, order, axis=-1)
    finite = np.isfinite(e_sorted)
    ke = np.where(finite, k_sorted * np.where(finite, e_sorted, 0.0), 0.0)
    k_cum = np.cumsum(k_sorted, axis=-1)
    ke_cum = np.cumsum(ke, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        delta_m = (f[..., None] + ke_cum) / k_cum
    nxt = np.concatenate([e_sorted[..., 1:], np.full(e_sorted.shape[:-1] + (1,), np.inf)], axis=-1)
    valid = finite & (delta_m >= e_sorted) & (delta_m <= nxt)
    if np.any((~valid.any(axis=-1)) & (f > 0)):
        raise TwinError("load sharing: a mesh position has no contact to carry the load (all stiffness zero)")
    # The first valid m is the solution; with f = 0 delta is the smallest gap (no load anywhere).
    first = np.argmax(valid, axis=-1)
    delta = np.take_along_axis(delta_m, first[..., None], axis=-1)[..., 0]
    return np.where(f > 0, delta, np.where(np.isfinite(e_sorted[..., 0]), e_sorted[..., 0], 0.0))


def contact_forces(stiffness: ArrayLike, gap: ArrayLike, force: ArrayLike) -> NDArray[np.float64]:
    """Per-contact forces F_k = k_k max(0, delta - e_k), N, with delta from :func:`solve_approach`."""
    k = np.asarray(stiffness, dtype=float)
    e = np.asarray(gap, dtype=float)
    delta = solve_approach(k, e, force)
    return k * np.clip(delta[..., None] - e, 0.0, None)
