"""Accuracy figures of the wear estimate: the closed loop of tests/dsp, reported.

20 seeded cases with the twin on both sides, then 10 per model mismatch (the synthesis changed
against the twin with `simulate --set`), each with a baseline record at 0 um through the same path.

    .venv/bin/python benchmarks/bench_closed_loop.py
"""

from __future__ import annotations

import math
import sys
import tempfile

import numpy as np
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bands import bands_table  # noqa: E402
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


#: Imperfect gears of the second table: 5 % wear scatter, 1 um tooth position error,
#: 5 um run-out, each case's machine drawn from its path seed.
IMPERFECT = GearImperfections(wear_scatter_pct=5.0, pitch_error_um=1.0, runout_um=5.0)


def imperfect_table(n: int = 8) -> None:
    """The same seeded cases with ideal and with imperfect teeth (the target: within 5 points)."""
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
    """Records the twin cannot explain, alone (they are also part of --mismatch)."""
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
    """The continuous mismatch of the twin against the plant, the same model under load and speed,
    0 um records at another load, unexplained records and the tracked estimate."""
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
    """Each harmonic band's sensitivity (mean and RMS over the band of the change of log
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

def sensors_table(n: int = 20, seeds: tuple[int, ...] = (44, 45), duration_s: float = 15.0, spoilt_n: int = 4) -> None:
    """The continuous mismatch with 1, 2 and 3 sensor positions (tests/dsp/closed_loop_sensors.py),
    the correlation of the positions' own depth errors and what it leaves a combination of them,
    and the worn record's second channel replaced by white noise or clipped."""
    import os

    from tests.dsp.closed_loop_sensors import (MAX_TILT_DEG, POSITIONS, own_error_correlation, run_sensor_cases,
                                               sensor_summary)

    # the three positions' curve takes minutes: a GEARWATCH_CACHE_DIR that holds it is used
    cache = Path(os.environ.get("GEARWATCH_CACHE_DIR") or tempfile.mkdtemp(prefix="gearwatch-curves-"))
    t0, c0 = time.perf_counter(), time.process_time()
    def row(label: str, positions: str, f: dict, one: dict) -> str:
        return (f"| {label} | {positions} | {f['cases']} | {100 * f['within_25pct_or_1um']:.0f} % | "
                f"{100 * f['ci95_coverage']:.0f} % | {f['median_halfwidth_um']:.2f} | "
                f"{f['median_halfwidth_um'] / one['median_halfwidth_um']:.2f} | {f['depth_error_rms_um']:.2f} | "
                f"{100 * f['no_depth']:.0f} % |")

    rows, every = [], []
    for seed in seeds:
        cases = run_sensor_cases(n, cache, seed=seed, duration_s=duration_s)
        every += cases
        one = sensor_summary(cases, 1)
        rows += [row(f"seed set {seed}", f"{count} ({', '.join(POSITIONS[:count])})", sensor_summary(cases, count), one)
                 for count in (1, 2, 3)]
    one = sensor_summary(every, 1)
    rows += [row(f"**all {len(seeds)} sets**", str(count), sensor_summary(every, count), one) for count in (1, 2, 3)]
    r = own_error_correlation(every)
    errors = np.array([[d - c.truth_um for d in c.own_um] for c in every if all(d is not None for d in c.own_um)])
    rms = np.sqrt(np.mean(errors**2, axis=0))
    cov = np.cov(errors.T)
    best = [math.sqrt(1 / float(np.ones(k) @ np.linalg.inv(cov[:k, :k]) @ np.ones(k)) / cov[0, 0]) for k in (2, 3)]
    rho2, rho3 = r[0, 1], float(np.mean(r[np.triu_indices(3, 1)]))
    spoilt = []
    for how in ("noise", "clipped"):
        cases = run_sensor_cases(spoilt_n, cache, seed=43, counts=(1, 3), spoil={1: how}, duration_s=duration_s)
        out = sum(POSITIONS[1] in (c.estimates[3] or (0, 0, (), ()))[3] for c in cases)
        inside = sum(c.estimates[3] is not None and c.estimates[1] is not None
                     and c.estimates[1][1][0] <= c.estimates[3][0] <= c.estimates[1][1][1] for c in cases)
        spoilt.append(f"| {POSITIONS[1]} {'replaced by white noise' if how == 'noise' else 'clipped at 30 % of its peak'} | "
                      f"{len(cases)} | {out}/{len(cases)} | {inside}/{len(cases)} |")
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    lines = [
        "Command: `GEARWATCH_CACHE_DIR=<a cache dir> nice -n 10 .venv/bin/python benchmarks/bench_closed_loop.py --mismatch --sensors`",
        "",
        f"{n} cases per seed set on seed sets {', '.join(map(str, seeds))} (new: not looked at before this run; seed sets",
        f"40 and 41 were the ones the estimator was studied on), {duration_s:g} s records at 25.6 kHz, the continuous",
        "mismatch of `--mismatch` (every factor drawn per machine: torque, bearings, damping, friction, masses, viscosity,",
        "SNR 10-30 dB) at one speed step of the curve (record speed x0.991-0.995 with its 1 % drift). One dynamic",
        "solution per record gives every sensor's channel; each channel has its own transfer path and noise, each sensor",
        f"is tilted by up to {MAX_TILT_DEG:g} degrees off its nominal direction (the estimator is told the nominal position),",
        "and the model error is correlated between channels as one machine's dynamics make it. Each channel is",
        "calibrated on the same channel of a 0 um baseline at its own torque. The 1-position row is today's",
        "single-channel estimate of the same records. Targets with 2 or more positions: >= 90 % within 25 % (1 um",
        "below 4 um), >= 90 % coverage, median half-width <= 0.7 x the single-channel one.",
        "",
        "| seed set | positions | n | within 25 % or 1 um | 95 % interval covers | median half-width (um) | x single | "
        "depth error RMS (um) | no depth |",
        "|---|---|---|---|---|---|---|---|---|", *rows,
        "",
        f"What the positions share ({len(errors)} cases): each position's own estimate has a depth error RMS of "
        + ", ".join(f"{p} {e:.2f} um" for p, e in zip(POSITIONS, rms))
        + f"; the errors correlate {r[0, 1]:.2f} ({POSITIONS[0]}-{POSITIONS[1]}), {r[0, 2]:.2f} "
        f"({POSITIONS[0]}-{POSITIONS[2]}), {r[1, 2]:.2f} ({POSITIONS[1]}-{POSITIONS[2]}). Estimates of equal accuracy "
        f"correlated rho combine at best to sqrt((1 + rho) / 2) = {math.sqrt((1 + rho2) / 2):.2f} x one's standard "
        f"deviation with two and sqrt((1 + 2 rho) / 3) = {math.sqrt((1 + 2 * rho3) / 3):.2f} x with three; the best "
        f"weights for these very errors (chosen after the fact, out of any estimator's reach) give {best[0]:.2f} x "
        f"and {best[1]:.2f} x.",
        "",
        "A spoiled channel of the worn record (seed set 43, 3 positions): left out of the joint estimate, and the joint",
        "depth inside the single-channel (driven_y) interval:",
        "",
        "| channel | n | left out | joint depth in the single-channel interval |", "|---|---|---|---|", *spoilt,
        "", f"Run time {elapsed:.0f} s wall, {cpu:.0f} s CPU.",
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
        at = sys.argv.index("--cache") if "--cache" in sys.argv else None
        bands_table(None if at is None else Path(sys.argv[at + 1]))
    elif "--curve-cpu" in sys.argv[1:]:
        curve_cpu_table()
    else:
        main()
        imperfect_table()
        mismatch_table()
