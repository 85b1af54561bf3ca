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


def _period_arrays(models: list[EquationsOfMotion]) -> tuple:
    """The arrays of time marching for ``models`` (one excitation and step, each its own spec and
    load): the phase rows' sorted gaps and active-set sums (:meth:`EquationsOfMotion.lookup`, one
    search per state), and per model its backlash, bearings, drive and force terms."""
    first = models[0]
    gaps, cum = first.lookup()
    if any(m.exc is not first.exc or m.h != first.h for m in models):
        raise SpecError("models", len(models), "must share one excitation and one step to march together")
    bl = np.array([m.backlash_m for m in models])
    kbm = np.stack([m.sys.k_bearing / m.sys.mass for m in models])
    cbm = np.stack([m.sys.c_bearing / m.sys.mass for m in models])
    drive = np.stack([m.sys.drive for m in models])
    forces = np.stack([np.stack([m.sys.b_normal, m.sys.mu * m.sys.b_friction, m.sys.mu * m.sys.b_moment_driver,
                                 m.sys.mu * m.sys.b_moment_driven], axis=1) for m in models])  # (m, 7, 4)
    cpk = np.ascontiguousarray(np.stack([m.sys.damping_per_stiffness for m in models], axis=1))  # (rows, m)
    # the cumulative sums as (stiffness-like, gap-like) pairs of the four force terms: normal, friction,
    # friction moments on driver and driven; a term's force is pair[0] (delta_N + c/k delta_N') - pair[1]
    pairs = np.ascontiguousarray(cum.reshape(*cum.shape[:2], 4, 2))
    kp = np.ascontiguousarray(first.k_path, dtype=float)
    return (float(first.h), int(first.samples), np.ascontiguousarray(first.sys.g, dtype=float),
            np.ascontiguousarray(gaps), pairs, cpk, kp, bl, kbm, cbm, drive, np.ascontiguousarray(forces))


def march_periods(models: list[EquationsOfMotion], x: NDArray[np.float64]) -> Iterator[NDArray[np.float64]]:
    """Fixed-step RK4 of the models together from states ``x`` (m, 14), one mesh period per
    iteration: yields the states at the period's steps (m, steps, 14)."""
    from twin.rk4_kernels import march_period  # numba's import, only where the mesh is marched

    arrays, n = _period_arrays(models), models[0].steps
    x = np.ascontiguousarray(x, dtype=float)
    while True:
        xs = np.empty((x.shape[0], n, 14))
        x = march_period(x, xs, *arrays)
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
