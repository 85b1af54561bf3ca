"""Gears with real imperfections: per-tooth wear scatter, tooth position (pitch) error, run-out of
each gear, and damaged teeth (docs/model.md, "Gears with imperfections").

Identical teeth make the steady response periodic in one mesh period. Per-tooth variation makes
it periodic in the revolution of the imperfect gear (``z`` mesh periods) or, with both gears
imperfect, in the hunting period of the pair (``z1 z2 / gcd`` mesh periods: 767 for 59/13). The
response over that span is built from the healthy periodic response by superposition, which is
exact to first order in the perturbations because in contact the equations of motion are linear
with mesh-periodic coefficients (:func:`twin.shooting.steady_response`):

* a **damaged tooth** (``stiffness_loss_pct`` of its stiffness over its whole mesh cycle, i.e. its
  engagement of about three mesh periods for the paper's helical pair): the mesh stiffness loses
  that fraction of the pair's load share w(t) (single-pair stiffness over the sum of the pairs in
  contact). The periodic response of the engagement plus ``KERNEL_PERIODS`` mesh periods in which
  the first pair is damaged, minus the healthy one, is the response to one damaged engagement
  (computed at the tooth's own loss, so a single damaged tooth is not linearised); it is placed at
  every cycle the tooth engages in;
* **tooth position error and run-out**: a transmission error per engagement (the sum of the two
  meshing teeth's position errors and of each gear's eccentricity projected on the line of action),
  which in contact acts as a gap e w(t) on every slice; applied through the response to a 1 um gap
  (linear while no contact is lost);
* **wear scatter**: each tooth's wear depth times (1 + eps); quasi-statically, the response moves
  along its slope with depth by the share-weighted eps of the pairs in contact.

Cycle ``m`` (mesh periods from the tacho's zero, which is the start of the hunting period) meshes
driver tooth ``m mod z1`` with driven tooth ``m mod z2``. The draws come from an explicit seed: the
gears belong to the machine, so a baseline and a later record share them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from twin.dynamics import DynamicsSpec, MeshExcitation, Sensor
from twin.errors import SpecError
from twin.geometry import MeshGeometry
from twin.shooting import steady_response
from twin.spec import GearPair, OperatingPoint
from twin.stiffness import MeshStiffness

Member = Literal["driver", "driven"]
MEMBERS: tuple[Member, ...] = ("driver", "driven")
#: Mesh periods of the one-cycle response: long enough for it to ring down (mesh damping 0.07).
KERNEL_PERIODS = 6
#: Gap of the transmission-error response, m (along the normal): small against the approach.
UNIT_GAP_M = 1e-6
#: Relative depth step of the wear-scatter slope.
WEAR_STEP = 0.1


@dataclass(frozen=True, slots=True)
class ToothDamage:
    """One damaged tooth: ``tooth`` counted from 0 on ``member``; its mesh stiffness reduced by
    ``stiffness_loss_pct`` over its whole mesh cycle."""

    member: Member
    tooth: int
    stiffness_loss_pct: float

    def __post_init__(self) -> None:
        if self.member not in MEMBERS:
            raise SpecError("tooth_damage_member", self.member, f"must be one of {MEMBERS}")
        if isinstance(self.tooth, bool) or not isinstance(self.tooth, int) or self.tooth < 0:
            raise SpecError("tooth", self.tooth, "must be an integer >= 0")
        if not (math.isfinite(self.stiffness_loss_pct) and 0 < self.stiffness_loss_pct < 100):
            raise SpecError("stiffness_loss_pct", self.stiffness_loss_pct, "must be between 0 and 100 %")


@dataclass(frozen=True, slots=True)
class GearImperfections:
    """What makes the teeth differ. ``wear_scatter_pct``: RMS of each tooth's wear depth about the
    mean, %; ``pitch_error_um``: RMS tooth position error of each gear (independent per tooth);
    ``runout_um``: eccentricity of each gear (random phase); ``damage``: damaged teeth; ``seed``:
    the draw of the machine's gears."""

    wear_scatter_pct: float = 0.0
    pitch_error_um: float = 0.0
    runout_um: float = 0.0
    damage: tuple[ToothDamage, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        for name, hi in (("wear_scatter_pct", 50.0), ("pitch_error_um", 100.0), ("runout_um", 500.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= hi):
                raise SpecError(name, v, f"must be between 0 and {hi:g}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise SpecError("seed", self.seed, "must be an integer >= 0")

    @property
    def ideal(self) -> bool:
        return not (self.wear_scatter_pct or self.pitch_error_um or self.runout_um or self.damage)

    def members(self) -> set[Member]:
        """The gears whose teeth differ (so the response repeats with their revolution)."""
        if self.wear_scatter_pct or self.pitch_error_um or self.runout_um:
            return {"driver", "driven"}
        return {d.member for d in self.damage}


def response_periods(imp: GearImperfections, z_driver: int, z_driven: int) -> int:
    """Mesh periods after which the response repeats: 1 (identical teeth), one gear's revolution,
    or the hunting period."""
    members = imp.members()
    if not members:
        return 1
    if members == {"driver"}:
        return z_driver
    if members == {"driven"}:
        return z_driven
    return z_driver * z_driven // math.gcd(z_driver, z_driven)


@dataclass(frozen=True, slots=True)
class CycleSequences:
    """Per mesh cycle over the repeat span: the two meshing teeth, the transmission error along the
    normal (m), the wear-depth factor eps, and the damages (damage index per cycle, -1 none)."""

    driver_tooth: NDArray[np.int64]
    driven_tooth: NDArray[np.int64]
    te_n_m: NDArray[np.float64]
    wear_eps: NDArray[np.float64]
    damage_index: NDArray[np.int64]


def cycle_sequences(imp: GearImperfections, z_driver: int, z_driven: int, geom: MeshGeometry) -> CycleSequences:
    """The draws of the machine's teeth, laid out over the repeat span."""
    for d in imp.damage:
        z = z_driver if d.member == "driver" else z_driven
        if d.tooth >= z:
            raise SpecError("tooth", d.tooth, f"is beyond the {d.member}'s {z} teeth (counted from 0)")
    periods = response_periods(imp, z_driver, z_driven)
    m = np.arange(periods)
    i, j = m % z_driver, m % z_driven
    rng = np.random.default_rng([imp.seed, 16])
    pos1 = imp.pitch_error_um * 1e-6 * rng.standard_normal(z_driver)
    pos2 = imp.pitch_error_um * 1e-6 * rng.standard_normal(z_driven)
    ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
    eps1 = imp.wear_scatter_pct / 100 * rng.standard_normal(z_driver)
    eps2 = imp.wear_scatter_pct / 100 * rng.standard_normal(z_driven)
    # eccentricity e moves the tooth along the line of action by e sin(alpha) sin(angle + phase)
    sin_a = math.sin(geom.operating_pressure_angle_rad)
    ecc = imp.runout_um * 1e-6 * sin_a * (np.sin(2 * np.pi * i / z_driver + ph1) + np.sin(2 * np.pi * j / z_driven + ph2))
    te = (pos1[i] + pos2[j] + ecc) * math.cos(geom.base_helix_angle_rad)
    te -= te.mean()  # a constant error only shifts the static approach
    damage = np.full(periods, -1)
    for k, d in enumerate(imp.damage):
        damage[(i if d.member == "driver" else j) == d.tooth] = k
    return CycleSequences(i, j, te, (eps1[i] + eps2[j]) / 2, damage)


def _tiled(exc: MeshExcitation, periods: int) -> MeshExcitation:
    n = exc.phase.size
    return replace(exc, phase=np.arange(n * periods) / n, stiffness_n=np.tile(exc.stiffness_n, (periods, 1)),
                   gap_n=np.tile(exc.gap_n, (periods, 1)), slide_sign=np.tile(exc.slide_sign, (periods, 1)),
                   arm_driver=np.tile(exc.arm_driver, (periods, 1)), arm_driven=np.tile(exc.arm_driven, (periods, 1)))


def pair_share(stiffness: MeshStiffness, samples: int) -> NDArray[np.float64]:
    """The load share w(t) of the tooth pair that engages in mesh cycle 0, at ``samples`` per mesh
    period over its whole engagement (zero before and after; the shares of all pairs sum to 1):
    its single-pair stiffness over the sum of all pairs', placed at the phase where the pairs'
    sum lines up with the mesh stiffness."""
    span = int(math.ceil(float(stiffness.single_pair_phase[-1]) - 1e-9))
    grid = np.arange(span * samples) / samples
    kp = np.interp(grid, stiffness.single_pair_phase, stiffness.single_pair_n_per_m, left=0.0, right=0.0)
    total = kp.reshape(span, samples).sum(axis=0)
    full = np.tile(total, span)
    share = kp / np.where(full > 0, full, np.inf)
    mesh = np.interp(np.arange(samples) / samples, stiffness.mesh_phase, stiffness.total_n_per_m, period=1.0)
    corr = np.fft.irfft(np.fft.rfft(mesh - mesh.mean()) * np.conj(np.fft.rfft(total - total.mean())), n=samples)
    shift = int(np.argmax(corr))
    out = np.zeros((span + 1) * samples)
    out[shift:shift + share.size] = share
    return out


def one_cycle_response(exc: MeshExcitation, share: NDArray[np.float64], spec: DynamicsSpec, geom: MeshGeometry,
                       pair: GearPair, op: OperatingPoint, sensor: Sensor | None, healthy: NDArray[np.float64], *,
                       stiffness_loss: float = 0.0, gap_n_m: float = 0.0) -> NDArray[np.float64]:
    """The sensor response (m/s^2, over the engagement and ``KERNEL_PERIODS`` mesh periods after) to
    the tooth pair engaging in cycle 0 alone having lost ``stiffness_loss`` of its stiffness and
    standing back by ``gap_n_m``, minus the healthy periodic response ``healthy`` (one period).
    ``share``: that pair's load share (:func:`pair_share`, at the excitation's samples)."""
    n = exc.phase.size
    periods = share.size // n + KERNEL_PERIODS
    long = _tiled(exc, periods)
    w = np.zeros(periods * n)
    w[: share.size] = share
    k = long.stiffness_n * (1 - stiffness_loss * w)[:, None]
    # a gap e on one pair's slices is, in contact, a gap e w on every slice: k (delta - e) summed
    gap = np.where(k > 0, long.gap_n + gap_n_m * w[:, None], long.gap_n)
    resp = steady_response(replace(long, stiffness_n=k, gap_n=gap), spec, geom, pair, op, sensor, periods=periods)
    return resp.sensor_m_s2 - np.tile(healthy, periods)


def place_cycles(kernel: NDArray[np.float64], weights: NDArray[np.float64], steps: int) -> NDArray[np.float64]:
    """sum_m weights[m] kernel(t - m T), circular over len(weights) periods (FFT convolution)."""
    total = weights.size * steps
    folded = np.zeros(total)
    for a in range(0, kernel.size, total):  # a kernel longer than the span wraps onto itself
        piece = kernel[a:a + total]
        folded[: piece.size] += piece
    train = np.zeros(total)
    train[::steps] = weights
    return np.fft.irfft(np.fft.rfft(train) * np.fft.rfft(folded), n=total)


def imperfect_period(healthy: NDArray[np.float64], exc: MeshExcitation, stiffness: MeshStiffness, spec: DynamicsSpec,
                     geom: MeshGeometry, pair: GearPair, op: OperatingPoint, imp: GearImperfections,
                     sensor: Sensor | None = None, *,
                     more_worn: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], int]:
    """The sensor signal over the repeat span of the imperfect gears: (signal, mesh periods).

    ``healthy``: the steady sensor response of identical teeth over one mesh period (of ``exc``, the
    excitation of ``stiffness``); ``more_worn``: the same with every wear depth times
    (1 + WEAR_STEP), for the wear scatter (without it the scatter is left out, as for unworn flanks).
    """
    healthy = np.asarray(healthy, float)
    periods = response_periods(imp, pair.driver.teeth, pair.driven.teeth)
    if periods == 1:
        return healthy, 1
    steps = healthy.size
    n = exc.phase.size
    if n % steps:
        raise SpecError("healthy", healthy.size, f"must divide the excitation's {n} samples per period")
    seq = cycle_sequences(imp, pair.driver.teeth, pair.driven.teeth, geom)
    share = pair_share(stiffness, n)
    out = np.tile(healthy, periods)
    if np.any(seq.te_n_m):
        unit = one_cycle_response(exc, share, spec, geom, pair, op, sensor, healthy, gap_n_m=UNIT_GAP_M)
        out += place_cycles(unit, seq.te_n_m / UNIT_GAP_M, steps)
    for k, d in enumerate(imp.damage):
        kernel = one_cycle_response(exc, share, spec, geom, pair, op, sensor, healthy,
                                    stiffness_loss=d.stiffness_loss_pct / 100)
        out += place_cycles(kernel, (seq.damage_index == k).astype(float), steps)
    if more_worn is not None and imp.wear_scatter_pct:
        # each pair's depth factor weighted by its load share: the blend is as smooth as the mesh
        slope = (np.asarray(more_worn, float) - healthy) / WEAR_STEP
        eps = place_cycles(share[:: n // steps], seq.wear_eps, steps)
        out += eps * np.tile(slope, periods)
    return out, periods
