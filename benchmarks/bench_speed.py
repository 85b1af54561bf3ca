"""Benchmark: tacho-less speed on held-out synthetic records (issue "speed and orders").

The twin's records with the tacho removed, on cases the method was not tuned on (it was tuned on
seeds 1-3 of paper-gb2-stage1 at nominal speed): other seeds, SNRs, speeds off the preset's, other
stages and tooth counts, with the traps of the acceptance tests. Per case: the speed error, the
confidence, and whether a wrong speed (> 1 % off) came with a confidence above 0.5.

    .venv/bin/python benchmarks/bench_speed.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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


def main() -> None:
    rows, wrong_confident, within = [], 0, 0
    t0 = time.perf_counter()
    for label, preset, seed, snr, factor, trap in CASES:
        ctx = traps.resolve(preset)
        rpm = ctx.op.speed_rad_s / (2 * 3.141592653589793) * 60 * factor
        tr = traps.base(seed, snr_db=snr, speed_rpm=rpm, preset=preset)
        tr = {"mains50": lambda t: traps.mains(t, 50.1), "mains60": lambda t: traps.mains(t, 59.9),
              "shaft": traps.shaft_harmonics, "bearing": traps.bearing_comb, None: lambda t: t}[trap](tr)
        p = speed_from_vibration(tr.vibration, tr.fs_hz, traps.kinematics(traps.resolve(preset, speed_rpm=rpm)))
        err = p.shaft_hz / tr.shaft_hz - 1
        within += abs(err) <= 2e-3
        wrong_confident += abs(err) > 1e-2 and p.confidence > 0.5
        rows.append(f"| {label} | {100 * err:+.3f} % | {p.confidence:.2f} |")
    body = "\n".join([
        "Command: `.venv/bin/python benchmarks/bench_speed.py`",
        "",
        "Synthetic records of the twin (8 s at 25.6 kHz, 0.2 % RMS speed wander), tacho removed; the search "
        "knows the gearbox's orders; the method was tuned on seeds 1-3 of paper-gb2-stage1 at nominal speed.",
        "",
        f"- Within 0.2 % of the true mean speed: **{within} of {len(CASES)}**; wrong by > 1 % with confidence > 0.5: "
        f"**{wrong_confident}**. {time.perf_counter() - t0:.0f} s in all (synthesis included).",
        "",
        "| case | speed error | confidence |",
        "|---|---|---|",
        *rows,
    ])
    write_section("DSP: tacho-less speed on held-out records (bench_speed.py)", body)
    print(body)


if __name__ == "__main__":
    main()
