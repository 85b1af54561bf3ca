"""The steady (mesh-periodic) response of the 8-DOF model (:mod:`twin.dynamics`) by shooting on
the RK4 one-period map: the linear periodic solution with every slice in contact, damped Newton on
the nonlinear map where slices open or the backlash closes, and time marching
(:mod:`twin.marching`) with Newton restarts where the response is not a stable period-1 orbit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from twin.dynamics import DynamicsSpec, EquationsOfMotion, MeshExcitation, Sensor, SteadyResponse, state_matrices
from twin.errors import SpecError, TwinError
from twin.geometry import MeshGeometry
from twin.marching import march_periods, time_march
from twin.spec import GearPair, OperatingPoint

SolverMethod = Literal["periodic", "time-marching"]


@dataclass(frozen=True, slots=True)
class _LinearPeriod:
    """The periodic orbits of the linear system with every slice of the path in contact on the drive
    side (mesh-periodic coefficients) for one excitation, spec and speed, at any load.

    The system matrix A(t) does not depend on the transmitted force F_bt; the forcing is the worn
    gap's term plus F_bt / m_e on the transmission error. The RK4 step maps x_{n+1} = P_n x_n + q_n
    are affine, so the orbit (the fixed point of their product, (I - Phi) x_0 = c) and the RK4 stage
    states are the gap's orbit plus F_bt times the unit force's: one monodromy serves every torque.
    ``stage_dn`` holds the normal approaches at the four RK4 stages of every step (4, steps, 2: gap,
    unit force) and ``stage_gap`` the widest gap on each stage's phase row (4, steps)."""

    orbits: NDArray[np.float64]  # (steps, 14, 2)
    stage_dn: NDArray[np.float64]
    stage_gap: NDArray[np.float64]
    floquet: float

    @classmethod
    def of(cls, model: EquationsOfMotion) -> _LinearPeriod:
        rows = np.arange(model.samples + 1) % model.samples
        a, b = state_matrices(model.sys, model.exc.full_contact_sums[:, rows], rows)
        b_unit = np.zeros_like(b)
        b_unit[:, 13] = 1.0 / model.sys.mass[6]
        forcing = np.stack([b - model.force_bt_n * b_unit, b_unit], axis=-1)  # (rows, 14, 2)
        h = model.h
        p, q = _rk4_maps(a, forcing, h)
        blocks = _Blocks.of(p, q)
        phi, acc = blocks.compose()
        try:
            x0 = np.linalg.solve(np.eye(14) - phi, acc)
        except np.linalg.LinAlgError:
            raise TwinError("periodic solver: the one-period map is singular (an undamped resonance?)") from None
        xs = blocks.orbit(x0)
        a0, ah = a[0:-1:2], a[1::2]
        b0, bh = forcing[0:-1:2], forcing[1::2]
        # the approaches need the stages' displacements only: the upper half of k = A x + b is the
        # velocity half of x (A = [[0, I], [K, C]], b = [0, f]), so of k1 and k2 only the lower half is
        # a product, and k3 is not needed past its velocity half
        pos, vel = xs[:, :7], xs[:, 7:]
        acc1 = a0[:, 7:] @ xs + b0[:, 7:]
        vel2 = vel + 0.5 * h * acc1
        acc2 = ah[:, 7:] @ np.concatenate([pos + 0.5 * h * vel, vel2], axis=1) + bh[:, 7:]
        stages = np.stack([pos, pos + 0.5 * h * vel, pos + 0.5 * h * vel2, pos + h * (vel + 0.5 * h * acc2)])
        dn = np.einsum("j,snjm->snm", model.sys.g, stages)  # (4, steps, 2)
        widest = model.exc.widest_gap_n
        stage_rows = np.stack([rows[0:-1:2], rows[1::2], rows[1::2], rows[2::2]])
        return cls(xs, dn, widest[stage_rows], float(np.max(np.abs(np.linalg.eigvals(phi)))))

    def orbit(self, force_bt_n: float) -> NDArray[np.float64]:
        """The step states (steps, 14) of the linear orbit at transmitted force ``force_bt_n``."""
        return self.orbits[..., 0] + force_bt_n * self.orbits[..., 1]

    def exact(self, force_bt_n: float) -> bool:
        """Whether every RK4 stage of that orbit keeps every slice in contact on the drive side: the
        nonlinear one-period map then is the linear one there, and the orbit is its fixed point."""
        dn = self.stage_dn[..., 0] + force_bt_n * self.stage_dn[..., 1]
        return bool(np.all(dn > self.stage_gap))


def _rk4_maps(a: NDArray[np.float64], b: NDArray[np.float64], h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Affine one-step maps x_{n+1} = P_n x_n + q_n of classical RK4 for x' = A(t) x + b(t).

    ``a``/``b`` hold the 2N+1 stage samples (t_n, t_n + h/2, t_{n+1}) of N steps, even rows at steps;
    ``b`` (rows, 14, m) holds m forcings at once; q has shape (N, 14, m). A is a first-order form
    [[0, I], [K, C]] (:func:`twin.dynamics.state_matrices`): the upper half of A M is M's lower
    half, so only the lower half is a product. P = I + h/6 (k1 + 2 k2 + 2 k3 + k4) with k1 = A_0,
    k2 = A_h (I + h/2 k1), k3 = A_h (I + h/2 k2), k4 = A_1 (I + h k3).
    """
    a0, ah, a1 = a[0:-1:2], a[1::2], a[2::2]
    b0, bh, b1 = b[0:-1:2], b[1::2], b[2::2]
    half = a.shape[-1] // 2

    def times(ak: NDArray[np.float64], m: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.empty(m.shape)
        out[:, :half] = m[:, half:]
        np.matmul(ak[:, half:], m, out=out[:, half:])
        return out

    def plus_eye(m: NDArray[np.float64]) -> NDArray[np.float64]:
        m.reshape(m.shape[0], -1)[:, ::m.shape[-1] + 1] += 1.0  # the diagonal: I + m without a full sum
        return m

    c1 = b0
    c2 = times(ah, 0.5 * h * c1) + bh
    c3 = times(ah, 0.5 * h * c2) + bh
    c4 = times(a1, h * c3) + b1
    k2 = times(ah, plus_eye(0.5 * h * a0))
    k3 = times(ah, plus_eye(0.5 * h * k2))
    k4 = times(a1, plus_eye(h * k3))
    k2 *= 2.0
    k2 += a0
    k3 *= 2.0
    k2 += k3
    k2 += k4
    k2 *= h / 6
    return plus_eye(k2), h / 6 * (c1 + 2 * c2 + 2 * c3 + c4)


@dataclass(frozen=True, slots=True)
class _Blocks:
    """The step maps x_{n+1} = P_n x_n + q_n of a period composed in blocks of L consecutive steps
    (L about sqrt(N), the last block padded with identity steps): ``maps``/``shifts`` (blocks, L + 1,
    ...) take a block's first state to each of its states, x_{bL+k} = maps[b, k] x_{bL} + shifts[b, k].
    The products within the blocks are batched over the blocks (L batched products instead of N
    small ones), and only the block ends are chained: the same maps, rounded in another order."""

    maps: NDArray[np.float64]  # (blocks, L + 1, 14, 14)
    shifts: NDArray[np.float64]  # (blocks, L + 1, 14, m)
    steps: int

    @classmethod
    def of(cls, p: NDArray[np.float64], q: NDArray[np.float64]) -> _Blocks:
        """``p`` (N, 14, 14), ``q`` (N, 14, m)."""
        n, d = p.shape[0], p.shape[-1]
        length = max(1, math.isqrt(n))
        blocks = -(-n // length)
        pad = blocks * length - n
        if pad:
            p = np.concatenate([p, np.broadcast_to(np.eye(d), (pad, d, d))])
            q = np.concatenate([q, np.zeros((pad, *q.shape[1:]))])
        pb = p.reshape(blocks, length, d, d)
        qb = q.reshape(blocks, length, *q.shape[1:])
        maps = np.empty((blocks, length + 1, d, d))
        shifts = np.empty((blocks, length + 1, *q.shape[1:]))
        maps[:, 0], shifts[:, 0] = np.eye(d), 0.0
        for k in range(length):
            maps[:, k + 1] = pb[:, k] @ maps[:, k]
            shifts[:, k + 1] = pb[:, k] @ shifts[:, k] + qb[:, k]
        return cls(maps, shifts, n)

    def compose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The one-period map x_N = Phi x_0 + c."""
        phi, acc = self.maps[0, -1], self.shifts[0, -1]
        for pb, qb in zip(self.maps[1:, -1], self.shifts[1:, -1]):
            phi, acc = pb @ phi, pb @ acc + qb
        return phi, acc

    def orbit(self, x0: NDArray[np.float64]) -> NDArray[np.float64]:
        """States x_0..x_{N-1} (N, 14, m) from x_0 (14, m)."""
        starts = np.empty((self.maps.shape[0], *x0.shape))
        x = x0
        for b in range(starts.shape[0]):
            starts[b] = x
            x = self.maps[b, -1] @ x + self.shifts[b, -1]
        xs = self.maps[:, :-1] @ starts[:, None] + self.shifts[:, :-1]
        return xs.reshape(-1, *x0.shape)[:self.steps]


def _orbit(p: NDArray[np.float64], q: NDArray[np.float64], x0: NDArray[np.float64]) -> NDArray[np.float64]:
    """States x_0..x_{N-1} of x_{n+1} = P_n x_n + q_n from x_0 (14,)."""
    return _Blocks.of(p, q[..., None]).orbit(x0[:, None])[..., 0]


def _compose_tree(p: NDArray[np.float64], q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The one-period map (as :meth:`_Blocks.compose`) in a balanced tree: neighbouring maps composed
    pairwise, log2(N) batched products instead of N sequential ones (Newton's monodromy and
    propagated residual, where the rounding of the association does not matter: Newton converges
    to the same orbit)."""
    while p.shape[0] > 1:
        if p.shape[0] % 2:  # fold the last map into its predecessor
            last_p, last_q = p[-1] @ p[-2], p[-1] @ q[-2] + q[-1]
            p, q = np.concatenate([p[:-2], last_p[None]]), np.concatenate([q[:-2], last_q[None]])
            continue
        odd = p[1::2]
        q = np.einsum("nij,nj->ni", odd, q[0::2]) + q[1::2]
        p = odd @ p[0::2]
    return p[0], q[0]


@dataclass(frozen=True, slots=True)
class _Shooting:
    """Result of Newton's method on the periodic orbit: the step states, whether it converged,
    the iterations and the largest Floquet multiplier |mu| of the monodromy at the last iterate."""

    states: NDArray[np.float64]
    converged: bool
    iterations: int
    floquet: float


#: Newton gives up when its merit has not fallen 4x over this many iterations.
STALL_ITERATIONS = 3


def _newton(model: EquationsOfMotion, xs: NDArray[np.float64], max_iterations: int, tolerance: float) -> _Shooting:
    """Damped Newton on the periodic orbit of the RK4 map (shooting with every step a node).

    Unknowns: the step states x_0..x_{N-1}; residuals R_n = Phi_n(x_n) - x_{n+1} (x_N = x_0), Phi_n
    the RK4 step of time marching. The Newton correction solves dx_{n+1} = J_n dx_n + R_n around the
    period: with the monodromy M = J_{N-1} ... J_0 and s the propagated residual,
    (I - M) dx_0 = s, then dx_n forward. Steps are halved until the scaled residual
    falls (at most twice; the best of the three is taken); ``tolerance`` is on max |R_n| / (the
    largest |x| per state component).
    """
    scale = np.max(np.abs(xs), axis=0) + 1e-300
    nxt, jac = model.step_all(xs)
    res = nxt - np.roll(xs, -1, axis=0)
    merit = float(np.sum((res / scale) ** 2))
    history = [merit]
    eye = np.eye(14)
    for iteration in range(max_iterations + 1):
        mono, s = _compose_tree(jac, res)
        if np.max(np.abs(res) / scale) < tolerance:
            return _Shooting(xs, True, iteration, float(np.max(np.abs(np.linalg.eigvals(mono)))))
        if iteration == max_iterations:
            break
        try:
            dx0 = np.linalg.solve(eye - mono, s)
        except np.linalg.LinAlgError:
            break
        dx = _orbit(jac, res, dx0)
        best = None
        for lam in (1.0, 0.5, 0.25):
            trial = xs + lam * dx
            t_next, t_jac = model.step_all(trial)
            t_res = t_next - np.roll(trial, -1, axis=0)
            t_merit = float(np.sum((t_res / scale) ** 2))
            if best is None or t_merit < best[0]:
                best = (t_merit, trial, t_jac, t_res)
            if t_merit < merit:
                break
        merit, xs, jac, res = best
        history.append(merit)
        if len(history) > STALL_ITERATIONS and merit > 0.25 * history[-1 - STALL_ITERATIONS]:
            break  # no progress: the orbit (if any) is not near; marching is cheaper than more steps
    mono, _ = _compose_tree(jac, res)
    return _Shooting(xs, False, max_iterations, float(np.max(np.abs(np.linalg.eigvals(mono)))))


def steady_response(
    exc: MeshExcitation,
    spec: DynamicsSpec,
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    sensor: Sensor | None = None,
    *,
    max_iterations: int = 8,
    tolerance: float = 1e-9,
    periods: int = 1,
    settle_periods: int = 24,
    average_periods: int = 12,
    initial: NDArray[np.float64] | None = None,
) -> SteadyResponse:
    """Steady response by shooting with Newton on the RK4 one-period map, time marching when the
    response is not a stable period-1 orbit.

    1. The linear periodic solution (every slice in contact: each RK4 step is an affine map
       x -> P_n x + q_n, the fixed point of their product solved directly) is the initial guess.
    2. Damped Newton on the nonlinear one-period map (:func:`_newton`, at most ``max_iterations``):
       the piecewise-linear mesh force with contact loss and back-side contact across the
       backlash. Where no slice changes state, step 1 is already the answer (0 iterations).
    3. Converged with every Floquet multiplier inside the unit circle: the stable period-1 orbit,
       ``periodic`` True. Otherwise time marching from the initial guess, at most
       ``settle_periods`` mesh periods, Newton restarted from the marched period after
       :data:`NEWTON_RESTARTS` periods (marching brings it into the orbit's basin). A response
       that repeats after k <= 8 periods is averaged over its k periods (k = 1: period-1 after
       all), one that does not is averaged over the last ``average_periods``; ``periodic`` False
       unless k = 1.

    The step is T_m / (samples / 2), the excitation's phase samples being the RK4 half steps;
    ``periods`` > 1: the excitation spans that many mesh periods (the step is scaled to match) and a
    response that is not periodic in it is an error. ``initial``: the step states (steps, 14) of a
    nearby response (:attr:`SteadyResponse.states`, e.g. the previous wear state's): where the
    linear solution is not the answer, Newton starts from it, and marching too.
    """
    if isinstance(periods, bool) or not isinstance(periods, int) or periods < 1:
        raise SpecError("periods", periods, "must be an integer >= 1")
    for name, value in (("max_iterations", max_iterations), ("settle_periods", settle_periods),
                        ("average_periods", average_periods)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise SpecError(name, value, "must be an integer >= 1")
    model = EquationsOfMotion(spec, geom, pair, op, exc, sensor or Sensor(), periods)
    done, x0, why = _shoot(model, _LinearPeriod.of(model), initial, max_iterations, tolerance)
    if done is not None:
        return done
    if periods > 1:
        raise TwinError(f"periodic solver: no stable periodic response over {periods} mesh periods ({why})")
    return _settle([model], [x0], settle_periods, average_periods, [why], max_iterations, tolerance)[0]


def steady_responses(
    exc: MeshExcitation,
    geom: MeshGeometry,
    pair: GearPair,
    points: Sequence[tuple[DynamicsSpec, OperatingPoint]],
    sensor: Sensor | None = None,
    *,
    initial: Sequence[NDArray[np.float64] | None] | None = None,
    irregular: Sequence[bool] | None = None,
) -> list[SteadyResponse]:
    """:func:`steady_response` (default settings) of one excitation at each (spec, operating point) of
    ``points`` (``initial``: one guess or None per point). The points of one spec and speed share
    the linear periodic solution (:class:`_LinearPeriod`: the load only scales its forcing). A point
    whose own Newton fails continues from a neighbour (:func:`_continue`) before it marches; those
    that still need time marching march together, one RK4 loop for all of them.

    ``irregular``: per point, whether its response in the neighbouring, shallower wear state was
    not period-1. Such a point, unless the linear orbit is exact, marches straight from its start
    (its guess is an older state's orbit, and Newton from it or from a neighbour fails: see
    docs/model.md); the march and its Newton restarts give the answer they always gave."""
    guesses = list(initial) if initial is not None else [None] * len(points)
    if len(guesses) != len(points):
        raise SpecError("initial", len(guesses), f"must give one guess (or None) per point ({len(points)})")
    skip = list(irregular) if irregular is not None else [False] * len(points)
    if len(skip) != len(points):
        raise SpecError("irregular", len(skip), f"must give one flag per point ({len(points)})")
    tables: dict = {}
    models = [EquationsOfMotion(spec, geom, pair, op, exc, sensor or Sensor(), tables=tables) for spec, op in points]
    linear: dict[tuple[DynamicsSpec, float], _LinearPeriod] = {}
    out: list[SteadyResponse | None] = [None] * len(points)
    failed: list[tuple[int, NDArray[np.float64], str]] = []
    marching: list[tuple[int, NDArray[np.float64], str]] = []
    for i, ((spec, op), model, guess) in enumerate(zip(points, models, guesses)):
        key = (spec, op.speed_rad_s)
        if key not in linear:
            linear[key] = _LinearPeriod.of(model)
        out[i], x0, why = _shoot(model, linear[key], guess, 8, 1e-9, newton=not skip[i])
        if out[i] is not None:
            continue
        (marching if skip[i] else failed).append((i, x0, why))
    lins = [linear[(spec, op.speed_rad_s)] for spec, op in points]
    pending: dict[float, list[tuple[int, NDArray[np.float64], str]]] = {}
    for i, x0, why in sorted(_continue(points, models, lins, out, failed) + marching):
        pending.setdefault(models[i].h, []).append((i, x0, why))
    for group in pending.values():
        settled = _settle([models[i] for i, _, _ in group], [x0 for _, x0, _ in group], 24, 12,
                          [why for _, _, why in group], 8, 1e-9)
        for (i, _, _), r in zip(group, settled):
            out[i] = r
    return out  # type: ignore[return-value]


#: Distance of two points of different specs in :func:`_continue`, as a relative load difference.
OTHER_SPEC_DISTANCE = 0.25


def _continue(points: Sequence[tuple[DynamicsSpec, OperatingPoint]], models: list[EquationsOfMotion],
              lins: list[_LinearPeriod], out: list[SteadyResponse | None],
              failed: list[tuple[int, NDArray[np.float64], str]]) -> list[tuple[int, NDArray[np.float64], str]]:
    """Continuation among the points of one excitation: each point whose own Newton failed, nearest
    first, starts Newton (at most :data:`RESTART_ITERATIONS`) from the stable period-1 orbit of the
    nearest solved point of its step (a neighbouring torque node, or the same load under another
    spec), shifted by the difference of their linear orbits (the all-in-contact response's part of
    the change). A neighbouring load's orbit lies far closer than the linear solution where the
    worn contacts open for part of the period. Returns the points still unsolved, for marching
    from their own start (the marched answer does not depend on the neighbours)."""
    remaining, unsolved = list(failed), []

    def distance(i: int, j: int) -> float:
        fi, fj = models[i].force_bt_n, models[j].force_bt_n
        return abs(fi - fj) / max(abs(fi), abs(fj), 1e-300) + (0.0 if points[i][0] == points[j][0] else OTHER_SPEC_DISTANCE)

    while remaining:
        solved = [j for j, r in enumerate(out) if r is not None and r.periodic]
        pairs = [(distance(i, j), k, j) for k, (i, _, _) in enumerate(remaining) for j in solved
                 if models[j].h == models[i].h]
        if not pairs:
            break
        _, k, j = min(pairs)
        i, x0, why = remaining.pop(k)
        model, near = models[i], out[j]
        assert near is not None
        guess = near.states + (lins[i].orbit(model.force_bt_n) - lins[j].orbit(models[j].force_bt_n))
        shot = _newton(model, guess, RESTART_ITERATIONS, 1e-9)
        if shot.converged and shot.floquet < 1.0:
            out[i] = model.response(shot.states, f"periodic (Newton shooting from a neighbouring point's orbit, "
                                    f"{shot.iterations} iterations; {why})", 1, floquet=shot.floquet)
        else:  # tried once: it marches
            unsolved.append((i, x0, why))
    return sorted(unsolved + remaining)


def _shoot(model: EquationsOfMotion, lin: _LinearPeriod, initial: NDArray[np.float64] | None, max_iterations: int,
           tolerance: float, *, newton: bool = True) -> tuple[SteadyResponse | None, NDArray[np.float64], str]:
    """Steps 1-3 of :func:`steady_response` from the model's linear periodic solution ``lin``: the
    stable period-1 response, or None with the state time marching starts from and why
    (``newton`` False: no Newton, only the exact linear orbit is taken)."""
    start, origin = lin.orbit(model.force_bt_n), "the linear solution"
    if lin.exact(model.force_bt_n):  # no slice changes state: the linear orbit is the answer (0 iterations)
        shot = _Shooting(start, True, 0, lin.floquet)
    else:
        if initial is not None:
            guess = np.asarray(initial, dtype=float)
            if guess.shape != start.shape or not np.all(np.isfinite(guess)):
                raise SpecError("initial", guess.shape, f"must be finite step states of shape {start.shape}")
            start, origin = guess, "the nearby response"
        if not newton:
            return None, start[0], "no Newton: the shallower wear state's response was not period-1"
        shot = _newton(model, start, max_iterations, tolerance)
    if shot.converged and shot.floquet < 1.0:
        if shot.iterations == 0:
            return (model.response(shot.states, "periodic (linear shooting)", 1, floquet=shot.floquet,
                                   full_contact=lin.exact(model.force_bt_n)), start[0], "")
        return (model.response(shot.states, f"periodic (Newton shooting, {shot.iterations} iterations)", 1,
                               floquet=shot.floquet), start[0], "")
    why = (f"Newton from {origin}: Floquet multiplier {shot.floquet:.3g} > 1" if shot.converged
           else f"Newton from {origin} did not converge")
    return None, start[0], why


#: Mesh periods of time marching after which Newton is restarted from the marched period.
NEWTON_RESTARTS = (4, 12)
#: Newton iterations of a restart: near a period-1 orbit the piecewise-linear map converges in a few.
RESTART_ITERATIONS = 4


#: Two halves of the averaged window whose harmonics 1-4 agree within this factor (|ln(A / A')|)
#: end an irregular response's march: the average then moves less than the response's own
#: sensitivity to its start state (see docs/model.md).
SETTLED_LOG_RATIO = 0.1


def _settle(models: list[EquationsOfMotion], x0s: list[NDArray[np.float64]], settle_periods: int, average_periods: int,
            whys: list[str], max_iterations: int, tolerance: float) -> list[SteadyResponse]:
    """Time marching of each model from its ``x0`` for at most ``settle_periods`` mesh periods (see
    steady_response), the models marched together (one excitation and step): a model's answer is
    taken at the period it settles or its Newton restart converges; the others march on. Over the
    averaged window (the last ``average_periods``), a response whose halves' mesh harmonics agree
    within :data:`SETTLED_LOG_RATIO` (tested at an even count of at least 4 periods) is averaged
    over the window so far."""
    march = march_periods(models, np.stack(x0s))
    history: list[list[NDArray[np.float64]]] = [[] for _ in models]
    window: list[list[SteadyResponse]] = [[] for _ in models]
    first = max(settle_periods - average_periods + 1, 1)
    out: list[SteadyResponse | None] = [None] * len(models)
    for period in range(1, settle_periods + 1):
        batch = next(march)
        for j, (model, why) in enumerate(zip(models, whys)):
            if out[j] is not None:
                continue
            xs = batch[j]
            hist = history[j]
            hist.append(xs)
            scale = np.max(np.abs(xs), axis=0) + 1e-300
            for k in range(1, min(8, period - 1) + 1):
                if np.max(np.abs(hist[-1][0] - hist[-1 - k][0]) / scale) < 1e-7:
                    cycle = hist[-1 - k:-1]
                    out[j] = (model.response(cycle[0], f"time marching (period-1 after {period} periods; {why})", period)
                              if k == 1 else
                              _average(model, cycle, f"time marching (period-{k} after {period} periods; {why})"))
                    break
            if out[j] is None and period in NEWTON_RESTARTS:
                shot = _newton(model, xs, min(max_iterations, RESTART_ITERATIONS), tolerance)
                if shot.converged and shot.floquet < 1.0:
                    out[j] = model.response(shot.states, f"periodic (Newton shooting after {period} marched periods; "
                                            f"{why})", period, floquet=shot.floquet)
            if out[j] is None and period >= first:
                parts = window[j]
                parts.append(model.response(xs, "", 1, periodic=False))
                if period < settle_periods and len(parts) >= 4 and len(parts) % 2 == 0 and _halves_agree(parts):
                    out[j] = _mean_response(parts, f"time marching (not periodic within {period} periods, averaged "
                                            f"over the last {len(parts)}, whose halves agree; {why})")
        if all(r is not None for r in out):
            break
    for j, (model, why) in enumerate(zip(models, whys)):
        if out[j] is None:
            count = min(average_periods, len(history[j]))
            solver = (f"time marching (not periodic within {settle_periods} periods, averaged over the last {count}; "
                      f"{why})")
            out[j] = (_mean_response(window[j], solver) if len(window[j]) == count
                      else _average(model, history[j][-count:], solver))
    return out  # type: ignore[return-value]


def _halves_agree(parts: list[SteadyResponse]) -> bool:
    """Whether the synchronous averages of the two halves of ``parts`` have mesh harmonics 1-4
    within :data:`SETTLED_LOG_RATIO` of each other."""
    half = len(parts) // 2
    amps = [_mean_response(p, "").harmonics(count=4) for p in (parts[:half], parts[half:])]
    tiny = 1e-12 * max(float(np.max(amps[0])), float(np.max(amps[1])), 1e-300)
    return bool(np.all(np.abs(np.log(np.maximum(amps[0], tiny) / np.maximum(amps[1], tiny))) <= SETTLED_LOG_RATIO))


def _average(model: EquationsOfMotion, cycle: list[NDArray[np.float64]], solver: str) -> SteadyResponse:
    """The mesh-synchronous average of the responses of consecutive periods, ``periodic`` False."""
    return _mean_response([model.response(xs, solver, len(cycle), periodic=False) for xs in cycle], solver)


def _mean_response(parts: list[SteadyResponse], solver: str) -> SteadyResponse:
    """The mesh-synchronous average of the one-period responses ``parts``, ``periodic`` False."""
    mean = lambda name: np.mean([getattr(p, name) for p in parts], axis=0)  # noqa: E731
    return replace(parts[0], displacement_m=mean("displacement_m"), velocity_m_s=mean("velocity_m_s"),
                   acceleration_m_s2=mean("acceleration_m_s2"), mesh_force_n=mean("mesh_force_n"),
                   sensor_m_s2=mean("sensor_m_s2"), contact_loss=any(p.contact_loss for p in parts),
                   back_contact=any(p.back_contact for p in parts), solver=solver, periods=len(parts), periodic=False)


def solve_response(exc: MeshExcitation, spec: DynamicsSpec, geom: MeshGeometry, pair: GearPair,
                   op: OperatingPoint, sensor: Sensor | None = None, *,
                   method: SolverMethod = "periodic") -> SteadyResponse:
    """The steady response by either solver: ``periodic`` (:func:`steady_response`, what the service
    uses) or ``time-marching`` (:func:`time_march` from rest, the reference)."""
    if method == "periodic":
        return steady_response(exc, spec, geom, pair, op, sensor)
    if method == "time-marching":
        return time_march(exc, spec, geom, pair, op, sensor)
    raise SpecError("method", method, "must be 'periodic' or 'time-marching'")
