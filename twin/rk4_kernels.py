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

One field (:func:`_field`) and one RK4 step (:func:`_rk4_step`) serve both loops: the drive-side
sums of the active set from the row's sorted gaps, the back flanks' stiffness added where the
backlash closed, the bearings' springs and dampers, the mesh force's normal, friction and
friction-moment terms. Against the array form only the order of the sums differs (round-off,
about 1e-16 a step).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _field(y, row, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, out, bk, bc):  # pragma: no cover - compiled
    """x' = A x + b at state ``y`` (14,) of phase ``row`` into ``out``; the rank-one columns of its
    A's lower half into ``bk`` (stiffness) and ``bc`` (damping). ``cpk``: c/k per phase row."""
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
def _rk4_step(x, r, h, samples, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu,
              nxt, k, y, bk, bc):  # pragma: no cover - compiled
    """One RK4 step of state ``x`` (14,) from phase row ``r`` (its stages at rows r, r + 1, r + 1 and
    r + 2 modulo the rows) into ``nxt``; the stages' fields in ``k`` (4, 14) and their A's rank-one
    columns in ``bk``, ``bc`` (4, 7)."""
    for stage in range(4):
        if stage == 0:
            for j in range(14):
                y[j] = x[j]
        else:
            f = 1.0 if stage == 3 else 0.5
            for j in range(14):
                y[j] = x[j] + f * h * k[stage - 1, j]
        row = r if stage == 0 else (r + 1 if stage < 3 else (r + 2) % samples)
        _field(y, row, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu, k[stage], bk[stage],
               bc[stage])
    for j in range(14):
        nxt[j] = x[j] + h / 6 * (k[0, j] + 2 * k[1, j] + 2 * k[2, j] + k[3, j])


@numba.njit(cache=True, nogil=True)
def march_period(x, xs, h, samples, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu):  # pragma: no cover - compiled
    """One mesh period of the models' states ``x`` (m, 14), each model's parameters a row of
    ``backlash`` (m,), ``cpk`` (m, rows), ``kbm``, ``cbm``, ``drive``, ``bn``, ``bf``, ``bmd``,
    ``bmp`` (m, 7) and ``mu`` (m,): the states at the period's steps into ``xs`` (m, steps, 14);
    returns the states after the period."""
    m, steps = xs.shape[0], xs.shape[1]
    k = np.empty((4, 14))
    y = np.empty(14)
    bk = np.empty((4, 7))
    bc = np.empty((4, 7))
    state = x.copy()
    for p in range(m):
        for i in range(steps):
            xs[p, i] = state[p]
            _rk4_step(xs[p, i], 2 * i, h, samples, g, gaps, cum, kp, backlash[p], cpk[p], kbm[p], cbm[p], drive[p],
                      bn[p], bf[p], bmd[p], bmp[p], mu[p], state[p], k, y, bk, bc)
    return state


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
    """One RK4 step from each step state ``xs`` (steps, 14) of a period, step n's from phase row 2n
    (:func:`_rk4_step`, as time marching steps): the next states (steps, 14) and the Jacobians
    (steps, 14, 14), exact wherever no slice switches within the step (the field is affine per
    active set): J = I + h/6 (A1 + 2 D2 + 2 D3 + D4), D2 = A2 (I + h/2 A1), D3 = A3 (I + h/2 D2),
    D4 = A4 (I + h D3)."""
    steps = xs.shape[0]
    nxt = np.empty((steps, 14))
    jac = np.empty((steps, 14, 14))
    k = np.empty((4, 14))
    y = np.empty(14)
    bk = np.empty((4, 7))
    bc = np.empty((4, 7))
    a1 = np.empty((14, 14))
    d = np.empty((3, 14, 14))
    m = np.empty((14, 14))
    eye = np.eye(14)
    for n in range(steps):
        _rk4_step(xs[n], 2 * n, h, samples, g, gaps, cum, kp, backlash, cpk, kbm, cbm, drive, bn, bf, bmd, bmp, mu,
                  nxt[n], k, y, bk, bc)
        _times(bk[0], bc[0], kbm, cbm, g, eye, a1)  # the first stage's A itself
        previous = a1
        for stage in range(1, 4):
            f = 1.0 if stage == 3 else 0.5
            for i in range(14):
                for c in range(14):
                    m[i, c] = eye[i, c] + f * h * previous[i, c]
            _times(bk[stage], bc[stage], kbm, cbm, g, m, d[stage - 1])
            previous = d[stage - 1]
        for i in range(14):
            for c in range(14):
                jac[n, i, c] = eye[i, c] + h / 6 * (a1[i, c] + 2 * d[0, i, c] + 2 * d[1, i, c] + d[2, i, c])
    return nxt, jac
