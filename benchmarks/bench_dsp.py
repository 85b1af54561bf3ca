"""Benchmark: the analysis pipeline on a 30 s, 25.6 kHz record with vibration and tacho.

Timed in-process (interpreter start and imports excluded, the twin curve already cached): read the
WAV or NPY file, speed from the tacho, angular resampling and TSA, spectra, indicators, mesh
detection, the wear match. Baseline, in the same run: one numpy.fft.rfft of the vibration channel
(float64). Also: CSV parsing throughput of the same record, and the pipeline's peak traced memory
above the interpreter's baseline against the record's float64 size (both channels).

    .venv/bin/python benchmarks/bench_dsp.py
    .venv/bin/python benchmarks/bench_dsp.py --profile [--before ../main] [--rounds N]

``--profile``: where the time of the tacho-less pipeline goes on the same record (cProfile, in-process,
the curve cached), and with ``--before TREE`` the same split of another checkout's dsp (a child process
with that tree first on PYTHONPATH) in the same run, for a before/after table; ``--rounds``: how
many times each tree is run, alternating (2 by default; the best round of each is kept).
"""

from __future__ import annotations

import cProfile
import json
import os
import pstats
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import best_of, write_section  # noqa: E402

from dsp.analysis import AnalysisOptions, analyze  # noqa: E402
from dsp.wear import BaselineHarmonics, calibrate  # noqa: E402
from service.ingest.readers import read_bytes, read_record  # noqa: E402
from service.analysis.pipeline import analysis_curve  # noqa: E402
from service.analysis.synthetic_files import write_record  # noqa: E402
from service.analysis.twin_views import resolve, simulate_record  # noqa: E402
from twin.synthesis import SynthesisSpec  # noqa: E402

DURATION, FS = 30.0, 25600.0



#: The steps of the tacho-less pipeline as cProfile names them ((module file, function) pairs; a
#: step's time is its cumulative time). The ramp walk was ``_along_ramps`` before ``_Ramps.best``, the
#: segment spectra ``speedsearch._segment_spectra`` before ``linespectra.segment_spectra``, ``Ramps.best``
#: in ``rampwalk`` since it left ``speedsearch``.
STEPS = [
    ("the whole pipeline (analyze)", [("dsp/analysis.py", "analyze")]),
    ("speed from the vibration (search + tracking)", [("dsp/speed.py", "speed_from_vibration")]),
    ("  search_speed", [("dsp/speedsearch.py", "search_speed")]),
    ("    segment spectra (Hann windows, one rfft each)", [("dsp/speedsearch.py", "_segment_spectra"),
                                                          ("dsp/linespectra.py", "segment_spectra")]),
    ("    comb sums of every candidate (_scores)", [("dsp/speedsearch.py", "_scores")]),
    ("    ramp walk (_along_ramps / _Ramps.best)", [("dsp/speedsearch.py", "_along_ramps"), ("dsp/speedsearch.py", "best"),
                                                ("dsp/rampwalk.py", "best")]),
    ("    multiples' shaft penalty", [("dsp/speedsearch.py", "_multiple_penalty")]),
    ("  short-time speed (windowed rffts)", [("dsp/orders.py", "short_time_speed")]),
    ("  phase of one line (track_phase)", [("dsp/orders.py", "track_phase")]),
]


def _case():
    """The benchmark's worn record and its 0 um baseline (same machine and path), with the curve,
    the calibration on the baseline and a scratch folder."""
    from dsp.analysis import measure

    ctx = resolve("paper-gb2-stage1")
    tmp = Path(tempfile.mkdtemp(prefix="gearwatch-bench-"))
    curve, _, _ = analysis_curve(ctx, tmp / "cache")
    spec = SynthesisSpec(duration_s=DURATION, fs_hz=FS, snr_db=20.0, gain=2.0, path_seed=1, seed=1, speed_drift_pct=1.0,
                         other_mesh_orders=ctx.gearbox.other_mesh_orders(0))
    record = simulate_record(ctx, hours=None, depth_um=6.0, synthesis=spec).record
    base = simulate_record(ctx, hours=None, depth_um=0.0, synthesis=spec).record
    options = AnalysisOptions(teeth=59)
    m0 = measure(read_record(write_record(base, tmp / "base.wav")), options)
    cal = calibrate([BaselineHarmonics(m0.harmonics.amplitude, m0.harmonics.stderr, mesh_hz=m0.speed.shaft_hz * 59)], curve, 0.0)
    return tmp, record, options, curve, cal


def _bare_setup():
    """The benchmark's record without its tacho, the curve and the calibration, as in :func:`main`."""
    from dsp.recording import Channel, Recording

    _, record, options, curve, cal = _case()
    bare = Recording(FS, (Channel("vibration", record.vibration.astype(np.float64)),), 0, None)
    return bare, options, curve, cal


def split() -> dict:
    """Wall time of the tacho-less pipeline and of one rfft (best of runs, no profiler), and the
    cumulative time of each step under cProfile (mean of 3 runs), ms; with the speed found."""
    bare, options, curve, cal = _bare_setup()
    x = bare.vibration_signal
    result = analyze(bare, options, curve, cal)  # warm-up
    # the baseline and the pipeline interleaved, best of each: on a shared machine both then meet
    # the same load
    t_fft = t_bare = cpu_fft = cpu_bare = float("inf")
    for _ in range(7):
        t_fft = min(t_fft, best_of(5, lambda: np.fft.rfft(x))[0])
        t_bare = min(t_bare, best_of(1, lambda: analyze(bare, options, curve, cal))[0])
        # the process's CPU time too: on a loaded machine the wall time holds the waits for a core
        cpu_fft = min(cpu_fft, _cpu_of(lambda: np.fft.rfft(x)))
        cpu_bare = min(cpu_bare, _cpu_of(lambda: analyze(bare, options, curve, cal)))
    faults = {}
    for name, fn in (("rfft", lambda: np.fft.rfft(x)), ("bare", lambda: analyze(bare, options, curve, cal))):
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        fn()
        faults[name] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    profile = cProfile.Profile()
    profile.enable()
    for _ in range(3):
        analyze(bare, options, curve, cal)
    profile.disable()
    stats = pstats.Stats(profile).stats
    steps = {}
    for label, names in STEPS:
        steps[label] = 1e3 / 3 * sum(v[3] for (path, _, fn), v in stats.items()
                                     if any(path.endswith(f) and fn == n for f, n in names))
    import dsp
    return {"tree": str(Path(dsp.__file__).resolve().parents[1]), "rfft_ms": t_fft * 1e3, "bare_ms": t_bare * 1e3,
            "rfft_cpu_ms": cpu_fft * 1e3, "bare_cpu_ms": cpu_bare * 1e3, "faults": faults,
            "steps_ms": steps, "shaft_hz": result.measurement.speed.shaft_hz,
            "confidence": result.measurement.speed.confidence}


def _cpu_of(fn) -> float:
    """The process's CPU time of one call of ``fn``, s."""
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


#: glibc's allocator with its thresholds fixed: every temporary from the heap, none handed back.
#: By default it maps a large block afresh (each page faulted in, some 3 us a page on this VM) or
#: reuses the heap by thresholds that move with what was freed before: the same rfft of the record
#: took 0 or ~3000 page faults (8 or 16 ms of CPU) after one tree's pipeline or the other's.
FIXED_MALLOC = {"MALLOC_MMAP_THRESHOLD_": str(1 << 30), "MALLOC_TRIM_THRESHOLD_": str(1 << 30)}


def _split_of(tree: str, fixed_malloc: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": tree, **(FIXED_MALLOC if fixed_malloc else {})}
    out = subprocess.run([sys.executable, __file__, "--split-json"], env=env,
                         check=True, capture_output=True, text=True).stdout
    return {**json.loads(out.strip().splitlines()[-1]), "fixed_malloc": fixed_malloc}


def profile_tacholess(before: str | None, rounds_n: int = 2) -> None:
    here = str(Path(__file__).resolve().parents[1])
    trees = [before, here] if before is not None else [here]
    # rounds, the trees (and the allocator's two settings) alternating, each one's better round
    # kept: the machine's load drifts
    rounds = [[_split_of(t, fixed) for fixed in (False, True) for t in trees] for _ in range(rounds_n)]
    runs = [min(tree_rounds, key=lambda r: r["bare_ms"] / r["rfft_ms"]) for tree_rounds in zip(*rounds)]
    names = [f"{n}, {m}" for m in ("default malloc", "fixed malloc")
             for n in (["before", "after"] if before is not None else ["this tree"])]
    lines = [
        f"Command: `.venv/bin/python benchmarks/bench_dsp.py --profile --before ../main --rounds {rounds_n}` (before: "
        f"the unchanged checkout's dsp, after: this tree's, each in a child process, {rounds_n} round(s) alternating, "
        "each tree's best round kept; the same run, machine and record)",
        "",
        f"Record: bench_dsp's ({DURATION:g} s at {FS:g} Hz, 1 % speed drift) without its tacho, `analyze` with "
        "`--teeth 59`, the twin curve cached. Wall: best of 7 without profiler, interleaved with best-of-5 rffts; steps: "
        "cProfile, cumulative, mean of 3 runs (the profiler adds its own overhead to steps of many calls). "
        "Each tree twice: with glibc's allocator as it comes (default malloc) and with its thresholds fixed "
        f"({', '.join(f'{k}={v}' for k, v in FIXED_MALLOC.items())}: fixed malloc), since by default whether a "
        "large temporary (the rfft's own output too) is faulted in afresh depends on what was freed before it.",
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(runs),
        "| one `numpy.fft.rfft` of the record (wall) | " + " | ".join(f"{r['rfft_ms']:.1f} ms" for r in runs) + " |",
        "| tacho-less pipeline (wall) | " + " | ".join(
            f"**{r['bare_ms']:.0f} ms = {r['bare_ms'] / r['rfft_ms']:.1f} x**" for r in runs) + " |",
        "| one rfft / tacho-less pipeline, CPU time of the process (best of 7) | " + " | ".join(
            f"{r['rfft_cpu_ms']:.1f} ms / {r['bare_cpu_ms']:.0f} ms = **{r['bare_cpu_ms'] / r['rfft_cpu_ms']:.1f} x**"
            for r in runs) + " |",
        "| page faults of one rfft / one pipeline (after the timed calls) | " + " | ".join(
            f"{r['faults']['rfft']} / {r['faults']['bare']}" for r in runs) + " |",
    ]
    for label, _ in STEPS:
        cells = []
        for r in runs:
            ms = r["steps_ms"][label]
            cells.append(f"{ms:.1f} ms ({ms / r['rfft_ms']:.1f} x)" if ms else "-")
        lines.append(f"| {label.strip()} (profiled) | " + " | ".join(cells) + " |")
    lines.append("| speed found, confidence | " + " | ".join(f"{r['shaft_hz']:.6f} Hz, {r['confidence']:.2f}"
                                                          for r in runs) + " |")
    last = runs[-1]
    step = last["steps_ms"]
    rest = step[STEPS[0][0]] - step[STEPS[1][0]]
    fixed = [("the rest of the pipeline (TSA, spectra, indicators, wear)", rest),
             ("the segment spectra", step[STEPS[3][0]]), ("the comb sums of every candidate", step[STEPS[4][0]]),
             ("the short-time spectra", step[STEPS[7][0]])]
    lines += [
        "",
        "What the method itself costs (after, fixed malloc, profiled): " + ", ".join(f"{n} {ms / last['rfft_ms']:.1f} x"
                                                                    for n, ms in fixed)
        + f": **{sum(ms for _, ms in fixed) / last['rfft_ms']:.1f} x** before any ramp is walked (the same scores "
        "at the 2e-4 candidate grid, 6 segments of ~2.5 s windows and 1/4 s short-time windows).",
    ]
    body = "\n".join(lines)
    write_section("DSP: where the tacho-less time goes (bench_dsp.py --profile)", body)
    print(body)


def main() -> None:
    from dsp.analysis import measure

    tmp, record, options, curve, cal = _case()
    paths = {ext: write_record(record, tmp / f"rec{ext}") for ext in (".wav", ".npz", ".csv")}

    x = record.vibration.astype(np.float64)
    t_fft, _ = best_of(10, lambda: np.fft.rfft(x))

    def pipeline(path: Path):
        rec = read_record(path)
        return analyze(rec, options, curve, cal)

    pipeline(paths[".wav"])  # warm-up
    t_wav, result = best_of(5, lambda: pipeline(paths[".wav"]))
    t_npz, _ = best_of(5, lambda: pipeline(paths[".npz"]))
    # where the time goes (one run)
    t0 = time.perf_counter()
    rec = read_record(paths[".wav"])
    t_read = time.perf_counter() - t0
    t0 = time.perf_counter()
    measure(rec, options)
    t_measure = time.perf_counter() - t0

    # without the tacho: the speed from the vibration (joint-hypothesis search and order tracking)
    from dsp.recording import Channel, Recording
    bare = Recording(FS, (Channel("vibration", record.vibration.astype(np.float64)),), 0, None)
    t_bare, bare_result = best_of(3, lambda: analyze(bare, options, curve, cal))
    bare_err = bare_result.measurement.speed.shaft_hz / result.measurement.speed.shaft_hz - 1

    csv_bytes = paths[".csv"].read_bytes()
    t_csv, _ = best_of(3, lambda: read_bytes(csv_bytes, "rec.csv"))
    mb_s = len(csv_bytes) / t_csv / 1e6

    record_bytes = record.vibration.size * 8 * 2  # both channels as float64
    tracemalloc.start()
    base_mem = tracemalloc.get_traced_memory()[0]
    pipeline(paths[".wav"])
    peak = tracemalloc.get_traced_memory()[1] - base_mem
    tracemalloc.stop()

    w = result.wear
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_dsp.py`",
        "",
        f"Record: {DURATION:g} s at {FS:g} Hz ({record.vibration.size} samples), vibration + tacho, 1 % speed drift, "
        f"wear 6.00 um; the twin curve cached ({curve.harmonics} harmonics, {curve.depth_um.size} states, "
        f"{0 if curve.alternatives is None else curve.alternatives.shape[0]} alternative twins).",
        "",
        f"- Baseline: one `numpy.fft.rfft` of the record: **{t_fft * 1e3:.1f} ms**.",
        f"- Whole pipeline from a WAV file: **{t_wav * 1e3:.0f} ms** = **{t_wav / t_fft:.1f} x** the rfft "
        f"(target <= 10 x: {'met' if t_wav / t_fft <= 10 else 'MISSED'}); from NPZ: {t_npz * 1e3:.0f} ms = {t_npz / t_fft:.1f} x.",
        f"  Split of one run: read {t_read * 1e3:.0f} ms, measure (speed, TSA, spectra, indicators) "
        f"{t_measure * 1e3:.0f} ms, the rest (match against the curve and its alternatives).",
        f"- Without the tacho (speed searched and tracked from the vibration, in memory): {t_bare * 1e3:.0f} ms = "
        f"{t_bare / t_fft:.1f} x the rfft (no target); speed {100 * bare_err:+.3f} % from the tacho's, confidence "
        f"{bare_result.measurement.speed.confidence:.2f}.",
        f"- CSV of the same record ({len(csv_bytes) / 1e6:.1f} MB): parsed in {t_csv:.3f} s = **{mb_s:.0f} MB/s** "
        f"(target >= 30 MB/s: {'met' if mb_s >= 30 else 'MISSED'}).",
        f"- Peak traced memory of the WAV pipeline above the baseline: **{peak / 2**20:.1f} MiB** = "
        f"**{peak / record_bytes:.2f} x** the record's float64 size ({record_bytes / 2**20:.1f} MiB for both channels; "
        f"target <= 4 x: {'met' if peak / record_bytes <= 4 else 'MISSED'}).",
        f"- Result: {result.measurement.angular.revolutions} revolutions, wear {w.depth_um:.2f} um "
        f"(95 % {w.ci95_um[0]:.2f}-{w.ci95_um[1]:.2f}), model {w.model!r}.",
    ]
    body = "\n".join(lines)
    write_section("DSP: analysis pipeline (bench_dsp.py)", body)
    print(body)
    for p in tmp.rglob("*"):
        if p.is_file():
            p.unlink()


if __name__ == "__main__":
    if "--split-json" in sys.argv:
        print(json.dumps(split()))
    elif "--profile" in sys.argv:
        profile_tacholess(sys.argv[sys.argv.index("--before") + 1] if "--before" in sys.argv else None,
                          int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 2)
    else:
        main()
