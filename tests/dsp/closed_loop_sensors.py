"""The continuous-mismatch closed loop with several sensors: machines that are not the twin (the
draws of :data:`tests.dsp.closed_loop.PERTURBATION`), each record synthesised once at every sensor
position from one dynamic solution, every channel through a transfer path of its own, each sensor
mounted off its nominal direction by up to MAX_TILT_DEG (the estimator is told the nominal
position), the model error correlated between channels as one machine's dynamics make it. The
estimator fits the first 1, 2, ... of the nominal positions jointly (:func:`dsp.wear_joint.estimate_joint`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from dsp.analysis import measure
from dsp.recording import Channel, build_recording
from dsp.wear import BaselineHarmonics, calibrate
from dsp.wear_joint import ChannelHarmonics, channel_defect, estimate_joint
from service.analysis.pipeline import analysis_curve
from service.analysis.twin_views import context_for, simulate_record
from tests.dsp.closed_loop import PERTURBATION, _Bench
from twin.dynamics import Sensor
from twin.sensors import position_label, sensor_of
from twin.synthesis import SynthesisSpec

#: The nominal positions, in the order the estimator takes them: the driven bearing along the line
#: of action, the driver bearing along it, the driven bearing across it.
POSITIONS = ("driven_y", "driver_y", "driven_z")
MAX_TILT_DEG = 10.0
#: The other direction of the plane a sensor tilts in (y <-> z of its bearing).
_ACROSS = {"y": "z", "z": "y", "x": "y"}


@dataclass(frozen=True)
class SensorCase:
    """One record: the truth and per number of positions (1, 2, ...) the estimate (None: no
    depth), its interval, the channels used and those left out; ``own_um`` each position's own
    depth (None: none), from the fit of the most positions."""

    truth_um: float
    estimates: dict[int, tuple[float, tuple[float, float], tuple[str, ...], tuple[str, ...]] | None]
    own_um: tuple[float | None, ...] = ()

    def within(self, n: int) -> bool:
        e = self.estimates[n]
        return e is not None and abs(e[0] - self.truth_um) <= max(0.25 * self.truth_um, 1.0)

    def covered(self, n: int) -> bool:
        e = self.estimates[n]
        return e is not None and e[1][0] <= self.truth_um <= e[1][1]

    def halfwidth_um(self, n: int) -> float:
        e = self.estimates[n]
        return float("nan") if e is None else (e[1][1] - e[1][0]) / 2


def tilted(position: str, tilt_deg: float) -> Sensor:
    """The sensor of a nominal coordinate turned by ``tilt_deg`` towards its bearing's other radial direction."""
    member, axis = position.split("_")
    a = math.radians(tilt_deg)
    return Sensor(((position, math.cos(a)), (f"{member}_{_ACROSS[axis]}", math.sin(a))))


class SensorBench(_Bench):
    """The machinery of :class:`tests.dsp.closed_loop._Bench` with every position in one curve."""

    positions = tuple(sensor_of(p) for p in POSITIONS)

    def curve_at(self, step: int):
        if step not in self.curves:
            ctx = self.ctx if step == 0 else context_for(self.ctx.gearbox, "paper-gb2-stage1",
                                                         speed_rpm=self.ctx.op.speed_rpm * (1 + self.speed_grid * step))
            self.curves[step] = analysis_curve(replace(ctx, positions=self.positions), self.cache_dir)[0]
        return self.curves[step]

    def channels(self, m: dict, depth_um: float, speed_f: float, torque_f: float, seed: int,
                 sensors: tuple[Sensor, ...], spoil: dict[int, str] | None = None) -> list:
        """Every sensor's recording of one record (``spoil``: channel -> "noise" or "clipped")."""
        ctx = context_for(m["box"], "truth", speed_rpm=self.ctx.op.speed_rpm * speed_f,
                          torque_nm=self.nominal_torque_nm * torque_f)
        spec = SynthesisSpec(duration_s=self.duration_s, fs_hz=self.fs_hz, snr_db=m["draws"]["snr_db"], gain=m["gain"],
                             path_seed=m["path_seed"], seed=seed, speed_drift_pct=1.0, other_mesh_orders=self.others)
        r = simulate_record(ctx, hours=None, depth_um=depth_um, synthesis=spec, changes=m["changes"], sensors=sensors).record
        out = []
        for c, x in enumerate([r.vibration, *r.more_vibration]):
            x = x.astype(float)
            how = (spoil or {}).get(c)
            if how == "noise":
                x = np.random.default_rng([seed, c]).standard_normal(x.size) * float(np.std(x))
            elif how == "clipped":
                limit = 0.3 * float(np.max(np.abs(x)))
                x = np.clip(x, -limit, limit)
            out.append(build_recording(r.fs_hz, [Channel("vibration", x), Channel("tacho", r.tacho.astype(float))]))
        return out

    def joint(self, base: list, worn: list, names: tuple[str, ...], torque_nm: float | None = None):
        """The joint estimate of the first len(names) channels, each calibrated on its own baseline channel."""
        step = int(round((worn[0].speed.shaft_hz * 60 / self.ctx.op.speed_rpm - 1) / self.speed_grid))
        curve, curve0 = self.curve_at(step), self.curve_at(0)
        chans = []
        for name, b, w in zip(names, base, worn):
            cal = calibrate([BaselineHarmonics(b.harmonics.amplitude, b.harmonics.stderr, None,
                                               b.speed.shaft_hz * self.teeth)], curve0.for_position(name), 0.0)
            chans.append(ChannelHarmonics(name, w.harmonics.amplitude if w.mesh_found else None, w.harmonics.stderr,
                                          curve.for_position(name), cal, w.speed.shaft_hz * self.teeth,
                                          w.harmonics.segment_log_amplitude, defect=w.defect))
        return estimate_joint(chans, torque_nm=torque_nm)


@dataclass(frozen=True)
class _Measured:
    """A channel's measurement with its signal check (what the service's intake gives the joint fit)."""

    harmonics: object
    speed: object
    mesh_found: bool
    defect: str | None


def _measure(bench: SensorBench, rec) -> _Measured:
    m = measure(rec, bench.options)
    return _Measured(m.harmonics, m.speed, bool(m.mesh_found), channel_defect(rec.vibration_signal))


#: The continuous mismatch at one speed step of the curve: the records' speed x0.991-0.995 (with
#: the record's 1 % drift the measured speed stays within the nominal curve's 1 % step), every
#: other factor as :data:`PERTURBATION` draws it.
ONE_SPEED_STEP = {**PERTURBATION, "speed": (0.991, 0.995)}


def run_sensor_cases(n: int, cache_dir, *, seed: int, counts: tuple[int, ...] = (1, 2, 3),
                     spoil: dict[int, str] | None = None, duration_s: float = 30.0) -> list[SensorCase]:
    """``n`` seeded cases (module docstring); ``spoil`` spoils channels of the worn record."""
    bench = SensorBench(cache_dir, duration_s=duration_s)
    rng = np.random.default_rng([seed, 40])
    out = []
    for i in range(n):
        m = bench.machine(rng, dict(ONE_SPEED_STEP), None)
        d = m["draws"]
        truth = float(rng.uniform(0.5, 18.0))
        tilts = rng.uniform(-MAX_TILT_DEG, MAX_TILT_DEG, len(POSITIONS))
        sensors = tuple(tilted(p, t) for p, t in zip(POSITIONS, tilts))
        base = [_measure(bench, r) for r in bench.channels(m, 0.0, 1.0, d["baseline_torque"], 20_000 + i, sensors)]
        worn = [_measure(bench, r) for r in bench.channels(m, truth, d["speed"], d["record_torque"], 30_000 + i, sensors,
                                                           spoil)]
        estimates, own = {}, ()
        for count in counts:
            try:
                j = bench.joint(base[:count], worn[:count], tuple(position_label(s) for s in SensorBench.positions[:count]))
            except ValueError:
                estimates[count] = None
                continue
            e = j.estimate
            estimates[count] = None if e.poor_fit else (e.depth_um, e.ci95_um, j.channels, tuple(n for n, _ in j.left_out))
            own = tuple(None if p is None else p.depth_um for _, p in j.per_channel)
        out.append(SensorCase(truth, estimates, own))
    return out


def sensor_summary(cases: list[SensorCase], count: int) -> dict[str, float]:
    errors = [c.estimates[count][0] - c.truth_um for c in cases if c.estimates[count] is not None]
    return {"cases": len(cases),
            "depth_error_rms_um": float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan"),
            "within_25pct_or_1um": float(np.mean([c.within(count) for c in cases])),
            "ci95_coverage": float(np.mean([c.covered(count) for c in cases])),
            "median_halfwidth_um": float(np.nanmedian([c.halfwidth_um(count) for c in cases])),
            "no_depth": float(np.mean([c.estimates[count] is None for c in cases]))}


def own_error_correlation(cases: list[SensorCase]) -> NDArray[np.float64]:
    """The correlation over cases of the positions' own depth errors (cases where every position
    gives a depth): how much of a position's error every other position shares."""
    errors = np.array([[d - c.truth_um for d in c.own_um] for c in cases
                       if c.own_um and all(d is not None for d in c.own_um)])
    return np.corrcoef(errors.T)
