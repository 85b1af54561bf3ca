"""Twin curves: expected gear-mesh harmonic amplitudes at the sensor versus wear depth.

wear states (the wear model over operating hours at the reference condition, or a given maximum
depth by scaling the reference wear map to it) -> worn stiffness and gap (:mod:`twin.stiffness`)
-> periodic steady response (:mod:`twin.shooting`) -> sensor amplitudes of mesh harmonics 1..H.

Over a grid of operating points the wear states and the worn stiffness are computed once (the
slice stiffness and gaps do not depend on speed or load); only the dynamics runs per grid point.
The states' stiffness shares what wear does not change (:func:`twin.stiffness.mesh_stiffness_model`).
Every curve carries a content hash of all its inputs so a caller can cache it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, is_dataclass, replace

import numpy as np
from numpy.typing import NDArray

from twin.dynamics import DynamicsSpec, MeshExcitation, Sensor, WearCoupling
from twin.errors import SpecError
from twin.geometry import MeshGeometry, normal_tip_thickness_m
from twin.sensors import signal_at
from twin.shooting import steady_responses
from twin.spec import GearPair, Lubricant, OperatingPoint
from twin.stiffness import FlankWear, MeshStiffness, StiffnessSettings, mesh_stiffness_model
from twin.wear import WearSettings, simulate_wear

CURVE_MODEL_VERSION = "twin-curve-1"


@dataclass(frozen=True, slots=True)
class CurveSettings:
    """``harmonics`` of the mesh frequency; ``steps_per_mesh`` RK4 steps per mesh period (the
    stiffness is sampled at twice that, the RK4 half steps); ``slices`` across the face."""

    harmonics: int = 4
    steps_per_mesh: int = 1024
    slices: int = 120
    wear_coupling: WearCoupling = "full"

    def __post_init__(self) -> None:
        if isinstance(self.harmonics, bool) or not isinstance(self.harmonics, int) or not 1 <= self.harmonics <= 64:
            raise SpecError("harmonics", self.harmonics, "must be an integer in [1, 64]")
        if not isinstance(self.steps_per_mesh, int) or not 64 <= self.steps_per_mesh <= 16384:
            raise SpecError("steps_per_mesh", self.steps_per_mesh, "must be an integer in [64, 16384]")
        if self.wear_coupling not in ("paper", "full"):
            raise SpecError("wear_coupling", self.wear_coupling, "must be 'paper' or 'full'")

    def stiffness_settings(self) -> StiffnessSettings:
        return StiffnessSettings(slices=self.slices, points_per_mesh=2 * self.steps_per_mesh)


@dataclass(frozen=True, slots=True)
class WearState:
    """One wear state: the flank wear maps and the operating hours at the reference condition
    they correspond to."""

    hours: float
    wear: FlankWear | None

    @property
    def max_depth_m(self) -> float:
        return 0.0 if self.wear is None else self.wear.max_depth_m


def wear_states(
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    lubricant: Lubricant,
    *,
    hours: Sequence[float] | None = None,
    depths_m: Sequence[float] | None = None,
    wear_settings: WearSettings | None = None,
    progress: Callable[[float], None] | None = None,
    within_reach: bool = False,
) -> list[WearState]:
    """Wear states at the reference condition ``op``: from the wear model at ``hours``, or at given
    maximum depths by scaling the reference wear map of the nearest simulated hour to each depth
    (its hours-equivalent interpolated on the simulated depth-versus-hours curve). A depth the wear
    model does not reach raises, or with ``within_reach`` is left out (the states are then fewer)."""
    if (hours is None) == (depths_m is None):
        raise SpecError("hours/depths_um", (hours, depths_m), "give exactly one of them")
    if hours is not None:
        h = [float(x) for x in hours]
        worn = [x for x in h if x > 0]
        result = simulate_wear(geom, pair, op, lubricant, worn, wear_settings, progress=progress) if worn else None
        states = []
        for x in h:
            if x > 0 and result is not None:
                i = worn.index(x)
                states.append(WearState(x, FlankWear(result.profile_s_m, result.width_z_m, result.depth_m[i])))
            else:
                states.append(WearState(x, None))
        return states
    d = np.asarray(depths_m, dtype=float)
    if d.size == 0 or not np.all(np.isfinite(d)) or np.any(d < 0):
        raise SpecError("depths_um", (d * 1e6).tolist(), "must be finite values >= 0")
    if np.any(np.diff(d) < 0):
        raise SpecError("depths_um", (d * 1e6).tolist(), "must be in increasing order")
    target = float(d.max())
    horizon, longest = 720.0, 720.0 * 256
    short: set[float] = set()  # horizons run that fell short of the target
    base = wear_settings or WearSettings()
    while True:
        grid = np.linspace(horizon / 20, horizon, 20)
        # the run stops at the first grid hour past the target: the states below it are the same
        result = simulate_wear(geom, pair, op, lubricant, grid, horizon_settings(base, horizon), progress=progress,
                               stop_depth_m=target if target > 0 else None)
        reached = float(result.max_depth_m[-1])
        if target <= 0 or reached >= target or horizon >= longest:
            # the target passed by a quarter of this horizon (grid[4]): stepping x4 from 720 h would
            # have stopped at that shorter horizon (with its own grid), so take it
            if result.hours.size <= 5 and horizon > 720.0 and horizon / 4 not in short:
                horizon /= 4
                continue
            break
        short.add(horizon)
        if reached * (longest / horizon) < target and within_reach:  # the reach is what the longest run gives
            horizon = longest
            continue
        if reached * (longest / horizon) < target:  # concave: the longest horizon cannot reach it either
            raise SpecError("depths_um", target * 1e6,
                            f"is beyond what the wear model reaches in {longest:.0f} h (at most "
                            f"{reached * longest / horizon * 1e6:.1f} um: {reached * 1e6:.2f} um after {horizon:.0f} h, "
                            "and wear slows as the flanks conform)")
        # wear slows as the flanks conform (depth concave in hours): a horizon whose linear
        # projection from this run falls short of the target cannot reach it; skip those runs
        step = 4.0
        while horizon * step < longest and reached * step < target:
            step *= 4
        horizon = min(horizon * step, longest)
    grid = result.hours
    reach = result.max_depth_m
    if within_reach:
        d = d[d <= reach[-1] * (1 + 1e-9)]
    if target > reach[-1] * (1 + 1e-9) and target > 0 and not within_reach:
        raise SpecError("depths_um", target * 1e6,
                        f"is beyond what the wear model reaches in {horizon:.0f} h ({reach[-1] * 1e6:.1f} um)")
    states = []
    for depth in d:
        if depth == 0:
            states.append(WearState(0.0, None))
            continue
        i = int(np.clip(np.searchsorted(reach, depth), 0, grid.size - 1))
        hours_eq = float(np.interp(depth, np.concatenate([[0.0], reach]), np.concatenate([[0.0], grid])))
        scaled = result.depth_m[i] * (depth / result.max_depth_m[i])
        states.append(WearState(hours_eq, FlankWear(result.profile_s_m, result.width_z_m, scaled)))
    return states


#: Wear updates per interval of a horizon's 20-hour grid at least (besides the increment cap).
UPDATES_PER_GRID_INTERVAL = 4


def horizon_settings(settings: WearSettings, horizon_hours: float) -> WearSettings:
    """The wear settings of a run over ``horizon_hours``: the update interval capped at a quarter of
    the grid interval (horizon / 80) instead of the fixed ``max_update_hours`` where that is longer.
    A light load wears slowly, so its depth target lies at a long horizon; the load sharing changes
    with the depth reached, not with the hours, and the increment cap (``max_increment_m`` per
    update) still bounds the depth added between two load-sharing solves. Checked against the
    fixed 36 h cap on a 5 % load spur pair over 11520 h: the depth maps agree within 0.8 % (depth)
    and 0.4 % (normalised shape) at every grid hour (docs/model.md). Horizons up to 2880 h are unchanged."""
    interval = horizon_hours / 20 / UPDATES_PER_GRID_INTERVAL
    if interval <= settings.max_update_hours:
        return settings
    return replace(settings, max_update_hours=interval)


def excitations(geom: MeshGeometry, pair: GearPair, op: OperatingPoint, states: Sequence[WearState],
                settings: CurveSettings) -> list[MeshExcitation]:
    """The mesh excitation of every wear state (worn stiffness, and the gap with ``full`` coupling)."""
    model = mesh_stiffness_model(geom, pair, settings.stiffness_settings())
    return [MeshExcitation.from_stiffness(model.of(op, s.wear), geom, settings.wear_coupling) for s in states]


#: Below this loaded transverse contact ratio the worn flanks no longer hand the load from one
#: tooth pair to the next without a gap: the twin's steady mesh ends there.
MIN_LOADED_CONTACT_RATIO = 1.0


def loaded_contact_ratio(geom: MeshGeometry, stiffness: MeshStiffness) -> float:
    """The transverse contact ratio under load: the feasible one times the share of the contact
    lines' stiffness that carries (a worn gap wider than the approach takes a slice out)."""
    return geom.transverse_contact_ratio_feasible * float(stiffness.total_n_per_m.sum() / stiffness.geometric_n_per_m.sum())


def excitations_while_carrying(geom: MeshGeometry, pair: GearPair, op: OperatingPoint, states: Sequence[WearState],
                               settings: CurveSettings) -> tuple[list[MeshExcitation], str | None]:
    """The mesh excitations of ``states`` (increasing wear) up to the last whose worn flanks still
    carry, and why the rest do not: None (all carry), "worn through the tip" (a member's wear reaches
    its tip thickness) or "contact ratio below 1" (:func:`loaded_contact_ratio` under
    :data:`MIN_LOADED_CONTACT_RATIO`)."""
    model = mesh_stiffness_model(geom, pair, settings.stiffness_settings())
    tips = (normal_tip_thickness_m(geom, 0), normal_tip_thickness_m(geom, 1))
    out: list[MeshExcitation] = []
    for s in states:
        if s.wear is not None and any(float(s.wear.depth_m[m].max()) >= tips[m] for m in (0, 1)):
            return out, "worn through the tip"
        k = model.of(op, s.wear)
        if loaded_contact_ratio(geom, k) < MIN_LOADED_CONTACT_RATIO:
            return out, "contact ratio below 1"
        out.append(MeshExcitation.from_stiffness(k, geom, settings.wear_coupling))
    return out, None


def fingerprint(*parts: object) -> str:
    """SHA-256 of a canonical JSON rendering of specs, settings and arrays (the cache key)."""

    def plain(x: object) -> object:
        if is_dataclass(x) and not isinstance(x, type):
            return {"__type__": type(x).__name__, **{k: plain(v) for k, v in asdict(x).items()}}
        if isinstance(x, dict):
            return {str(k): plain(v) for k, v in sorted(x.items())}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        if isinstance(x, np.ndarray):
            return {"__array__": hashlib.sha256(np.ascontiguousarray(x, dtype=float).tobytes()).hexdigest(),
                    "shape": list(x.shape)}
        if isinstance(x, float):
            return repr(x)
        return x

    text = json.dumps([CURVE_MODEL_VERSION, *[plain(p) for p in parts]], sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True, slots=True)
class TwinCurve:
    """Expected sensor amplitudes of mesh harmonics 1..H versus wear, at one operating point.

    ``amplitudes_m_s2`` has shape (harmonics, states); ``integral_vibration_m_s2`` the paper's
    Eq. 31 for comparison. ``input_hash`` covers every input (pair, lubricant, operating points,
    dynamics parameters, sensor, settings, wear states).
    """

    wear_depth_um: NDArray[np.float64]
    hours: NDArray[np.float64]
    amplitudes_m_s2: NDArray[np.float64]
    integral_vibration_m_s2: NDArray[np.float64]
    mesh_frequency_hz: float
    speed_rpm: float
    torque_nm: float
    sensor: Sensor
    wear_coupling: str
    solvers: tuple[str, ...]
    input_hash: str
    #: per state: the response is a stable period-1 orbit (False: a synchronous average, see
    #: :class:`twin.dynamics.SteadyResponse`)
    periodic: tuple[bool, ...] = ()
    #: further sensor positions read from the same solves, and their amplitudes (positions, harmonics, states)
    more_sensors: tuple[Sensor, ...] = ()
    more_amplitudes_m_s2: NDArray[np.float64] | None = None

    @property
    def harmonics(self) -> int:
        return self.amplitudes_m_s2.shape[0]

    def trends(self) -> list[str]:
        """Per harmonic: 'rises', 'falls' or 'mixed' over the curve's states."""
        out = []
        for row in self.amplitudes_m_s2:
            d = np.diff(row)
            out.append("rises" if np.all(d > 0) else "falls" if np.all(d < 0) else "mixed")
        return out


def twin_curve(
    geom: MeshGeometry,
    pair: GearPair,
    op: OperatingPoint,
    lubricant: Lubricant,
    states: Sequence[WearState],
    spec: DynamicsSpec,
    sensor: Sensor | None = None,
    settings: CurveSettings | None = None,
    *,
    reference_op: OperatingPoint | None = None,
    excitation: Sequence[MeshExcitation] | None = None,
    more_sensors: Sequence[Sensor] = (),
) -> TwinCurve:
    """The twin curve of ``states`` at operating point ``op`` (wear states made at ``reference_op``);
    ``more_sensors``: further positions whose harmonics the same solves give (no further dynamics:
    the response holds every coordinate's acceleration)."""
    return twin_curves(geom, pair, [(spec, op)], lubricant, states, sensor, settings, reference_op=reference_op,
                       excitation=excitation, more_sensors=more_sensors)[0]


def twin_curves(
    geom: MeshGeometry,
    pair: GearPair,
    points: Sequence[tuple[DynamicsSpec, OperatingPoint]],
    lubricant: Lubricant,
    states: Sequence[WearState],
    sensor: Sensor | None = None,
    settings: CurveSettings | None = None,
    *,
    reference_op: OperatingPoint | None = None,
    excitation: Sequence[MeshExcitation] | None = None,
    more_sensors: Sequence[Sensor] = (),
) -> list[TwinCurve]:
    """The twin curves of ``states`` at each (dynamics spec, operating point) of ``points``: per wear
    state one excitation, solved at every point together (:func:`twin.shooting.steady_responses`:
    the linear periodic solution shared among the loads of a spec and speed, the time marching of
    the points that need it in one loop); ``more_sensors`` as :func:`twin_curve`'s."""
    settings = settings or CurveSettings()
    sensor = sensor or Sensor()
    points = list(points)
    excs = list(excitation) if excitation is not None else excitations(geom, pair, points[0][1], states, settings)
    res: list[list] = [[] for _ in points]
    guesses: list = [None] * len(points)
    irregular = [False] * len(points)
    for e in excs:  # each wear state starts from the last periodic response (continuation in depth)
        for i, r in enumerate(steady_responses(e, geom, pair, points, sensor, initial=guesses, irregular=irregular)):
            res[i].append(r)
            guesses[i] = r.states if r.periodic else guesses[i]
            irregular[i] = not r.periodic
    depth = np.array([s.max_depth_m for s in states]) * 1e6
    hours = np.array([s.hours for s in states])
    wear = [(s.hours, None if s.wear is None else s.wear.depth_m) for s in states]
    more = tuple(more_sensors)
    out = []
    for (spec, op), rs in zip(points, res):
        amps = np.stack([r.harmonics(count=settings.harmonics) for r in rs], axis=1)
        more_amps = None if not more else np.stack([
            np.stack([r.harmonics(signal_at(r, m), settings.harmonics) for r in rs], axis=1) for m in more])
        integral = np.stack([r.integral_vibration(settings.harmonics) for r in rs], axis=1)
        digest = fingerprint(pair, lubricant, op, reference_op or op, spec, sensor, settings, wear,
                             *([list(more)] if more else []))
        out.append(TwinCurve(depth, hours, amps, integral, rs[0].mesh_frequency_hz, op.speed_rpm, op.torque_nm, sensor,
                             settings.wear_coupling, tuple(r.solver for r in rs), digest, tuple(r.periodic for r in rs),
                             more, more_amps))
    return out


@dataclass(frozen=True, slots=True)
class CurveGrid:
    """Twin curves over a speed x torque grid: ``amplitudes_m_s2`` (speeds, torques, harmonics, states)."""

    speeds_rpm: NDArray[np.float64]
    torques_nm: NDArray[np.float64]
    wear_depth_um: NDArray[np.float64]
    hours: NDArray[np.float64]
    amplitudes_m_s2: NDArray[np.float64]
    sensor: Sensor
    wear_coupling: str
    input_hash: str

    def at(self, speed_rpm: float, torque_nm: float) -> tuple[NDArray[np.float64], bool]:
        """Bilinear interpolation of the amplitudes (harmonics, states) at an operating point, and
        whether the point lies inside the grid (outside, the nearest edge is used)."""
        inside = (self.speeds_rpm[0] <= speed_rpm <= self.speeds_rpm[-1]
                  and self.torques_nm[0] <= torque_nm <= self.torques_nm[-1])

        def locate(axis: NDArray[np.float64], value: float) -> tuple[int, float]:
            if axis.size == 1:
                return 0, 0.0
            i = int(np.clip(np.searchsorted(axis, value) - 1, 0, axis.size - 2))
            w = float(np.clip((value - axis[i]) / (axis[i + 1] - axis[i]), 0.0, 1.0))
            return i, w

        i, wi = locate(self.speeds_rpm, speed_rpm)
        j, wj = locate(self.torques_nm, torque_nm)
        a = self.amplitudes_m_s2
        i1 = min(i + 1, a.shape[0] - 1)
        j1 = min(j + 1, a.shape[1] - 1)
        value = ((1 - wi) * (1 - wj) * a[i, j] + wi * (1 - wj) * a[i1, j] + (1 - wi) * wj * a[i, j1]
                 + wi * wj * a[i1, j1])
        return value, inside


def curve_grid(
    geom: MeshGeometry,
    pair: GearPair,
    reference_op: OperatingPoint,
    lubricant: Lubricant,
    states: Sequence[WearState],
    spec: DynamicsSpec,
    speeds_rpm: Sequence[float],
    torques_nm: Sequence[float],
    sensor: Sensor | None = None,
    settings: CurveSettings | None = None,
    *,
    progress: Callable[[float], None] | None = None,
) -> CurveGrid:
    """Twin curves on a speed x torque grid; wear states and worn stiffness computed once."""
    settings = settings or CurveSettings()
    sensor = sensor or Sensor()
    speeds = np.asarray(speeds_rpm, dtype=float)
    torques = np.asarray(torques_nm, dtype=float)
    for name, axis in (("speeds_rpm", speeds), ("torques_nm", torques)):
        if axis.size == 0 or np.any(~np.isfinite(axis)) or np.any(np.diff(axis) <= 0) or np.any(axis <= 0):
            raise SpecError(name, axis.tolist(), "must be increasing positive values")
    excs = excitations(geom, pair, reference_op, states, settings)
    amps = np.empty((speeds.size, torques.size, settings.harmonics, len(states)))
    total, done = speeds.size * torques.size, 0
    for i, n in enumerate(speeds):
        points = [(spec, replace(reference_op, speed_rpm=n, torque_nm=t)) for t in torques]
        curves = twin_curves(geom, pair, points, lubricant, states, sensor, settings, reference_op=reference_op,
                             excitation=excs)
        for j, c in enumerate(curves):
            amps[i, j] = c.amplitudes_m_s2
        done += torques.size
        if progress is not None:
            progress(done / total)
    digest = fingerprint(pair, lubricant, reference_op, spec, sensor, settings, speeds, torques,
                         [(s.hours, None if s.wear is None else s.wear.depth_m) for s in states])
    return CurveGrid(speeds, torques, np.array([s.max_depth_m for s in states]) * 1e6,
                     np.array([s.hours for s in states]), amps, sensor, settings.wear_coupling, digest)
