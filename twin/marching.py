"""Time marching of the 8-DOF model (:mod:`twin.dynamics`): fixed-step classical RK4 of the
piecewise-linear equations of motion, the step T_m / (samples / 2) with the excitation's phase
samples as the RK4 half steps. The reference solver: every other answer is checked against it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from twin.dynamics import DynamicsSpec, EquationsOfMotion, MeshExcitation, Sensor, SteadyResponse
from twin.errors import SpecError, TwinError
from twin.geometry import MeshGeometry
from twin.spec import GearPair, OperatingPoint


def _stepper(models: list[EquationsOfMotion]):
    """The RK4 step of time marching for ``models`` (one excitation and step, each its own spec and
    load) at once: states (m, 14) -> next states at step ``i`` of the period. The active-set sums
    come from the excitation's sorted gaps (:meth:`EquationsOfMotion.lookup`), one search per state."""
    first = models[0]
    gaps, cum = first.lookup()
    h, samples, kp, g = first.h, first.samples, first.k_path, first.sys.g
    if any(m.exc is not first.exc or m.h != h for m in models):
        raise SpecError("models", len(models), "must share one excitation and one step to march together")
    bl = np.array([m.backlash_m for m in models])
    kbm = np.stack([m.sys.k_bearing / m.sys.mass for m in models])
    cbm = np.stack([m.sys.c_bearing / m.sys.mass for m in models])
    drive = np.stack([m.sys.drive for m in models])
    forces = np.stack([np.stack([m.sys.b_normal, m.sys.mu * m.sys.b_friction, m.sys.mu * m.sys.b_moment_driver,
                                 m.sys.mu * m.sys.b_moment_driven], axis=1) for m in models])  # (m, 7, 4)
    cpk = np.stack([m.sys.damping_per_stiffness for m in models], axis=1)  # (rows, m)

    # the cumulative sums as (stiffness-like, gap-like) pairs of the four force terms: normal, friction,
    # friction moments on driver and driven; a term's force is pair[0] (delta_N + c/k delta_N') - pair[1]
    pairs = cum.reshape(*cum.shape[:2], 4, 2)

    def field(x: NDArray[np.float64], r: int) -> NDArray[np.float64]:
        q, v = x[:, :7], x[:, 7:]
        dn = q @ g
        s = pairs[r, np.searchsorted(gaps[r], dn)]  # (m, 4, 2)
        w = dn + cpk[r] * (v @ g)
        coeff = s[:, :, 0] * w[:, None] - s[:, :, 1]
        back = dn < -bl
        if back.any():  # the backlash closed: the back flanks, unworn and without friction, add to the normal term
            ka = s[:, 0, 0] + np.where(back, kp[r], 0.0)
            ke = s[:, 0, 1] - np.where(back, kp[r] * bl, 0.0)
            coeff[:, 0] = ka * w - ke
        acc = drive - kbm * q - cbm * v + np.matmul(forces, coeff[:, :, None])[:, :, 0]
        return np.concatenate((v, acc), axis=1)

    def step(x: NDArray[np.float64], i: int) -> NDArray[np.float64]:
        r = 2 * i
        k1 = field(x, r)
        k2 = field(x + 0.5 * h * k1, r + 1)
        k3 = field(x + 0.5 * h * k2, r + 1)
        k4 = field(x + h * k3, (r + 2) % samples)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return step


def march_periods(models: list[EquationsOfMotion], x: NDArray[np.float64]) -> Iterator[NDArray[np.float64]]:
    """Fixed-step RK4 of the models together from states ``x`` (m, 14), one mesh period per
    iteration: yields the states at the period's steps (m, steps, 14)."""
    step, n = _stepper(models), models[0].steps
    while True:
        xs = np.empty((x.shape[0], n, 14))
        for i in range(n):
            xs[:, i] = x
            x = step(x, i)
        yield xs


@dataclass(frozen=True, slots=True)
class TransientResponse:
    """States (steps, 14) of a fixed-length RK4 run: positions in :data:`COORDINATES` order, then
    velocities; ``time_s`` from the start."""

    time_s: NDArray[np.float64]
    states: NDArray[np.float64]


def transient(exc: MeshExcitation, spec: DynamicsSpec, geom: MeshGeometry, pair: GearPair, op: OperatingPoint,
              *, periods: int, initial: NDArray[np.float64] | None = None) -> TransientResponse:
    """``periods`` mesh periods of RK4 from ``initial`` (default: rest), e.g. to watch transients die out."""
    if isinstance(periods, bool) or not isinstance(periods, int) or not 1 <= periods <= 100_000:
        raise SpecError("periods", periods, "must be an integer in [1, 100000]")
    model = EquationsOfMotion(spec, geom, pair, op, exc, Sensor())
    march = march_periods([model], (np.zeros(14) if initial is None else np.asarray(initial, dtype=float))[None].copy())
    states = np.concatenate([next(march)[0] for _ in range(periods)])
    return TransientResponse(np.arange(states.shape[0]) * model.h, states)


def time_march(
    exc: MeshExcitation,
    spec: DynamicsSpec,
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    sensor: Sensor | None = None,
    *,
    initial: NDArray[np.float64] | None = None,
    tolerance: float = 1e-3,
    harmonics: int = 4,
    min_periods: int = 3,
    max_periods: int = 2000,
) -> SteadyResponse:
    """Reference solver: fixed-step RK4 (step T_m / (samples / 2)) from ``initial`` (default: rest)
    until the sensor's harmonic amplitudes 1..``harmonics`` change by less than ``tolerance``
    (relative) from one mesh period to the next; returns the last period (``periodic`` True: it
    settled to a period-1 response within the tolerance)."""
    model = EquationsOfMotion(spec, geom, pair, op, exc, sensor or Sensor())
    march = march_periods([model], (np.zeros(14) if initial is None else np.asarray(initial, dtype=float))[None].copy())
    previous = None
    for period in range(1, max_periods + 1):
        resp = model.response(next(march)[0], "time marching (RK4)", period)
        amps = resp.harmonics(count=harmonics)
        if previous is not None and period >= min_periods:
            if np.max(np.abs(amps - previous) / np.maximum(np.abs(amps), 1e-300)) < tolerance:
                return resp
        previous = amps
    raise TwinError(f"time marching did not settle within {max_periods} mesh periods (tolerance {tolerance})")
