"""Acceptance figures of baseline change detection and local faults.

Synthetic part: one machine with imperfect gears (benchmarks/_imperfect.py), a 2-record baseline at
the nominal torque; 20 healthy records (new seeds, torque -3..+3 %), 10 with a damaged tooth of the
driven member (10 % stiffness loss; the tooth varies with the seed), 10 with 5 um of uniform wear;
then the smallest stiffness loss found (>= 4 of 5 seeds) at 20 and 10 dB. The same-run baseline of
the old rule: FM4 > 8 on the same records.
Real part: the shared SpectraQuest pair (load 0, no tacho, 32-tooth input pinion, fs taken as
12.8 kHz): broken against healthy, healthy halves against each other, and the held-out checks
(the broken record's halves, thirds of each record, the other three channels).

    .venv/bin/python benchmarks/bench_change.py                    # every part
    .venv/bin/python benchmarks/bench_change.py --part damage      # one of healthy-a, healthy-b, damage, wear,
                                                                   # scan-20db, scan-10db, spectraquest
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
from service.ingest.readers import ReadOptions, read_record  # noqa: E402
from service.analysis.pipeline import analysis_options  # noqa: E402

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


def _baselines(opt, snr_db: float = 20.0) -> list[BaselineData]:
    return [BaselineData.of(measure(recording(period_signal(), seed=s, snr_db=snr_db), opt)) for s in (9001, 9002)]


def part_healthy(half: int) -> str:
    """Healthy records (new seeds, torque -3..+3 %) against the 2-record baseline: false alarms."""
    opt = _options()
    base = _baselines(opt)
    out = []
    for i in range(10 * half, 10 * half + 10):
        tf = TORQUES[i % len(TORQUES)]
        m, ch, lf = _run(recording(period_signal(torque_factor=tf), seed=100 + i), opt, base)
        out.append(f"| {100 + i} | {100 * (tf - 1):+.1f} % | {ch.significant} | {ch.p_value:.3g} | {lf.found} | "
                   f"{lf.severity_db:.1f} | {m.indicators['fm4'] > 8} |")
    head = ["| seed | torque | significant | p | local fault | severity dB | old rule FM4 > 8 |", "|---|---|---|---|---|---|---|"]
    return "\n".join(head + out)


def part_damage() -> str:
    """A driven tooth at 10 % stiffness loss (the tooth varies with the seed)."""
    opt = _options()
    base = _baselines(opt)
    z2 = context().pair.driven.teeth
    out = []
    for i in range(10):
        tooth = (3 * i + 1) % z2
        m, ch, lf = _run(recording(period_signal(damage=("driven", tooth, 10.0)), seed=200 + i), opt, base)
        out.append(f"| {200 + i} | {tooth} | {ch.significant} | {ch.p_value:.3g} | {lf.found} | {lf.shaft} | {lf.tooth} | "
                   f"{lf.severity_db:.1f} | {m.indicators['fm4'] > 8} |")
    head = ["| seed | damaged driven tooth | significant | p | local fault | shaft | tooth | severity dB | old rule FM4 > 8 |",
            "|---|---|---|---|---|---|---|---|---|"]
    return "\n".join(head + out)


def part_wear() -> str:
    """5 um of uniform wear."""
    opt = _options()
    base = _baselines(opt)
    out = []
    for i in range(10):
        _, ch, lf = _run(recording(period_signal(depth_um=5.0), seed=300 + i), opt, base)
        out.append(f"| {300 + i} | {ch.significant} | {ch.p_value:.3g} | {', '.join(d.feature for d in ch.drivers[:2])} | "
                   f"{lf.found} |")
    head = ["| seed | significant | p | drivers | local fault |", "|---|---|---|---|---|"]
    return "\n".join(head + out)


def part_scan(snr_db: float) -> str:
    """The smallest stiffness loss of a driven tooth found in >= 4 of 5 seeds, scanning upwards."""
    opt = _options()
    base = _baselines(opt, snr_db)
    z2 = context().pair.driven.teeth
    out = []
    for loss in LOSSES:
        hits = 0
        for i in range(5):
            tooth = (5 * i + 2) % z2
            _, _, lf = _run(recording(period_signal(damage=("driven", tooth, loss)), seed=400 + i, snr_db=snr_db),
                            opt, base)
            hits += bool(lf.found and lf.shaft == "driven")
        out.append(f"| {snr_db:g} dB | {loss:g} % | {hits}/5 |")
        if hits >= 4:
            break
    head = ["| SNR | stiffness loss | found on the driven shaft |", "|---|---|---|"]
    return "\n".join(head + out)


PARTS = {"healthy-a": lambda: part_healthy(0), "healthy-b": lambda: part_healthy(1), "damage": part_damage,
         "wear": part_wear, "scan-20db": lambda: part_scan(20.0), "scan-10db": lambda: part_scan(10.0)}
INTRO = ("Synthetic: paper-gb2-stage1 with imperfect gears (5 % wear scatter, 1 um tooth position error, 5 um "
         "run-out; twin/imperfections.py), 12 s at 25.6 kHz with tacho, 20 dB SNR unless said, the other stage's "
         "mesh, 0.2 % speed wander; baseline: 2 records of the same machine at the nominal torque; `significant` at "
         "p < 0.001. The old rule's column is the same-run baseline (FM4 > 8 on the reference shaft's TSA).")


def run_part(name: str) -> None:
    t0 = time.perf_counter()
    table = PARTS[name]()
    body = "\n".join([f"Command: `.venv/bin/python benchmarks/bench_change.py --part {name}`", "", INTRO, "", table, "",
                       f"Run time {time.perf_counter() - t0:.0f} s."])
    write_section(f"Change detection: {name} (bench_change.py)", body)
    print(body)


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
    args = sys.argv[1:]
    if args == ["--part", "spectraquest"]:
        spectraquest_only()
    elif len(args) == 2 and args[0] == "--part" and args[1] in PARTS:
        run_part(args[1])
    else:
        for part in PARTS:  # every part in turn (they run as separate processes just as well)
            run_part(part)
        spectraquest_only()
