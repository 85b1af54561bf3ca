"""Load sharing among the contacts of a mesh (physics-reference 4.7).

With rigid gear bodies every contact in the mesh sees the same approach delta along the transverse
LOA; contact k carries F_k = k_k max(0, delta - e_k), where e_k is its local gap (worn depth of both
flanks). The total must equal the transmitted force F. The force balance is piecewise linear and
increasing in delta, so it is solved exactly: for the active set A (the contacts with e_k < delta)
delta = (F + sum_A k_k e_k) / sum_A k_k. Newton's method on the convex, piecewise-linear balance,
started with every contact active (an approach at or above the solution), only ever drops contacts
and stops at the exact active set in a few steps, without sorting the gaps.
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
    on = k > 0
    if np.any((~on.any(axis=-1)) & (f > 0)):
        raise TwinError("load sharing: a mesh position has no contact to carry the load (all stiffness zero)")
    n = k.shape[-1]
    k_on = np.where(on, k, 0.0).reshape(-1, n)
    ke = k_on * np.where(on, e, 0.0).reshape(-1, n)
    gaps, force_rows = e.reshape(-1, n), np.ascontiguousarray(f).reshape(-1)
    delta = np.empty(force_rows.shape)
    rows = np.arange(force_rows.size)  # the cases whose active set may still change
    active = on.reshape(-1, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        while rows.size:
            # the tangent of the balance at delta, solved: its root lies between the solution and delta
            d = (force_rows[rows] + (ke[rows] * active).sum(axis=1)) / (k_on[rows] * active).sum(axis=1)
            delta[rows] = d
            # only drops: from above the solution a contact never re-enters (rounding cannot cycle)
            kept = active & (gaps[rows] < d[:, None])
            moved = (kept != active).any(axis=1)
            rows, active = rows[moved], kept[moved]
    delta = delta.reshape(f.shape)
    # with f = 0 delta is the smallest gap (no load anywhere)
    smallest = np.where(on, e, np.inf).min(axis=-1, initial=np.inf)
    return np.where(f > 0, delta, np.where(np.isfinite(smallest), smallest, 0.0))


def contact_forces(stiffness: ArrayLike, gap: ArrayLike, force: ArrayLike) -> NDArray[np.float64]:
    """Per-contact forces F_k = k_k max(0, delta - e_k), N, with delta from :func:`solve_approach`."""
    k = np.asarray(stiffness, dtype=float)
    e = np.asarray(gap, dtype=float)
    delta = solve_approach(k, e, force)
    return k * np.clip(delta[..., None] - e, 0.0, None)
