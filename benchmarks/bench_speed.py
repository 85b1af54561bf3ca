"""Benchmark: tacho-less speed on held-out synthetic records.

The twin's records with the tacho removed, on cases the method was not tuned on (it was tuned on
seeds 1-3 of paper-gb2-stage1 at nominal speed): other seeds, SNRs, speeds off the preset's, other
stages and tooth counts, with the traps of the acceptance tests. Per case: the speed error, the
confidence, and whether a wrong speed (> 1 % off) came with a confidence above 0.5.

    .venv/bin/python benchmarks/bench_speed.py [--before ../main]

``--before TREE``: the same cases with another checkout's dsp (a child process with that tree first on
PYTHONPATH) in the same run, side by side. ``--checks``: the acceptance traps (tests/dsp/traps.py,
seeds 7-9) and the shared recordings (../shared/data) instead: speed, confidence, the search's
significance and, for the recordings, whether a mesh is found.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

# the repository for tests.dsp.traps, after PYTHONPATH's entries (sys.path is [this folder, PYTHONPATH...,
# ...]): a tree given there (--before) comes first
sys.path.insert(1 + len([p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]),
                str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402

from dsp.speed import speed_from_vibration  # noqa: E402
from tests.dsp import traps  # noqa: E402

CASES = [  # (label, preset, seed, snr, speed factor, trap)
    ("gb2-s1 seed 11", "paper-gb2-stage1", 11, 20.0, 1.0, None),
    ("gb2-s1 seed 12, 5 dB", "paper-gb2-stage1", 12, 5.0, 1.0, None),
    ("gb2-s1 seed 13, x0.8 speed", "paper-gb2-stage1", 13, 15.0, 0.8, None),
    ("gb2-s1 seed 14, x1.3 speed, mains 50", "paper-gb2-stage1", 14, 15.0, 1.3, "mains50"),
    ("gb2-s1 seed 15, shaft lines", "paper-gb2-stage1", 15, 10.0, 1.0, "shaft"),
    ("gb2-s1 seed 16, bearing comb", "paper-gb2-stage1", 16, 10.0, 1.0, "bearing"),
    ("gb2-s2 (47 teeth) seed 17", "paper-gb2-stage2", 17, 15.0, 1.0, None),
    ("gb2-s2 (47 teeth) seed 18, mains 60", "paper-gb2-stage2", 18, 10.0, 1.0, "mains60"),
    ("gb1-s2 (13 teeth) seed 19", "paper-gb1-stage2", 19, 15.0, 1.0, None),
    ("gb1-s1 (49 teeth) seed 20, 10 dB", "paper-gb1-stage1", 20, 10.0, 1.0, None),
]


def run_cases() -> dict:
    """Per case (label, speed error, confidence) with the dsp on the path, and the time taken."""
    import dsp

    out, t0 = [], time.perf_counter()
    for label, preset, seed, snr, factor, trap in CASES:
        ctx = traps.resolve(preset)
        rpm = ctx.op.speed_rad_s / (2 * 3.141592653589793) * 60 * factor
        tr = traps.base(seed, snr_db=snr, speed_rpm=rpm, preset=preset)
        tr = {"mains50": lambda t: traps.mains(t, 50.1), "mains60": lambda t: traps.mains(t, 59.9),
              "shaft": traps.shaft_harmonics, "bearing": traps.bearing_comb, None: lambda t: t}[trap](tr)
        p = speed_from_vibration(tr.vibration, tr.fs_hz, traps.kinematics(traps.resolve(preset, speed_rpm=rpm)))
        out.append((label, p.shaft_hz / tr.shaft_hz - 1, p.confidence))
    return {"tree": str(Path(dsp.__file__).resolve().parents[1]), "cases": out, "seconds": time.perf_counter() - t0}


def run_checks() -> dict:
    """Per acceptance trap and shared recording: (label, speed error or speed in Hz, confidence,
    significance, mesh found or None)."""
    import numpy as np

    import dsp
    from dsp.analysis import AnalysisOptions, measure
    from service.ingest.readers import ReadOptions, read_record

    kin = traps.kinematics(traps.resolve("paper-gb2-stage1"))
    nominal = traps.resolve("paper-gb2-stage1").op.speed_rad_s / (2 * np.pi)
    b7 = traps.base(7)
    made = {"mains 50 Hz": traps.mains(b7, 50.08), "mains 60 Hz": traps.mains(b7, 59.91),
            "shaft harmonics": traps.shaft_harmonics(b7), "bearing comb": traps.bearing_comb(b7),
            "no first harmonic": traps.without_first_mesh_harmonic(b7, 59), "10 dB SNR": traps.base(8, snr_db=10.0),
            "ramp +5 %": traps.base(9, drift_pct=5.0, fluctuation_pct=0.0),
            "ramp -5 %": traps.base(9, drift_pct=-5.0, fluctuation_pct=0.0),
            "3 x nominal speed": traps.base(8, speed_rpm=3 * nominal * 60)}
    out = []
    for label, tr in made.items():
        p = speed_from_vibration(tr.vibration, tr.fs_hz, kin)
        out.append((f"trap: {label}", p.shaft_hz / tr.shaft_hz - 1, p.confidence, p.search.significance, None))
    data = Path(__file__).resolve().parents[2] / "shared" / "data"
    files = [(data / "spectraquest-gearbox" / f"{n}.csv.gz", 12800.0, c, 32) for n in ("h30hz0", "b30hz0") for c in range(4)]
    files += [(data / "cwru-bearing" / f"{n}.mat", 12000.0, None, t) for n in ("IR007_0", "normal_0")
              for t in (13, 23, 32, 47, 59, 80)]
    for path, fs, channel, teeth in files:
        if not path.exists():
            continue
        m = measure(read_record(path, ReadOptions(fs_hz=fs, vibration=channel)), AnalysisOptions(teeth=teeth))
        label = f"{path.parent.name}/{path.name.split('.')[0]}{'' if channel is None else f' a{channel + 1}'} --teeth {teeth}"
        out.append((label, m.speed.shaft_hz, m.speed.confidence, m.speed.search.significance, bool(m.mesh_found)))
    return {"tree": str(Path(dsp.__file__).resolve().parents[1]), "checks": out}


def checks(before: str | None) -> None:
    runs = [run_checks()]
    if before is not None:
        out = subprocess.run([sys.executable, __file__, "--checks-json"], env={**os.environ, "PYTHONPATH": before},
                             check=True, capture_output=True, text=True).stdout
        runs.insert(0, json.loads(out.strip().splitlines()[-1]))
    names = ["before", "after"] if before is not None else [""]
    rows = []
    for i, (label, *_rest) in enumerate(runs[-1]["checks"]):
        cells = []
        for r in runs:
            _, v, conf, z, mesh = r["checks"][i]
            speed = f"{v:.5f} Hz" if label[:5] != "trap:" else f"{100 * v:+.4f} %"
            cells.append(f"{speed} | {conf:.2f} | {z:.1f} | {'-' if mesh is None else 'yes' if mesh else 'no'}")
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    body = "\n".join([
        "Command: `.venv/bin/python benchmarks/bench_speed.py --checks" + (" --before ../main`" if before else "`"),
        "",
        "The acceptance traps of tests/dsp/test_speed_traps.py (seeds 7-9 of paper-gb2-stage1, 8 s, the gearbox's "
        "orders; speed error) and the shared recordings (SpectraQuest at 12800 Hz with `--teeth 32`, CWRU with the "
        "tooth counts of the tests: speed, mesh found), per tree: speed, confidence, significance z"
        + ("; before: the unchanged checkout's dsp in a child process, the same run." if before else "."),
        "",
        "| record | " + " | ".join(f"speed {n} | confidence {n} | z {n} | mesh {n}" for n in names) + " |",
        "|---|" + "---|---|---|---|" * len(runs),
        *rows,
    ])
    write_section("DSP: tacho-less speed on the traps and shared recordings (bench_speed.py --checks)", body)
    print(body)


def _summary(cases: list) -> tuple[int, int]:
    within = sum(abs(err) <= 2e-3 for _, err, _ in cases)
    wrong_confident = sum(abs(err) > 1e-2 and conf > 0.5 for _, err, conf in cases)
    return within, wrong_confident


def main(before: str | None = None) -> None:
    runs = [run_cases()]
    if before is not None:
        out = subprocess.run([sys.executable, __file__, "--json"], env={**os.environ, "PYTHONPATH": before},
                             check=True, capture_output=True, text=True).stdout
        runs.insert(0, json.loads(out.strip().splitlines()[-1]))
    names = ["before", "after"] if before is not None else [""]
    summary = []
    for name, r in zip(names, runs):
        within, wrong = _summary(r["cases"])
        summary.append(f"- {name + ': ' if name else ''}within 0.2 % of the true mean speed: **{within} of {len(CASES)}**; "
                       f"wrong by > 1 % with confidence > 0.5: **{wrong}**. {r['seconds']:.0f} s in all (synthesis included).")
    head = "| case | " + " | ".join(f"speed error{' ' + n if n else ''} | confidence{' ' + n if n else ''}"
                                    for n in names) + " |"
    rows = []
    for i, (label, *_rest) in enumerate(runs[-1]["cases"]):
        rows.append(f"| {label} | " + " | ".join(f"{100 * r['cases'][i][1]:+.3f} % | {r['cases'][i][2]:.2f}"
                                                 for r in runs) + " |")
    body = "\n".join([
        "Command: `.venv/bin/python benchmarks/bench_speed.py" + (" --before ../main` (before: the unchanged checkout's "
                                                                  "dsp in a child process, the same run)"
                                                                  if before is not None else "`"),
        "",
        "Synthetic records of the twin (8 s at 25.6 kHz, 0.2 % RMS speed wander), tacho removed; the search "
        "knows the gearbox's orders; the method was tuned on seeds 1-3 of paper-gb2-stage1 at nominal speed.",
        "",
        *summary,
        "",
        head,
        "|---|" + "---|---|" * len(runs),
        *rows,
    ])
    write_section("DSP: tacho-less speed on held-out records (bench_speed.py)", body)
    print(body)


if __name__ == "__main__":
    before = sys.argv[sys.argv.index("--before") + 1] if "--before" in sys.argv else None
    if "--json" in sys.argv:
        print(json.dumps(run_cases()))
    elif "--checks-json" in sys.argv:
        print(json.dumps(run_checks()))
    elif "--checks" in sys.argv:
        checks(before)
    else:
        main(before)
