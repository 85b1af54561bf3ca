"""The compiled inner loop of time marching (:mod:`twin.marching`): one mesh period of classical RK4
of the piecewise-linear equations of motion for several models at once.

A light-load, worn mesh spends most of a curve build here: its irregular responses march tens of
periods of a thousand steps, four field evaluations a step, on a handful of states. As numpy array
operations each evaluation is a score of calls on (points, 14) arrays, bound by the calls' overhead;
compiled, the same arithmetic costs a few microseconds. Compiled once per installation (numba's
cache beside this file, or ``NUMBA_CACHE_DIR``) and imported only by the marching, which most
commands never reach.

The arithmetic is the marching's: the drive-side sums of the active set from the row's sorted gaps,
the back flanks' stiffness added where the backlash closed, the bearings' springs and dampers, the
mesh force's normal, friction and friction-moment terms. Only the order of the sums differs from
the array form (round-off, about 1e-16 a step).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _field(x, r, g, gaps, pairs, cpk, kp, bl, kbm, cbm, drive, forces, out):  # pragma: no cover - compiled
    m = x.shape[0]
    for p in range(m):
        dn = 0.0
        dv = 0.0
        for j in range(7):
            dn += x[p, j] * g[j]
            dv += x[p, 7 + j] * g[j]
        s = pairs[r, np.searchsorted(gaps[r], dn)]  # (4, 2): the active slices' sums at this approach
        w = dn + cpk[r, p] * dv
        c0 = s[0, 0] * w - s[0, 1]
        if dn < -bl[p]:  # the backlash closed: the back flanks, unworn and without friction, add to the normal term
            c0 = (s[0, 0] + kp[r]) * w - (s[0, 1] - kp[r] * bl[p])
        c1 = s[1, 0] * w - s[1, 1]
        c2 = s[2, 0] * w - s[2, 1]
        c3 = s[3, 0] * w - s[3, 1]
        for j in range(7):
            out[p, j] = x[p, 7 + j]
            out[p, 7 + j] = (drive[p, j] - kbm[p, j] * x[p, j] - cbm[p, j] * x[p, 7 + j]
                             + forces[p, j, 0] * c0 + forces[p, j, 1] * c1 + forces[p, j, 2] * c2
                             + forces[p, j, 3] * c3)


@numba.njit(cache=True, nogil=True)
def march_period(x, xs, h, samples, g, gaps, pairs, cpk, kp, bl, kbm, cbm, drive, forces):  # pragma: no cover - compiled
    """One mesh period from states ``x`` (m, 14): the states at the period's steps into ``xs``
    (m, steps, 14); returns the states after the period. Step ``i`` evaluates the field at phase
    rows 2i, 2i + 1 (the half step) and 2i + 2 (modulo the rows)."""
    m, steps = xs.shape[0], xs.shape[1]
    k1 = np.empty((m, 14))
    k2 = np.empty((m, 14))
    k3 = np.empty((m, 14))
    k4 = np.empty((m, 14))
    y = np.empty((m, 14))
    x = x.copy()
    for i in range(steps):
        xs[:, i] = x
        r = 2 * i
        _field(x, r, g, gaps, pairs, cpk, kp, bl, kbm, cbm, drive, forces, k1)
        for p in range(m):
            for j in range(14):
                y[p, j] = x[p, j] + 0.5 * h * k1[p, j]
        _field(y, r + 1, g, gaps, pairs, cpk, kp, bl, kbm, cbm, drive, forces, k2)
        for p in range(m):
            for j in range(14):
                y[p, j] = x[p, j] + 0.5 * h * k2[p, j]
        _field(y, r + 1, g, gaps, pairs, cpk, kp, bl, kbm, cbm, drive, forces, k3)
        for p in range(m):
            for j in range(14):
                y[p, j] = x[p, j] + h * k3[p, j]
        _field(y, (r + 2) % samples, g, gaps, pairs, cpk, kp, bl, kbm, cbm, drive, forces, k4)
        for p in range(m):
            for j in range(14):
                x[p, j] = x[p, j] + h / 6 * (k1[p, j] + 2 * k2[p, j] + 2 * k3[p, j] + k4[p, j])
    return x
