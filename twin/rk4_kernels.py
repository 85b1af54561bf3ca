"""The compiled inner loops of the piecewise-linear equations of motion (:mod:`twin.dynamics`):
one mesh period of classical RK4 for several models at once (time marching, :mod:`twin.marching`),
and one RK4 step from every step state of a period with its Jacobian (Newton shooting,
:mod:`twin.shooting`).

A light-load, worn mesh spends most of a curve build here: its irregular responses march tens of
periods of a thousand steps, four field evaluations a step, and its Newton iterations step whole
periods with their 14 x 14 Jacobians. As numpy array operations a field evaluation is a score of
calls on small arrays, bound by the calls' overhead, and a period's Jacobians are (steps, 14, 14)
temporaries and batched products; compiled, each costs a few microseconds a step. The state matrix
is A = [[0, I], [K, C]] with K = -diag(k_b / m) + b_k g^T and C = -diag(c_b / m) + b_c g^T (the
bearings, and the mesh's rank-one coupling along the line of action), so A M is formed from those
rank-one terms without the dense product. Compiled once per installation (numba's cache beside this
file, or ``NUMBA_CACHE_DIR``) and imported only by the solvers that march or shoot.

The arithmetic is the array form's: the drive-side sums of the active set from the row's sorted gaps,
the back flanks' stiffness added where the backlash closed, the bearings' springs and dampers, the
mesh force's normal, friction and friction-moment terms. Only the order of the sums differs (round-
off, about 1e-16 a step). The field is written twice on purpose: marching evaluates it for all its
points in one loop with the force terms folded into (point, 7, 4) columns, Newton for one state with
the rank-one columns its Jacobian needs; one per-point step shared by both marched 4-10x slower (9
points, 20 periods: 0.25-0.28 s against 0.03-0.07 s). Each checks the other
(tests/twin/test_periodic.py: Newton's steps land on the marching's next states).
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


@numba.njit(cache=True, nogil=True)
def _linear(y, row, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, out, bk, bc):  # pragma: no cover - compiled
    """x' = A x + b at state ``y`` (14,) of phase ``row`` into ``out``; the rank-one columns of its
    A's lower half into ``bk`` (stiffness) and ``bc`` (damping)."""
    dn = 0.0
    dv = 0.0
    for j in range(7):
        dn += y[j] * g[j]
        dv += y[7 + j] * g[j]
    s = cum[row, np.searchsorted(gaps[row], dn)]  # (8,): sum k, k e, s k, s k e, s k rg, s k e rg, s k rp, s k e rp
    k_a = s[0]
    ke = s[1]
    if dn < -backlash:  # the backlash closed: every slice's unworn back flank, without friction
        k_a += kp[row]
        ke -= kp[row] * backlash
    for i in range(7):
        bk[i] = k_a * bn[i] + mu * (s[2] * bf[i] + s[4] * bmd[i] + s[6] * bmp[i])
        bc[i] = bk[i] * cpk[row]
        be = ke * bn[i] + mu * (s[3] * bf[i] + s[5] * bmd[i] + s[7] * bmp[i])
        out[i] = y[7 + i]
        out[7 + i] = (-kbm[i] * y[i] + bk[i] * dn) + (-cbm[i] * y[7 + i] + bc[i] * dv) + drive[i] - be


@numba.njit(cache=True, nogil=True)
def _times(bk, bc, kbm, cbm, g, m, out):  # pragma: no cover - compiled
    """A m for a 14 x 14 ``m``: the upper half m's lower half, the lower half K m_top + C m_bottom."""
    for c in range(14):
        gq = 0.0
        gv = 0.0
        for j in range(7):
            gq += g[j] * m[j, c]
            gv += g[j] * m[7 + j, c]
        for i in range(7):
            out[i, c] = m[7 + i, c]
            out[7 + i, c] = (-kbm[i] * m[i, c] + bk[i] * gq) + (-cbm[i] * m[7 + i, c] + bc[i] * gv)


@numba.njit(cache=True, nogil=True)
def period_steps(xs, h, samples, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu):  # pragma: no cover - compiled
    """One RK4 step from each step state ``xs`` (steps, 14) of a period, every stage with its own
    active set as in time marching (step n's stages at rows 2n, 2n + 1, 2n + 1, 2n + 2 modulo the
    rows): the next states (steps, 14) and the Jacobians (steps, 14, 14), exact wherever no slice
    switches within the step (the field is affine per active set)."""
    steps = xs.shape[0]
    nxt = np.empty((steps, 14))
    jac = np.empty((steps, 14, 14))
    k1 = np.empty(14)
    k2 = np.empty(14)
    k3 = np.empty(14)
    k4 = np.empty(14)
    y = np.empty(14)
    bk = np.empty((4, 7))
    bc = np.empty((4, 7))
    a1 = np.zeros((14, 14))
    d2 = np.empty((14, 14))
    d3 = np.empty((14, 14))
    d4 = np.empty((14, 14))
    m = np.empty((14, 14))
    eye = np.eye(14)
    for n in range(steps):
        x = xs[n]
        r = 2 * n
        _linear(x, r, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, k1, bk[0], bc[0])
        for j in range(14):
            y[j] = x[j] + 0.5 * h * k1[j]
        _linear(y, r + 1, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, k2, bk[1], bc[1])
        for j in range(14):
            y[j] = x[j] + 0.5 * h * k2[j]
        _linear(y, r + 1, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, k3, bk[2], bc[2])
        for j in range(14):
            y[j] = x[j] + h * k3[j]
        _linear(y, (r + 2) % samples, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, k4,
                bk[3], bc[3])
        for j in range(14):
            nxt[n, j] = x[j] + h / 6 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j])
        _times(bk[0], bc[0], kbm, cbm, g, eye, a1)  # the first stage's A itself
        for i in range(14):
            for c in range(14):
                m[i, c] = eye[i, c] + 0.5 * h * a1[i, c]
        _times(bk[1], bc[1], kbm, cbm, g, m, d2)
        for i in range(14):
            for c in range(14):
                m[i, c] = eye[i, c] + 0.5 * h * d2[i, c]
        _times(bk[2], bc[2], kbm, cbm, g, m, d3)
        for i in range(14):
            for c in range(14):
                m[i, c] = eye[i, c] + h * d3[i, c]
        _times(bk[3], bc[3], kbm, cbm, g, m, d4)
        for i in range(14):
            for c in range(14):
                jac[n, i, c] = eye[i, c] + h / 6 * (a1[i, c] + 2 * d2[i, c] + 2 * d3[i, c] + d4[i, c])
    return nxt, jac
