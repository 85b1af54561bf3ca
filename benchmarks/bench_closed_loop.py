"""Accuracy figures of the wear estimate (issue "DSP"): the closed loop of tests/dsp, reported.

20 seeded cases with the twin on both sides, then 10 per model mismatch (the synthesis changed
against the twin with `simulate --set`), each with a baseline record at 0 um through the same path.

    .venv/bin/python benchmarks/bench_closed_loop.py
"""

from __future__ import annotations

import sys
import tempfile

import numpy as np
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402

from tests.dsp.closed_loop import run_cases, summary  # noqa: E402
from tests.dsp.test_closed_loop import MISMATCHES, OFF_GRID  # noqa: E402
from twin.imperfections import GearImperfections  # noqa: E402



def accuracy_table(first: str, rows: list[tuple[str, dict]]) -> list[str]:
    """The accuracy figures (:func:`tests.dsp.closed_loop.summary`), a row per case, as Markdown lines."""
    out = [f"| {first} | n | within 20 % or 1 um | within 35 % or 1 um | 95 % interval covers | median rel. error | "
           "max rel. error | median half-width (um) |", "|---|---|---|---|---|---|---|---|"]
    for name, f in rows:
        out.append(f"| {name} | {f['cases']} | {100 * f['within_20pct_or_1um']:.0f} % | {100 * f['within_35pct_or_1um']:.0f} % | "
                   f"{100 * f['ci95_coverage']:.0f} % | {100 * f['median_rel_error']:.1f} % | "
                   f"{100 * f['max_rel_error']:.1f} % | {f['median_ci_halfwidth_um']:.2f} |")
    return out

def main() -> None:
    cache = Path(tempfile.mkdtemp(prefix="gearwatch-curves-"))
    rows = []
    t0 = time.perf_counter()
    rows.append(("same model (twin on both sides)", summary(run_cases(20, cache))))
    for name, changes in {**MISMATCHES, **OFF_GRID}.items():
        tag = " (between/beyond the alternative twins)" if name in OFF_GRID else ""
        rows.append((name + tag, summary(run_cases(10, cache, seed=7, changes=changes))))
    elapsed = time.perf_counter() - t0
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_closed_loop.py`",
        "",
        "Records synthesised by the twin (30 s at 25.6 kHz, SNR 10-30 dB, 1 % speed drift, the 47/58 stage's mesh",
        "present, random overall gain and path seed), analysed against the twin curve after calibration on a 0 um",
        "baseline through the same path. Targets: same model, >= 90 % within 20 % (or 1 um) and >= 85 % coverage;",
        "mismatch, >= 80 % within 35 % or >= 80 % coverage.",
        "",
    ]
    lines += accuracy_table("case", rows)
    lines += ["", f"Run time {elapsed:.0f} s."]
    body = "\n".join(lines)
    write_section("DSP: wear estimate accuracy (bench_closed_loop.py)", body)
    print(body)


#: Imperfect gears of the second table (issue 16): 5 % wear scatter, 1 um tooth position error,
#: 5 um run-out, each case's machine drawn from its path seed.
IMPERFECT = GearImperfections(wear_scatter_pct=5.0, pitch_error_um=1.0, runout_um=5.0)


def imperfect_table(n: int = 8) -> None:
    """The same seeded cases with ideal and with imperfect teeth (issue 16: within 5 points)."""
    cache = Path(tempfile.mkdtemp(prefix="gearwatch-curves-"))
    t0 = time.perf_counter()
    rows = [("ideal teeth", summary(run_cases(n, cache))),
            ("imperfect teeth (5 % wear scatter, 1 um position error, 5 um run-out)",
             summary(run_cases(n, cache, imperfections=IMPERFECT)))]
    elapsed = time.perf_counter() - t0
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_closed_loop.py --imperfect`",
        "",
        f"The first {n} cases of the same-model row above (same seeds), synthesised once with identical teeth and",
        "once with imperfect gears (twin/imperfections.py; the response over the hunting period), baseline and",
        "worn record on the same machine. Target: each figure within 5 points of the ideal-teeth row.",
        "",
    ]
    lines += accuracy_table("teeth", rows)
    lines += ["", f"Run time {elapsed:.0f} s."]
    body = "\n".join(lines)
    write_section("DSP: wear estimate with imperfect gears (bench_closed_loop.py --imperfect)", body)
    print(body)


def _unexplained_cases(cache: Path) -> list[str]:
    """Records the twin cannot explain: a worn record's harmonics 9-16 x5, and white noise shaped to
    the baseline's spectrum (its amplitude spectrum with random phases, the tacho kept)."""
    from dataclasses import replace

    from dsp.analysis import measure
    from tests.dsp.closed_loop import _Bench

    bench = _Bench(cache)
    rng = np.random.default_rng([17, 99])
    out = []
    for i in range(5):
        m = bench.machine(rng, {}, None)
        cal = bench.calibration(bench.measure(m, 0.0, 1.0, 1.0, 60_000 + i))
        worn = bench.measure(m, float(rng.uniform(2.0, 15.0)), 1.0, 1.0, 61_000 + i)
        amp = worn.harmonics.amplitude.copy()
        amp[8:16] *= 5.0
        band = bench.estimate(_with_amplitude(worn, amp), cal, None)
        out.append(f"| band x5, case {i} | {band[1].state} ({band[1].reason_code}) | {band[0].gof_p_value:.1e} |")
    for i in range(5):
        m = bench.machine(rng, {}, None)
        cal = bench.calibration(bench.measure(m, 0.0, 1.0, 1.0, 62_000 + i))
        rec = bench.recording(m, 0.0, 1.0, 1.0, 63_000 + i)
        x = rec.vibration_signal
        spectrum = np.fft.rfft(x)
        noise = np.fft.irfft(np.abs(spectrum) * np.exp(2j * np.pi * rng.random(spectrum.size)), n=x.size)
        channels = list(rec.channels)
        channels[rec.vibration] = replace(channels[rec.vibration], data=noise)
        shaped = measure(replace(rec, channels=tuple(channels)), bench.options)
        wear, state, _ = bench.estimate(shaped, cal, None) if shaped.mesh_found else (None, None, None)
        out.append(f"| white noise shaped to the baseline's spectrum, case {i} | "
                   + (f"{state.state} ({state.reason_code}) | {wear.gof_p_value:.1e} |" if state is not None
                      else "no mesh found (no depth) | - |"))
    return out


def unexplained_table() -> None:
    """Issue 17: records the twin cannot explain, alone (they are also part of --mismatch)."""
    cache = Path(tempfile.mkdtemp(prefix="gearwatch-curves-"))
    t0 = time.perf_counter()
    rows = _unexplained_cases(cache)
    lines = ["Command: `.venv/bin/python benchmarks/bench_closed_loop.py --unexplained`", "",
             "Records the twin cannot explain, on machines drawn as in --mismatch's continuous mismatch at the nominal",
             "load and speed, calibrated on a 0 um baseline: a worn record (2-15 um) with harmonics 9-16 multiplied",
             "by 5, and white noise with the amplitude spectrum of a 0 um record of the machine (random phases; its",
             "tacho kept). Target: no depth, `unexplained` (goodness of fit against its reference, dsp/wear.py).", "",
             "| record | state | p-value |", "|---|---|---|", *rows, "", f"Run time {time.perf_counter() - t0:.0f} s."]
    body = "\n".join(lines)
    write_section("DSP: records the twin cannot explain (bench_closed_loop.py --unexplained)", body)
    print(body)


def _with_amplitude(m, amp):
    from dataclasses import replace

    return replace(m, harmonics=replace(m.harmonics, amplitude=amp))


def mismatch_table() -> None:
    """Issue 17: the continuous mismatch, the same model under load and speed, 0 um records at
    another load, unexplained records and the tracked estimate."""
    from tests.dsp.closed_loop import SAME_MODEL, perturbed_summary, run_perturbed, run_tracked

    cache = Path(tempfile.mkdtemp(prefix="gearwatch-curves-"))
    t0 = time.perf_counter()
    n = 40
    rows = []
    for label, kwargs in [("continuous mismatch, seed set 17", {"seed": 17}),
                          ("continuous mismatch, seed set 18", {"seed": 18}),
                          ("continuous mismatch, torque given (5 %), seed set 17", {"seed": 17, "torque_given": True}),
                          ("same model, load +-25 % and speed +-3 %, seed set 17", {"seed": 17, "ranges": SAME_MODEL}),
                          ("same model, load +-25 % and speed +-3 %, seed set 18", {"seed": 18, "ranges": SAME_MODEL})]:
        rows.append((label, perturbed_summary(run_perturbed(n, cache, **kwargs))))
    def zero_ok(cases) -> int:
        return sum(c.ci95_um is not None and c.ci95_um[0] <= 0.0 and c.ci95_um[1] <= 2.0 for c in cases)

    zero = {(seed, same): zero_ok(run_perturbed(20, cache, seed=seed, ranges=SAME_MODEL if same else None, depth_um=(0.0, 0.0)))
            for seed in (19, 21) for same in (True, False)}
    track_rows = []
    for label, seeds, kwargs in [("same model", range(5), {}),
                                 ("friction x1.5 (a common mismatch)", [5], {"fixed_changes": {"friction_coefficient": 1.5}}),
                                 ("stopped for 10 records, then 0.3 um a record", [6], {"stopped_records": 10, "um_per_record": 0.3}),
                                 ("standing still at 6 um", [7], {"start_um": 6.0, "um_per_record": 0.0})]:
        for seed in seeds:
            singles, tracked = run_tracked(20, cache, seed=seed, **kwargs)
            pairs = [(c, t) for c, t in zip(singles, tracked) if t is not None and c.ci95_um is not None]
            single_hw = float(np.median([c.halfwidth_um for c, _ in pairs]))
            track_hw = float(np.median([(t.ci95_um[1] - t.ci95_um[0]) / 2 for _, t in pairs]))
            cover = float(np.mean([t.ci95_um[0] <= c.truth_um <= t.ci95_um[1] for c, t in pairs]))
            single_cover = float(np.mean([c.covered for c, _ in pairs]))
            track_rows.append(f"| {label}, run {seed} | {len(pairs)} | {single_hw:.2f} | {track_hw:.2f} | "
                              f"{track_hw / single_hw:.2f} | {100 * single_cover:.0f} % | {100 * cover:.0f} % |")
    unexplained = _unexplained_cases(cache)
    elapsed = time.perf_counter() - t0
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_closed_loop.py --mismatch`",
        "",
        f"{n} seeded cases per row (tests/dsp/closed_loop.py `run_perturbed`), 30 s at 25.6 kHz, 1 % speed drift, the",
        "47/58 mesh present, a transfer path smooth in frequency with three resonances drawn per case",
        "(twin/synthesis.py `transfer_path`), a baseline at 0 um at its own torque (x0.9-1.1, not told to the fit).",
        "Continuous mismatch, all at once: record torque x0.75-1.25, speed x0.97-1.03, bearing stiffness x0.6-1.5,",
        "mesh damping x0.5-2, friction x0.5-2, driver and driven mass (and inertia) x0.85-1.15, lubricant viscosity",
        "x0.7-1.3, SNR 10-30 dB. The record's torque is fitted unless the row says it is given. Targets: >= 85 %",
        "within 25 % (or 1 um) and >= 85 % coverage (unexplained counts as a miss), unexplained <= 5 % of same-model",
        "cases, median half-width <= 3 um for truths of 8-12 um.",
        "",
        "| case | n | within 25 % or 1 um | 95 % interval covers | unexplained | median half-width, truth 8-12 um (um) | median half-width (um) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, f in rows:
        lines.append(f"| {label} | {f['cases']} | {100 * f['within_25pct_or_1um']:.0f} % | {100 * f['ci95_coverage']:.0f} % | "
                     f"{100 * f['unexplained']:.0f} % | {f['median_halfwidth_8_12_um']:.2f} | {f['median_halfwidth_um']:.2f} |")
    lines += ["", "Records at 0 um with another torque than the baseline's (20 each): the interval contains 0 with its upper "
              f"end <= 2 um in {zero[19, True]}/20 and {zero[21, True]}/20 (seed sets 19 and 21; same model, load and speed "
              f"varied; target >= 90 %) and {zero[19, False]}/20 and {zero[21, False]}/20 (continuous mismatch).",
              "",
              "Tracked estimate (dsp.wear.track with service/analysis/tracking.py's rate bound and window; 20 records a",
              "day apart, wear 5 -> 7.85 um unless the row says otherwise, each record at its own torque x0.75-1.25 and",
              "speed x0.97-1.03, the hours wall-clock; medians over the records with a tracked estimate). Target: tracked",
              "half-width <= 0.7 x the single-record one, covering the truth in >= 90 %.",
              "",
              "| run | records | single half-width (um) | tracked half-width (um) | ratio | single covers | tracked covers |",
              "|---|---|---|---|---|---|---|", *track_rows,
              "",
              "Records the twin cannot explain (goodness of fit against its reference distribution, dsp/wear.py):",
              "",
              "| record | state | p-value |", "|---|---|---|", *unexplained,
              "", f"Run time {elapsed:.0f} s."]
    body = "\n".join(lines)
    write_section("DSP: wear estimate under load, speed and model mismatch (bench_closed_loop.py --mismatch)", body)
    print(body)


#: Harmonic bands of the sensitivity table (1-based, inclusive): 57 harmonics at 25.6 kHz for stage 1.
BANDS = ((1, 4), (5, 8), (9, 16), (17, 32), (33, 57))


def sensitivity_table() -> None:
    """Issue 17: each harmonic band's sensitivity (mean and RMS over the band of the change of log
    amplitude) to wear, torque, speed, the transfer path and the alternative twins' parameters."""
    from service.analysis.pipeline import analysis_curve
    from service.analysis.twin_views import context_for, resolve
    from twin.synthesis import transfer_path

    cache = Path(tempfile.mkdtemp(prefix="gearwatch-curves-"))
    ctx = resolve("paper-gb2-stage1")
    curve = analysis_curve(ctx, cache)[0]
    faster = analysis_curve(context_for(ctx.gearbox, "paper-gb2-stage1", speed_rpm=ctx.op.speed_rpm * 1.01), cache)[0]
    k = 57
    t = curve.nominal_torque_nm
    la = lambda c, d, torque=None: np.log(c.at(d, torque)[:k])  # noqa: E731
    rows = {"wear 0 -> 10 um": la(curve, 10.0) - la(curve, 0.0),
            "torque +10 % (at 10 um)": la(curve, 10.0, 1.1 * t) - la(curve, 10.0, t),
            "torque +10 %, its effect on the wear signature": (la(curve, 10.0, 1.1 * t) - la(curve, 0.0, 1.1 * t))
            - (la(curve, 10.0, t) - la(curve, 0.0, t)),
            "speed +1 % (the twin's resonances against the mesh, at 10 um)": la(faster, 10.0) - la(curve, 10.0)}
    mesh_hz = curve.mesh_hz
    f = np.arange(1, k + 1) * mesh_hz
    path = np.array([np.log(np.abs(transfer_path(f * 1.03, s)) / np.abs(transfer_path(f, s))) for s in range(20)])
    rows["path read 3 % higher in frequency (20 paths, RMS)"] = np.sqrt(np.mean(path**2, axis=0))
    for j, label in enumerate(curve.alternative_labels):
        alt = np.log(np.asarray(curve.alternatives)[j, :k])
        d10 = int(np.searchsorted(curve.depth_um, 10.0))
        rows[f"{label}: on the wear signature"] = (alt[:, d10] - alt[:, 0]) - (la(curve, 10.0) - la(curve, 0.0))
    head = "| change | " + " | ".join(f"h{a}-{b}" for a, b in BANDS) + " |"
    lines = ["Command: `.venv/bin/python benchmarks/bench_closed_loop.py --sensitivity`", "",
             "Paper GB2 stage 1, the analysis curve (nominal speed and torque); per band of mesh harmonics the mean and",
             "(in brackets) the RMS over the band of the change of log amplitude (0.10 = about 10 %). 'On the wear",
             "signature': how the change alters log A(10 um) - log A(0 um), what a calibrated fit reads as wear.", "",
             head, "|---|" + "---|" * len(BANDS)]
    for label, v in rows.items():
        cells = [f"{np.mean(v[a - 1:b]):+.3f} ({np.sqrt(np.mean(v[a - 1:b] ** 2)):.3f})" for a, b in BANDS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    body = "\n".join(lines)
    write_section("DSP: sensitivity of the harmonic bands (bench_closed_loop.py --sensitivity)", body)
    print(body)



# -- bands, past the limit -------------------------------------------------------------------------
#: Wear limit and thresholds of the bands benchmark (the service's defaults).
LIMIT_UM = 20.0
#: Cut-offs tried for GEARWATCH_STATE_MIN_PROBABILITY on the tuning seed set.
CUTOFFS = (0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9)


def _recorder(bench, m: dict, depths_um, duration_s: float = 10.0):
    """Full synthetic records of machine ``m`` at any of ``depths_um`` (and 0), its wear states made
    once (:func:`service.analysis.twin_views.simulate_record` with a made state), measured:
    ``record(depth, speed factor, torque factor, noise seed, snr_db=None)``."""
    from dsp.analysis import measure
    from dsp.recording import Channel, build_recording
    from service.analysis.twin_views import context_for, simulate_record
    from twin.curves import wear_states
    from twin.synthesis import SynthesisSpec

    box = m["box"]
    ref = context_for(box, "truth")
    depths = sorted({0.0, *[float(d) for d in depths_um]})
    states = dict(zip(depths, wear_states(ref.geometry, ref.pair, ref.reference_op, box.lubricant,
                                          depths_m=[d * 1e-6 for d in depths])))

    def record(depth: float, s_f: float, t_f: float, noise_seed: int, snr_db: float | None = None):
        ctx = context_for(box, "truth", speed_rpm=bench.ctx.op.speed_rpm * s_f, torque_nm=bench.nominal_torque_nm * t_f)
        spec = SynthesisSpec(duration_s=duration_s, fs_hz=bench.fs_hz, snr_db=m["draws"]["snr_db"] if snr_db is None else snr_db,
                             gain=m["gain"], path_seed=m["path_seed"], seed=noise_seed, speed_drift_pct=1.0,
                             other_mesh_orders=bench.others)
        r = simulate_record(ctx, hours=None, depth_um=None, synthesis=spec, changes=m["changes"],
                            state=states[float(depth)]).record
        rec = build_recording(r.fs_hz, [Channel("vibration", r.vibration.astype(float)),
                                        Channel("tacho", r.tacho.astype(float))])
        return measure(rec, bench.options)

    return record


def _machine_records(bench, m: dict, depths_um, seed: int, speed_f: float = 1.0, torque_f: float = 1.0,
                     baseline_torque_f: float = 1.0):
    """A machine's baseline at 0 um and its full records at ``depths_um``, each estimated as the
    service does: (truth, wear, state) per record."""
    record = _recorder(bench, m, depths_um)
    cal = bench.calibration(record(0.0, 1.0, baseline_torque_f, 70_000 + seed))
    out = []
    for i, d in enumerate(depths_um):
        wear, state, _ = bench.estimate(record(float(d), speed_f, torque_f, 71_000 + 100 * seed + i), cal, None)
        out.append((float(d), wear, state))
    return out


#: Depth nodes (um) of the calibration cases' harmonics (each machine's full records there).
CALIBRATION_NODES_UM = tuple(np.arange(0.0, 28.01, 4.0))


def _interpolated_records(bench, m: dict, truths_um, seed: int, speed_f: float, torque_f: float,
                          baseline_torque_f: float, rng: np.random.Generator):
    """The cheap cases of one machine: a full baseline record at 0 um calibrates it; each truth's
    mesh harmonics are the machine's own, log-interpolated between its noise-free full records at
    :data:`CALIBRATION_NODES_UM` (at the record's load and speed), plus complex Gaussian noise at the
    standard errors its noisy records there measured (interpolated alike): the same model, mismatch,
    path and noise level as full records, without a synthesis per case."""
    from dataclasses import replace

    record = _recorder(bench, m, CALIBRATION_NODES_UM)
    cal = bench.calibration(record(0.0, 1.0, baseline_torque_f, 72_000 + seed))
    clean, noisy = [], []
    for i, d in enumerate(CALIBRATION_NODES_UM):
        clean.append(record(d, speed_f, torque_f, 73_000 + 100 * seed + i, snr_db=200.0))
        noisy.append(record(d, speed_f, torque_f, 74_000 + 100 * seed + i).harmonics.stderr)
    k = min(min(c.harmonics.amplitude.size for c in clean), min(e.size for e in noisy))
    log_a = np.log(np.array([c.harmonics.amplitude[:k] for c in clean]))
    log_e = np.log(np.array([e[:k] for e in noisy]))
    nodes = np.asarray(CALIBRATION_NODES_UM)
    out = []
    for t in truths_um:
        a = np.exp([np.interp(t, nodes, log_a[:, j]) for j in range(k)])
        e = np.exp([np.interp(t, nodes, log_e[:, j]) for j in range(k)])
        z = (rng.standard_normal(k) + 1j * rng.standard_normal(k)) / np.sqrt(2)
        h = clean[0].harmonics
        worn = replace(clean[0], harmonics=replace(h, amplitude=np.abs(a + e * z), stderr=e))
        wear, state, _ = bench.estimate(worn, cal, None)
        out.append((float(t), wear, state))
    return out


def _named(truth: float, state: str) -> bool:
    from dsp.wear import DEFAULT_THRESHOLDS_UM, classify

    return classify(truth, DEFAULT_THRESHOLDS_UM) == state


def _at_cutoff(cases, cutoff: float) -> tuple[int, int, int]:
    """(records, uninformative, named band true among the rest) at a cut-off, over cases with a depth."""
    stated = [(t, w) for t, w, s in cases if s.reason_code is None]
    unin = [w.bands.state_probability < cutoff for _, w in stated]
    right = sum(_named(t, w.bands.state) for (t, w), u in zip(stated, unin) if not u)
    return len(cases), int(sum(unin)), int(right)


def _limit_hours(curve) -> float:
    return float(np.interp(LIMIT_UM, curve.depth_um, curve.hours))


def _runs_to_limit(bench, seed_set: int, runs: int, records: int = 9, share: float = 0.97):
    """``runs`` runs of the paper's gearbox (the twin, as `gearwatch simulate`: nominal load and
    speed, a random path and gain, SNR 20 dB), each ``records`` records evenly spaced in operating
    hours from 0 h to ``share`` of the hours the twin takes to the wear limit."""
    curve = bench.curve_at(0)
    hours = np.linspace(0.0, share * _limit_hours(curve), records)
    depths = np.interp(hours, curve.hours, curve.depth_um)
    rng = np.random.default_rng([seed_set, 35])
    cases = []
    for r in range(runs):
        m = bench.machine(rng, {}, None)
        cases += _machine_records(bench, m, depths, 1000 * seed_set + r)
    return cases


def _runs_past_limit(bench, seed_set: int, runs: int, records: int = 9):
    """Runs of the paper's gearbox from 0 to 1.3 x the limit (evenly in depth), as `gearwatch
    simulate --depth-um`, baseline at 0 um."""
    rng = np.random.default_rng([seed_set, 36])
    cases = []
    for r in range(runs):
        m = bench.machine(rng, {}, None)
        cases += _machine_records(bench, m, np.linspace(0.0, 1.3 * LIMIT_UM, records), 1000 * seed_set + r)
    return cases


def _calibration_cases(bench, seed_set: int, machines: int, per_machine: int):
    """Truths uniform over 0 to 1.3 x the limit on machines with the continuous mismatch of
    --mismatch (every factor drawn per machine, the record's own load and speed per machine)."""
    from tests.dsp.closed_loop import PERTURBATION

    rng = np.random.default_rng([seed_set, 37])
    cases = []
    for r in range(machines):
        m = bench.machine(rng, dict(PERTURBATION), None)
        d = m["draws"]
        truths = rng.uniform(0.0, 1.3 * LIMIT_UM, per_machine)
        cases += _interpolated_records(bench, m, truths, 1000 * seed_set + r, d["speed"], d["record_torque"],
                                       d["baseline_torque"], rng)
    return cases


def _calibration_table(cases) -> tuple[list[str], int, int]:
    """Per 0.1 bin of the named band's probability: cases, share where it is true, its 95 %
    binomial interval (Clopper-Pearson around the bin's mean probability) and whether it holds."""
    from scipy import stats

    stated = [(t, w) for t, w, s in cases if s.reason_code is None]
    p = np.array([w.bands.state_probability for _, w in stated])
    hit = np.array([_named(t, w.bands.state) for t, w in stated])
    rows, judged, held = [], 0, 0
    for lo in np.arange(0.2, 1.0, 0.1):
        inside = (p >= lo - 1e-12) & (p < lo + 0.1 - 1e-12) if lo < 0.9 else (p >= lo - 1e-12)
        n = int(inside.sum())
        if n == 0:
            continue
        k = int(hit[inside].sum())
        mean_p = float(p[inside].mean())
        lo_k, hi_k = stats.binom.ppf(0.025, n, mean_p), stats.binom.ppf(0.975, n, mean_p)
        ok = lo_k <= k <= hi_k
        if n >= 50:
            judged += 1
            held += ok
        rows.append(f"| {lo:.1f}-{lo + 0.1:.1f} | {n} | {mean_p:.3f} | {k / n:.3f} | {lo_k / n:.3f}-{hi_k / n:.3f} | "
                    f"{('yes' if ok else 'NO') if n >= 50 else '(fewer than 50)'} |")
    return rows, judged, held


def bands_table() -> None:
    """Band probabilities and the worn end: the cut-off chosen on one seed set, checked on others;
    the calibration of the named band's probability; the acceptance runs past the limit."""
    from dsp.wear import STATE_MIN_PROBABILITY
    from tests.dsp.closed_loop import _Bench

    cache = Path(tempfile.mkdtemp(prefix="gearwatch-curves-"))
    bench = _Bench(cache)
    t0 = time.perf_counter()
    tune = _runs_to_limit(bench, 23, 4)
    tune_rows = []
    chosen = None
    for c in CUTOFFS:
        n, unin, right = _at_cutoff(tune, c)
        # one record in nine uninformative at most, with one record to spare for other seeds
        ok = (unin + 1) * 9 <= n and right >= 0.9 * (n - unin)
        if ok:
            chosen = c
        tune_rows.append(f"| {c:.2f} | {n} | {unin} | {right}/{n - unin} | {'yes' if ok else 'no'} |")
    used = STATE_MIN_PROBABILITY if chosen is None else chosen
    check = _runs_to_limit(bench, 24, 5)
    n, unin, right = _at_cutoff(check, used)
    past = _runs_past_limit(bench, 25, 5)
    stated = [(t, w, s) for t, w, s in past if s.reason_code is None]
    covered = sum(w.ci95_um[0] <= t <= w.ci95_um[1] for t, w, _ in stated)
    deep = [(t, w, s) for t, w, s in past if t >= LIMIT_UM + 3.0]
    deep_ok = sum(s.reason_code is None and w.depth_um > LIMIT_UM and s.state == "severe" and w.bands.p_over_limit >= 0.5
                  for t, w, s in deep)
    t1 = time.perf_counter()
    cal = _calibration_cases(bench, 26, 15, 40)
    cal_rows, judged, held = _calibration_table(cal)
    t2 = time.perf_counter()
    past_rows = [f"| {t:.2f} | {w.depth_um:.2f} [{w.ci95_um[0]:.2f}, {w.ci95_um[1]:.2f}] | {s.state} | "
                 f"{w.bands.p_over_limit:.3f} | {'yes' if w.beyond_curve else 'no'} |" if s.reason_code is None else
                 f"| {t:.2f} | - | {s.state} ({s.reason_code}) | - | - |" for t, w, s in past if t >= LIMIT_UM - 2]
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_closed_loop.py --bands`",
        "",
        "Full synthetic records (10 s at 25.6 kHz, 1 % speed drift, the 47/58 mesh present, a random path and gain;",
        "each machine's wear states made once and shared by its records), a baseline at 0 um each machine, estimated",
        "as the service does (the curve at the record's speed snapped to 1 %, torque fitted), wear limit 20 um,",
        "thresholds 5/10/20 um. The state is the most probable band unless its probability is below the cut-off.",
        "",
        f"Cut-off chosen on seed set 23 (4 runs of the paper's gearbox, as `gearwatch simulate`: 9 records each, evenly",
        f"in operating hours from 0 h to 97 % of the twin's hours to the limit): the largest (the fewest bands named on",
        f"a weak probability) with the named band true in >= 90 % of the rest and at most one record in nine",
        f"uninformative with one record to spare. Chosen: {chosen}; in use",
        f"(dsp.wear.STATE_MIN_PROBABILITY, GEARWATCH_STATE_MIN_PROBABILITY): {STATE_MIN_PROBABILITY}.",
        "",
        "| cut-off | records | uninformative | named band true | meets both (one to spare) |", "|---|---|---|---|---|", *tune_rows,
        "",
        f"Check on seed set 24 (5 runs as above) at {used}: {n} records, {unin} uninformative "
        f"(target <= {n / 9:.1f}), named band true in {right}/{n - unin} = {100 * right / max(n - unin, 1):.0f} % of the rest "
        "(target >= 90 %).",
        "",
        f"Past the limit, seed set 25 (5 runs of the paper's gearbox, 9 records each evenly 0 to 1.3 x the limit = 26 um,",
        f"baseline at 0 um): {len(past)} records, {len(stated)} with a depth; the 95 % interval covers the truth in "
        f"{covered}/{len(past)} = {100 * covered / len(past):.0f} % (target >= 90 %); of the {len(deep)} records >= 3 um past "
        f"the limit, {deep_ok} have depth > limit, `severe` and p_over_limit >= 0.5 (target: all). Records near and past the limit:",
        "",
        "| truth (um) | depth [95 %] (um) | state | p_over_limit | beyond_curve |", "|---|---|---|---|---|", *past_rows,
        "",
        f"Run time of the above {t1 - t0:.0f} s.",
        "",
        f"Calibration, seed set 26: {len(cal)} cases on 15 machines with the continuous mismatch of --mismatch (each",
        "factor drawn per machine, its records at its own load and speed), truths uniform over 0 to 1.3 x the limit.",
        "A full record per case costs ~2.5 s of CPU (worn stiffness, dynamics, synthesis); the cases are made the",
        "cheapest honest way: each machine calibrated on a full 0 um record; each case's harmonics the machine's own,",
        "interpolated in log amplitude between its noise-free full records every 4 um from 0 to 28 um (at the case's",
        "load and speed), with complex Gaussian noise at the standard errors its noisy records there measured.",
        "Per bin of the named (most probable) band's probability: the share of cases where it is the true band against",
        "the 95 % binomial interval of the bin's mean probability (bins of >= 50 cases are judged). "
        f"{held} of {judged} judged bins hold.",
        "",
        "| probability | cases | mean probability | share true | 95 % interval | inside |", "|---|---|---|---|---|---|",
        *cal_rows, "", f"Run time of the calibration {t2 - t1:.0f} s.",
    ]
    body = "\n".join(lines)
    write_section("DSP: wear bands and their probabilities, past the limit (bench_closed_loop.py --bands)", body)
    print(body)


def curve_cpu_table() -> None:
    """The analysis curve's build CPU (paper GB2 stage 1) with the states to 20 um (what it held
    before it reached past the limit: a 13 um limit asks no more) and to 1.5 x the 20 um limit."""
    from dataclasses import replace

    from service.analysis.pipeline import analysis_curve, analysis_depths_um
    from service.analysis.twin_views import resolve

    ctx = resolve("paper-gb2-stage1")
    rows = []
    for label, limit in (("states 0-20 um (before; a 13 um limit)", 13.0), ("states 0-30 um (the 20 um limit)", 20.0)):
        t = time.process_time()
        w = time.perf_counter()
        curve = analysis_curve(replace(ctx, wear_limit_um=limit), None)[0]
        rows.append(f"| {label} | {len(analysis_depths_um(limit))} | {curve.depth_end_um:g} | {curve.end_reason} | "
                    f"{time.process_time() - t:.1f} | {time.perf_counter() - w:.1f} |")
    lines = ["Command: `.venv/bin/python benchmarks/bench_closed_loop.py --curve-cpu`", "",
             "The analysis curve of the paper's stage 1 (64 harmonics, 9 torque nodes, 6 alternative twins), built",
             "without a cache, one after the other in the same process; CPU is the process's (all threads), the",
             "machine shared with other work (wall time shows how much).", "",
             "| curve | states | depth end (um) | end reason | CPU (s) | wall (s) |", "|---|---|---|---|---|---|", *rows]
    body = "\n".join(lines)
    write_section("DSP: the analysis curve past the wear limit, its build CPU (bench_closed_loop.py --curve-cpu)", body)
    print(body)

def sensors_table(n: int = 12, seeds: tuple[int, ...] = (40, 41), duration_s: float = 15.0, spoilt_n: int = 4) -> None:
    """The continuous mismatch with 1, 2 and 3 sensor positions (tests/dsp/closed_loop_sensors.py),
    and the worn record's second channel replaced by white noise or clipped."""
    import os

    from tests.dsp.closed_loop_sensors import MAX_TILT_DEG, POSITIONS, run_sensor_cases, sensor_summary

    # the three positions' curve takes minutes: a GEARWATCH_CACHE_DIR that holds it is used
    cache = Path(os.environ.get("GEARWATCH_CACHE_DIR") or tempfile.mkdtemp(prefix="gearwatch-curves-"))
    t0 = time.perf_counter()
    rows = []
    for seed in seeds:
        cases = run_sensor_cases(n, cache, seed=seed, duration_s=duration_s)
        one = sensor_summary(cases, 1)
        for count in (1, 2, 3):
            f = sensor_summary(cases, count)
            rows.append(f"| seed set {seed} | {count} ({', '.join(POSITIONS[:count])}) | {f['cases']} | "
                        f"{100 * f['within_25pct_or_1um']:.0f} % | {100 * f['ci95_coverage']:.0f} % | "
                        f"{f['median_halfwidth_um']:.2f} | {f['median_halfwidth_um'] / one['median_halfwidth_um']:.2f} | "
                        f"{100 * f['no_depth']:.0f} % |")
    spoilt = []
    for how in ("noise", "clipped"):
        cases = run_sensor_cases(spoilt_n, cache, seed=43, counts=(1, 3), spoil={1: how}, duration_s=duration_s)
        out = sum(POSITIONS[1] in (c.estimates[3] or (0, 0, (), ()))[3] for c in cases)
        inside = sum(c.estimates[3] is not None and c.estimates[1] is not None
                     and c.estimates[1][1][0] <= c.estimates[3][0] <= c.estimates[1][1][1] for c in cases)
        spoilt.append(f"| {POSITIONS[1]} {'replaced by white noise' if how == 'noise' else 'clipped at 30 % of its peak'} | "
                      f"{len(cases)} | {out}/{len(cases)} | {inside}/{len(cases)} |")
    elapsed = time.perf_counter() - t0
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_closed_loop.py --mismatch --sensors`",
        "",
        f"{n} cases per seed set (new seed sets, not tuned on; {duration_s:g} s records at 25.6 kHz, the machine's two",
        "cores shared with other work kept the run short), the continuous mismatch of `--mismatch` (every factor",
        "drawn per machine: torque, bearings, damping, friction, masses, viscosity, SNR 10-30 dB) at one speed step of",
        "the curve (record speed x0.991-0.995 with its 1 % drift). One dynamic solution per record gives every",
        f"sensor's channel; each channel has its own transfer path and noise, each sensor is tilted by up to {MAX_TILT_DEG:g}",
        "degrees off its nominal direction (the estimator is told the nominal position), and the model error is",
        "correlated between channels as one machine's dynamics make it. Each channel is calibrated on the same channel",
        "of a 0 um baseline at its own torque. The 1-position row is today's single-channel estimate of the same records.",
        "Targets with 2 or more positions: >= 90 % within 25 % (1 um below 4 um), >= 90 % coverage, median half-width",
        "<= 0.7 x the single-channel one.",
        "",
        "| seed set | positions | n | within 25 % or 1 um | 95 % interval covers | median half-width (um) | x single | no depth |",
        "|---|---|---|---|---|---|---|---|", *rows,
        "",
        "A spoiled channel of the worn record (seed set 43, 3 positions): left out of the joint estimate, and the joint",
        "depth inside the single-channel (driven_y) interval:",
        "",
        "| channel | n | left out | joint depth in the single-channel interval |", "|---|---|---|---|", *spoilt,
        "", f"Run time {elapsed:.0f} s.",
    ]
    body = "\n".join(lines)
    write_section("DSP: wear from every sensor (bench_closed_loop.py --mismatch --sensors)", body)
    print(body)


if __name__ == "__main__":
    if "--imperfect" in sys.argv[1:]:
        imperfect_table()
    elif "--mismatch" in sys.argv[1:] and "--sensors" in sys.argv[1:]:
        sensors_table()
    elif "--mismatch" in sys.argv[1:]:
        mismatch_table()
    elif "--sensitivity" in sys.argv[1:]:
        sensitivity_table()
    elif "--unexplained" in sys.argv[1:]:
        unexplained_table()
    elif "--bands" in sys.argv[1:]:
        bands_table()
    elif "--curve-cpu" in sys.argv[1:]:
        curve_cpu_table()
    else:
        main()
        imperfect_table()
        mismatch_table()
