"""The closed loop shared by the acceptance test and the benchmark that reports its figures:
records synthesised by the twin at known wear, through a random transfer path, analysed by the DSP
against the twin curve after calibration on a baseline through the same path."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dsp.analysis import AnalysisOptions, measure
from dsp.recording import Channel, build_recording
from dsp.wear import BaselineHarmonics, calibrate, estimate_wear
from service.analysis.pipeline import analysis_curve
from service.analysis.twin_views import resolve, simulate_record
from twin.imperfections import GearImperfections
from twin.synthesis import SynthesisSpec


@dataclass(frozen=True)
class Case:
    truth_um: float
    estimate_um: float
    ci95_um: tuple[float, float]
    snr_db: float

    @property
    def within(self) -> bool:
        """Within 20 % of the truth or 1 um, whichever is larger."""
        return abs(self.estimate_um - self.truth_um) <= max(0.2 * self.truth_um, 1.0)

    @property
    def within_35(self) -> bool:
        return abs(self.estimate_um - self.truth_um) <= max(0.35 * self.truth_um, 1.0)

    @property
    def covered(self) -> bool:
        return self.ci95_um[0] <= self.truth_um <= self.ci95_um[1]


def _recording(ctx, depth_um, spec, changes, imperfections=None):
    sim = simulate_record(ctx, hours=None, depth_um=depth_um, synthesis=spec, changes=changes,
                          imperfections=imperfections)
    r = sim.record
    return build_recording(r.fs_hz, [Channel("vibration", r.vibration.astype(float)),
                                     Channel("tacho", r.tacho.astype(float))])


def run_cases(n: int, cache_dir, *, seed: int = 2021, changes: dict[str, float] | None = None,
              duration_s: float = 30.0, fs_hz: float = 25600.0,
              imperfections: GearImperfections | None = None) -> list[Case]:
    """``n`` seeded cases; ``changes`` alter the synthesis against the twin (model mismatch);
    ``imperfections``: the gears' (their draw seeded by each case's path seed, so a case's baseline
    and worn record share the machine's teeth)."""
    ctx = resolve("paper-gb2-stage1")
    curve, _, _ = analysis_curve(ctx, cache_dir)
    rng = np.random.default_rng(seed)
    options = AnalysisOptions(teeth=ctx.pair.driver.teeth)
    others = ctx.gearbox.other_mesh_orders(ctx.stage_index)
    cases = []
    for i in range(n):
        truth = float(rng.uniform(0.5, 18.0))
        gain = float(np.exp(rng.normal(0.0, 1.0)))
        path_seed = int(rng.integers(1 << 30))
        snr = float(rng.uniform(10.0, 30.0))

        def spec(seed_: int, snr_db: float) -> SynthesisSpec:
            return SynthesisSpec(duration_s=duration_s, fs_hz=fs_hz, snr_db=snr_db, gain=gain, path_seed=path_seed,
                                 seed=seed_, speed_drift_pct=1.0, other_mesh_orders=others)

        imp = None if imperfections is None else replace(imperfections, seed=path_seed)
        base = measure(_recording(ctx, 0.0, spec(10_000 + i, snr), changes, imp), options)
        worn = measure(_recording(ctx, truth, spec(i, snr), changes, imp), options)
        cal = calibrate([BaselineHarmonics(base.harmonics.amplitude, base.harmonics.stderr)], curve, 0.0)
        est = estimate_wear(worn.harmonics.amplitude, worn.harmonics.stderr, curve, cal)
        cases.append(Case(truth, est.depth_um, est.ci95_um, snr))
    return cases


def summary(cases: list[Case]) -> dict[str, float]:
    err = np.array([abs(c.estimate_um - c.truth_um) / c.truth_um for c in cases])
    return {
        "cases": len(cases),
        "within_20pct_or_1um": float(np.mean([c.within for c in cases])),
        "within_35pct_or_1um": float(np.mean([c.within_35 for c in cases])),
        "ci95_coverage": float(np.mean([c.covered for c in cases])),
        "median_rel_error": float(np.median(err)),
        "max_rel_error": float(np.max(err)),
        "median_ci_halfwidth_um": float(np.median([(c.ci95_um[1] - c.ci95_um[0]) / 2 for c in cases])),
    }


@dataclass(frozen=True)
class Perturbed:
    """One case of the continuous-mismatch benchmark: the truth, what the estimator answered (state,
    depth or None, interval), the fitted torque and the true one, and the goodness of fit."""

    truth_um: float
    state: str
    estimate_um: float | None
    ci95_um: tuple[float, float] | None
    torque_nm: float
    true_torque_nm: float
    gof_p_value: float
    loglik: np.ndarray | None
    draws: dict
    gof_statistic: float = float("nan")

    @property
    def within(self) -> bool:
        """Within 25 % of the truth or 1 um; no depth is a miss."""
        return self.estimate_um is not None and abs(self.estimate_um - self.truth_um) <= max(0.25 * self.truth_um, 1.0)

    @property
    def covered(self) -> bool:
        return self.ci95_um is not None and self.ci95_um[0] <= self.truth_um <= self.ci95_um[1]

    @property
    def halfwidth_um(self) -> float:
        return float("nan") if self.ci95_um is None else (self.ci95_um[1] - self.ci95_um[0]) / 2


#: The continuous mismatch between twin and plant of the accuracy benchmark: factor ranges drawn
#: per case (log-uniform for the factor-type ones).
PERTURBATION = {"record_torque": (0.75, 1.25), "baseline_torque": (0.9, 1.1), "speed": (0.97, 1.03),
                "bearings": (0.6, 1.5), "damping": (0.5, 2.0), "friction": (0.5, 2.0), "driver_mass": (0.85, 1.15),
                "driven_mass": (0.85, 1.15), "viscosity": (0.7, 1.3), "snr_db": (10.0, 30.0)}
SAME_MODEL = {"record_torque": (0.75, 1.25), "baseline_torque": (0.9, 1.1), "speed": (0.97, 1.03)}


class _Bench:
    """The machinery of the continuous-mismatch cases: the twin's curves by speed step, the paper's
    stage, and machines that are not the twin."""

    def __init__(self, cache_dir, speed_grid: float = 0.01, duration_s: float = 30.0, fs_hz: float = 25600.0) -> None:
        from service.analysis.twin_views import dynamics_spec

        self.ctx = resolve("paper-gb2-stage1")
        self.cache_dir, self.speed_grid, self.duration_s, self.fs_hz = cache_dir, speed_grid, duration_s, fs_hz
        self.params = {k: v["value"] for k, v in dynamics_spec(self.ctx).parameters().items()}
        self.teeth = self.ctx.pair.driver.teeth
        self.options = AnalysisOptions(teeth=self.teeth)
        self.others = self.ctx.gearbox.other_mesh_orders(self.ctx.stage_index)
        self.curves: dict[int, object] = {}

    @property
    def nominal_torque_nm(self) -> float:
        return self.ctx.op.torque_nm

    def curve_at(self, step: int):
        from service.analysis.twin_views import context_for

        if step not in self.curves:
            ctx = self.ctx if step == 0 else context_for(self.ctx.gearbox, "paper-gb2-stage1",
                                                         speed_rpm=self.ctx.op.speed_rpm * (1 + self.speed_grid * step))
            self.curves[step] = analysis_curve(ctx, self.cache_dir)[0]
        return self.curves[step]

    def machine(self, rng: np.random.Generator, ranges: dict, fixed_changes: dict[str, float] | None) -> dict:
        """One machine's draws (factors; log-uniform but for the SNR), its dynamics changes and gearbox."""
        def draw(name: str) -> float:
            if name not in ranges:
                return 20.0 if name == "snr_db" else 1.0
            lo, hi = ranges[name]
            return float(rng.uniform(lo, hi) if name == "snr_db" else np.exp(rng.uniform(np.log(lo), np.log(hi))))

        d = {name: draw(name) for name in ("record_torque", "baseline_torque", "speed", "bearings", "damping",
                                           "friction", "driver_mass", "driven_mass", "viscosity", "snr_db")}
        factors = {"driver_bearing_radial_n_per_m": d["bearings"], "driver_bearing_axial_n_per_m": d["bearings"],
                   "driven_bearing_radial_n_per_m": d["bearings"], "driven_bearing_axial_n_per_m": d["bearings"],
                   "mesh_damping_ratio": d["damping"], "friction_coefficient": d["friction"],
                   "driver_mass_kg": d["driver_mass"], "driver_inertia_kg_m2": d["driver_mass"],
                   "driven_mass_kg": d["driven_mass"], "driven_inertia_kg_m2": d["driven_mass"]}
        for k, f in (fixed_changes or {}).items():
            factors[k] = factors.get(k, 1.0) * f
        box = self.ctx.gearbox
        lube = replace(box.lubricant, dynamic_viscosity_pa_s=box.lubricant.dynamic_viscosity_pa_s * d["viscosity"])
        return {"draws": d, "changes": {k: self.params[k] * f for k, f in factors.items() if f != 1.0} or None,
                "box": replace(box, lubricant=lube), "gain": float(np.exp(rng.normal(0.0, 1.0))),
                "path_seed": int(rng.integers(1 << 30))}

    def recording(self, m: dict, depth_um: float, speed_f: float, torque_f: float, seed: int):
        """A record of machine ``m`` at ``depth_um``, speed and torque x the factors."""
        from service.analysis.twin_views import context_for

        ctx = context_for(m["box"], "truth", speed_rpm=self.ctx.op.speed_rpm * speed_f,
                          torque_nm=self.nominal_torque_nm * torque_f)
        spec = SynthesisSpec(duration_s=self.duration_s, fs_hz=self.fs_hz, snr_db=m["draws"]["snr_db"], gain=m["gain"],
                             path_seed=m["path_seed"], seed=seed, speed_drift_pct=1.0, other_mesh_orders=self.others)
        return _recording(ctx, depth_um, spec, m["changes"])

    def measure(self, m: dict, depth_um: float, speed_f: float, torque_f: float, seed: int):
        return measure(self.recording(m, depth_um, speed_f, torque_f, seed), self.options)

    def calibration(self, base):
        from dsp.wear import BaselineHarmonics, calibrate

        return calibrate([BaselineHarmonics(base.harmonics.amplitude, base.harmonics.stderr, None,
                                            base.speed.shaft_hz * self.teeth)], self.curve_at(0), 0.0)

    def estimate(self, worn, cal, torque_nm: float | None):
        """The record's estimate on the curve at its speed (snapped), as the service makes it."""
        from dsp.analysis import estimate_from_harmonics

        step = int(round((worn.speed.shaft_hz * 60 / self.ctx.op.speed_rpm - 1) / self.speed_grid))
        return estimate_from_harmonics(worn.harmonics.amplitude, worn.harmonics.stderr, worn.mesh_found, False,
                                       self.curve_at(step), cal, torque_nm=torque_nm,
                                       mesh_hz=worn.speed.shaft_hz * self.teeth)


def _case(truth: float, wear, state, true_torque: float, draws: dict) -> Perturbed:
    stated = state.reason_code is None and wear is not None
    return Perturbed(truth, state.state, wear.depth_um if stated else None, wear.ci95_um if stated else None,
                     float("nan") if wear is None else wear.operating_point.torque_nm, true_torque,
                     float("nan") if wear is None else wear.gof_p_value, wear.loglik if stated else None, draws,
                     float("nan") if wear is None else wear.gof_statistic)


def run_perturbed(n: int, cache_dir, *, seed: int = 17, ranges: dict | None = None, depth_um: tuple[float, float] = (0.5, 18.0),
                  torque_given: bool = False, fixed_changes: dict[str, float] | None = None) -> list[Perturbed]:
    """``n`` seeded cases of a machine that is not the twin: every factor of ``ranges`` (default
    :data:`PERTURBATION`) drawn at once, a re-drawn transfer path, the baseline at 0 um at its own
    torque (not told to the fit), the record at another torque and speed. The analysis uses the twin
    curve at the record's speed snapped to 1 % (as the service does with a given speed) and
    calibrates the baseline against the curve at its own speed; ``torque_given``: the record's
    torque is given to the fit (with a 5 % error), else it is fitted. ``fixed_changes``: dynamics
    parameters set on top, as factors (a common mismatch)."""
    bench = _Bench(cache_dir)
    ranges = dict(PERTURBATION if ranges is None else ranges)
    rng = np.random.default_rng([seed, 17])
    out = []
    for i in range(n):
        m = bench.machine(rng, ranges, fixed_changes)
        d = m["draws"]
        truth = float(rng.uniform(*depth_um))
        torque_error = float(rng.normal(0.0, 0.05))
        base = bench.measure(m, 0.0, 1.0, d["baseline_torque"], 20_000 + i)
        worn = bench.measure(m, truth, d["speed"], d["record_torque"], 30_000 + i)
        true_torque = bench.nominal_torque_nm * d["record_torque"]
        wear, state, _ = bench.estimate(worn, bench.calibration(base), true_torque * (1 + torque_error) if torque_given else None)
        out.append(_case(truth, wear, state, true_torque, d))
    return out


def run_tracked(records: int, cache_dir, *, seed: int, fixed_changes: dict[str, float] | None = None,
                start_um: float = 5.0, um_per_record: float = 0.15, hours_per_record: float = 24.0,
                stopped_records: int = 0) -> tuple[list[Perturbed], list]:
    """One machine (the twin, or the twin with ``fixed_changes``) over ``records`` records a day
    apart, wear growing from ``start_um`` by ``um_per_record`` (after ``stopped_records`` records
    of a machine standing still, its clock running on), each at its own random torque (+-25 %)
    and speed (+-3 %): the single-record cases and the tracked estimate after each
    (:func:`dsp.wear.track` at the service's rate bound and window)."""
    from dsp.wear import loglik_grid, track
    from service.analysis.tracking import TRACK_WINDOW, window_rate

    bench = _Bench(cache_dir)
    rng = np.random.default_rng([seed, 18])
    m = bench.machine(rng, {}, fixed_changes)
    cal = bench.calibration(bench.measure(m, 0.0, 1.0, 1.0, 40_000 + seed))
    singles, tracked, ll, hours = [], [], [], []
    for i in range(records):
        torque_f, speed_f = float(rng.uniform(0.75, 1.25)), float(rng.uniform(0.97, 1.03))
        truth = start_um + um_per_record * max(0, i - stopped_records)
        wear, state, _ = bench.estimate(bench.measure(m, truth, speed_f, torque_f, 50_000 + 100 * seed + i), cal, None)
        case = _case(truth, wear, state, bench.nominal_torque_nm * torque_f, m["draws"])
        singles.append(case)
        if case.loglik is not None:
            ll.append(case.loglik)
            hours.append(hours_per_record * i)
        window = ll[-TRACK_WINDOW:]
        grid = loglik_grid(bench.curve_at(0).depth_end_um)
        tracked.append(track(np.array(window), np.array(hours[-TRACK_WINDOW:]),
                             window_rate(bench.curve_at(0), np.array(window), grid), grid)
                       if len(ll) >= 3 else None)
    return singles, tracked


def perturbed_summary(cases: list[Perturbed], *, band_um: tuple[float, float] = (8.0, 12.0)) -> dict[str, float]:
    """The mismatch figures of a case set: within 25 % or 1 um, coverage, unexplained share, the
    median half-width over truths in ``band_um``."""
    band = [c.halfwidth_um for c in cases if band_um[0] <= c.truth_um <= band_um[1] and c.ci95_um is not None]
    return {
        "cases": len(cases),
        "within_25pct_or_1um": float(np.mean([c.within for c in cases])),
        "ci95_coverage": float(np.mean([c.covered for c in cases])),
        "unexplained": float(np.mean([c.state == "unexplained" for c in cases])),
        "median_halfwidth_8_12_um": float(np.median(band)) if band else float("nan"),
        "median_halfwidth_um": float(np.nanmedian([c.halfwidth_um for c in cases])) if any(c.ci95_um for c in cases) else float("nan"),
    }
