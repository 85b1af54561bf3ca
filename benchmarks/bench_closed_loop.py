"""Accuracy figures of the wear estimate (issue "DSP"): the closed loop of tests/dsp, reported.

20 seeded cases with the twin on both sides, then 10 per model mismatch (the synthesis changed
against the twin with `simulate --set`), each with a baseline record at 0 um through the same path.

    .venv/bin/python benchmarks/bench_closed_loop.py
"""

from __future__ import annotations

import sys
import tempfile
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


if __name__ == "__main__":
    if "--imperfect" in sys.argv[1:]:
        imperfect_table()
    else:
        main()
        imperfect_table()
