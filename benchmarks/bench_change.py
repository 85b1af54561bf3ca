"""Acceptance figures of issue 16: baseline change detection and local faults.

Synthetic part: one machine with imperfect gears (benchmarks/_imperfect.py), a 2-record baseline at
the nominal torque; 20 healthy records (new seeds, torque -3..+3 %), 10 with a damaged tooth of the
driven member (10 % stiffness loss; the tooth varies with the seed), 10 with 5 um of uniform wear;
then the smallest stiffness loss found (>= 4 of 5 seeds) at 20 and 10 dB. The same-run baseline of
the old rule: FM4 > 8 on the same records.
Real part: the shared SpectraQuest pair (load 0, no tacho, 32-tooth input pinion, fs taken as
12.8 kHz): broken against healthy, healthy halves against each other, and the held-out checks
(the broken record's halves, thirds of each record, the other three channels).

    .venv/bin/python benchmarks/bench_change.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _imperfect import context, period_signal, recording  # noqa: E402
from _results import write_section  # noqa: E402

from dsp.analysis import AnalysisOptions, BaselineData, findings, measure  # noqa: E402
from dsp.recording import Channel, build_recording  # noqa: E402
from service.ingest import ReadOptions, read_record  # noqa: E402
from service.pipeline import analysis_options  # noqa: E402

SQ = ROOT.parent / "shared" / "data" / "spectraquest-gearbox"
TORQUES = (0.97, 0.985, 1.0, 1.015, 1.03)
LOSSES = (2.0, 5.0, 10.0)
DURATION_S = 12.0


def _options() -> AnalysisOptions:
    return analysis_options(context())


def _run(rec, opt, base):
    print('.', end='', flush=True)
    m = measure(rec, opt)
    change, lf = findings(m, base, opt)
    return m, change, lf


def synthetic() -> tuple[list[str], dict[str, object]]:
    opt = _options()
    z2 = context().pair.driven.teeth
    base = [BaselineData.of(measure(recording(period_signal(), seed=s), opt)) for s in (9001, 9002)]
    rows, figs = [], {}
    healthy = []
    for i in range(20):
        tf = TORQUES[i % len(TORQUES)]
        _, ch, lf = _run(recording(period_signal(torque_factor=tf), seed=100 + i), opt, base)
        healthy.append((ch.significant, lf.found, ch.p_value))
    fa = sum(s for s, _, _ in healthy)
    fa_lf = sum(f for _, f, _ in healthy)
    rows.append(f"| healthy, torque -3..+3 % | 20 | {fa} significant (target <= 1) | local fault in {fa_lf} | "
                f"min p {min(p for *_, p in healthy):.2g} |")
    dmg = []
    for i in range(10):
        tooth = (3 * i + 1) % z2
        m, ch, lf = _run(recording(period_signal(damage=("driven", tooth, 10.0)), seed=200 + i), opt, base)
        dmg.append((ch.significant, lf.found and lf.shaft == "driven", lf.found and lf.tooth == tooth,
                    m.indicators["fm4"] > 8))
    rows.append(f"| driven tooth, 10 % stiffness loss | 10 | {sum(d[0] for d in dmg)} significant (>= 9) | "
                f"right shaft {sum(d[1] for d in dmg)} (>= 9), right tooth {sum(d[2] for d in dmg)} (>= 8) | "
                f"old rule FM4 > 8: {sum(d[3] for d in dmg)} |")
    wear = []
    for i in range(10):
        _, ch, lf = _run(recording(period_signal(depth_um=5.0), seed=300 + i), opt, base)
        wear.append((ch.significant, lf.found))
    rows.append(f"| 5 um uniform wear | 10 | {sum(w[0] for w in wear)} significant (>= 9) | "
                f"local fault in {sum(w[1] for w in wear)} | |")
    smallest = {}
    for snr in (20.0, 10.0):
        base_snr = base if snr == 20.0 else [BaselineData.of(measure(recording(period_signal(), seed=s, snr_db=snr), opt))
                                              for s in (9001, 9002)]
        smallest[snr] = None
        for loss in LOSSES:
            hits = 0
            for i in range(5):
                tooth = (5 * i + 2) % z2
                _, _, lf = _run(recording(period_signal(damage=("driven", tooth, loss)), seed=400 + i, snr_db=snr),
                                opt, base_snr)
                hits += bool(lf.found and lf.shaft == "driven")
            if hits >= 4:
                smallest[snr] = (loss, hits)
                break
    old_fa = 0
    for i in range(5):
        m = measure(recording(period_signal(torque_factor=TORQUES[i]), seed=100 + i), opt)
        old_fa += m.indicators["fm4"] > 8
    figs.update(false_alarms=fa, smallest=smallest, old_fa=old_fa)
    return rows, figs


def _sq(name: str, channel: int = 0):
    return read_record(SQ / f"{name}.csv.gz", ReadOptions(fs_hz=12800.0, vibration=str(channel)))


def _part(rec, a: float, b: float):
    x = rec.vibration_signal
    i0, i1 = int(a * x.size), int(b * x.size)
    return build_recording(rec.fs_hz, [Channel("vibration", np.asarray(x[i0:i1], float))])


def spectraquest() -> list[str]:
    if not SQ.is_dir():
        return [f"| (shared recordings not found at {SQ}) | | |"]
    opt = AnalysisOptions(teeth=32)
    rows = []

    def case(label: str, rec, bases, expect: bool) -> None:
        base = [BaselineData.of(measure(b, opt)) for b in bases]
        m = measure(rec, opt)
        ch, lf = findings(m, base, opt)
        ok = "ok" if ch.significant == expect else "WRONG"
        rows.append(f"| {label} | {ch.significant} (expected {expect}, {ok}) | p = {ch.p_value:.3g}, T = "
                    f"{ch.statistic:.0f}, drivers {', '.join(d.feature for d in ch.drivers[:3])} | "
                    f"local fault {lf.found} ({lf.severity_db:.1f} dB) |")

    h, b = _sq("h30hz0"), _sq("b30hz0")
    case("broken vs healthy (a1) [acceptance]", b, [h], True)
    case("healthy 2nd half vs 1st half (a1) [acceptance]", _part(h, 0.5, 1), [_part(h, 0, 0.5)], False)
    case("healthy 1st half vs 2nd half (a1)", _part(h, 0, 0.5), [_part(h, 0.5, 1)], False)
    case("broken 2nd half vs 1st half (a1)", _part(b, 0.5, 1), [_part(b, 0, 0.5)], False)
    case("healthy 3rd third vs thirds 1-2 (a1)", _part(h, 2 / 3, 1), [_part(h, 0, 1 / 3), _part(h, 1 / 3, 2 / 3)], False)
    case("broken 2nd half vs healthy halves (a1)", _part(b, 0.5, 1), [_part(h, 0, 0.5), _part(h, 0.5, 1)], True)
    for c in (1, 2, 3):
        hc, bc = _sq("h30hz0", c), _sq("b30hz0", c)
        case(f"broken vs healthy (a{c + 1}, held out)", bc, [hc], True)
        case(f"healthy 2nd half vs 1st half (a{c + 1}, held out)", _part(hc, 0.5, 1), [_part(hc, 0, 0.5)], False)
    return rows


def main() -> None:
    t0 = time.perf_counter()
    syn_rows, figs = synthetic()
    t_syn = time.perf_counter() - t0
    sq_rows = spectraquest()
    elapsed = time.perf_counter() - t0
    sm = figs["smallest"]

    def fmt(v):
        return "none of " + ", ".join(f"{x:g}" for x in LOSSES) + " %" if v is None else f"{v[0]:g} % ({v[1]}/5)"
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_change.py`",
        "",
        "Synthetic: paper-gb2-stage1 with imperfect gears (5 % wear scatter, 1 um tooth position error, 5 um run-out;",
        "twin/imperfections.py), 12 s at 25.6 kHz with tacho, 20 dB SNR, the other stage's mesh, 0.2 % speed wander;",
        "baseline: 2 records at the nominal torque. `significant` at p < 0.001.",
        "",
        "| records | n | change | local fault | other |",
        "|---|---|---|---|---|",
        *syn_rows,
        "",
        f"Smallest stiffness loss of a driven tooth found (local_fault.found on the driven shaft in >= 4 of 5 seeds, "
        f"losses {', '.join(f'{x:g}' for x in LOSSES)} %): **{fmt(sm[20.0])} at 20 dB, {fmt(sm[10.0])} at 10 dB**.",
        f"Same-run baseline, the old rule (FM4 > 8 on the reference shaft's TSA): fires on {figs['old_fa']} of 5 healthy "
        "imperfect-gear records (the table's damage row gives its hits on damaged ones).",
        "",
        "SpectraQuest (shared/data, load 0; no tacho, so no tooth index; the only load in the shared folder, so the",
        "held-out checks are the other channels and other splits):",
        "",
        "| case | significant | statistic | local fault |",
        "|---|---|---|---|",
        *sq_rows,
        "",
        f"Run time {elapsed:.0f} s (synthetic {t_syn:.0f} s).",
    ]
    body = "\n".join(lines)
    write_section("Change detection and local faults (bench_change.py)", body)
    print(body)


def spectraquest_only() -> None:
    t0 = time.perf_counter()
    rows = spectraquest()
    body = "\n".join([
        "Command: `.venv/bin/python benchmarks/bench_change.py --part spectraquest`",
        "",
        "The shared SpectraQuest pair (load 0; no tacho, so no tooth index; `--teeth 32`, fs taken as 12.8 kHz).",
        "The only load in the shared folder, so the held-out checks are the other channels and other splits.",
        "",
        "| case | significant | statistic | local fault |",
        "|---|---|---|---|",
        *rows,
        "",
        f"Run time {time.perf_counter() - t0:.0f} s.",
    ])
    write_section("Change detection: SpectraQuest (bench_change.py --part spectraquest)", body)
    print(body)


if __name__ == "__main__":
    if sys.argv[1:] == ["--part", "spectraquest"]:
        spectraquest_only()
    else:
        main()
