"""The closed loop shared by the acceptance test and the benchmark that reports its figures:
records synthesised by the twin at known wear, through a random transfer path, analysed by the DSP
against the twin curve after calibration on a baseline through the same path."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dsp.analysis import AnalysisOptions, measure
from dsp.recording import Channel, build_recording
from dsp.wear import calibrate, estimate_wear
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
        cal = calibrate([(base.harmonics.amplitude, base.harmonics.stderr)], curve, 0.0)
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
