"""Band probabilities and the worn end of the wear estimate (bench_closed_loop.py --bands): the
state cut-off chosen on one seed set and checked on others, the band probabilities' tempering
chosen on one calibration set and checked on another, and runs of the paper's gearbox past the
wear limit."""

from __future__ import annotations

import time
import tempfile
from pathlib import Path

import numpy as np

from _results import write_section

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


def _bands(w, exponent: float):
    """The estimate's bands at a tempering exponent, from its stored profile as dsp.wear.estimate_wear
    makes them (:data:`dsp.wear.BAND_LOGLIK_EXPONENT` in the service)."""
    from dsp.wear import DEFAULT_THRESHOLDS_UM, band_probabilities

    return band_probabilities(w.loglik_depth_um, exponent * w.loglik, DEFAULT_THRESHOLDS_UM, LIMIT_UM)


def _stated(cases):
    """(truth, estimate, state) of the cases with a depth."""
    return [(t, w, s) for t, w, s in cases if s.reason_code is None]


def _at_cutoff(cases, cutoff: float, exponent: float) -> tuple[int, int, int]:
    """(records, uninformative, named band true among the rest) at a cut-off, over cases with a depth."""
    bands = [(t, _bands(w, exponent)) for t, w, _ in _stated(cases)]
    unin = [b.state_probability < cutoff for _, b in bands]
    right = sum(_named(t, b.state) for (t, b), u in zip(bands, unin) if not u)
    return len(cases), int(sum(unin)), int(right)


def _brier(cases, exponent: float) -> float:
    """The Brier score of what the state claims, the named (most probable) band with its probability:
    the mean of (probability - 1 if the band is true else 0)^2. A proper score, so the exponent that
    minimises it states the named band's probability as often as it is true, and it stays finite for a
    band named at probability 1 and wrong (the log score would let one case decide)."""
    scores = []
    for t, w, _ in _stated(cases):
        b = _bands(w, exponent)
        scores.append((b.state_probability - _named(t, b.state)) ** 2)
    return float(np.mean(scores))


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


def _calibration_machine(bench, seed_set: int, machine: int, per_machine: int):
    """One machine of a calibration set, from its own seed (so the machines of a set can be made
    apart): the continuous mismatch of --mismatch (every factor drawn, the record's own load and
    speed), ``per_machine`` truths uniform over 0 to 1.3 x the limit."""
    from tests.dsp.closed_loop import PERTURBATION

    rng = np.random.default_rng([seed_set, 37, machine])
    m = bench.machine(rng, dict(PERTURBATION), None)
    d = m["draws"]
    truths = rng.uniform(0.0, 1.3 * LIMIT_UM, per_machine)
    return _interpolated_records(bench, m, truths, 1000 * seed_set + machine, d["speed"], d["record_torque"],
                                 d["baseline_torque"], rng)


def _calibration_cases(bench, seed_set: int, machines: int, per_machine: int):
    """A calibration set: ``machines`` machines (:func:`_calibration_machine`), their cases."""
    return [c for r in range(machines) for c in _calibration_machine(bench, seed_set, r, per_machine)]


def _calibration_table(cases, exponent: float) -> tuple[list[str], int, int]:
    """Per 0.1 bin of the named band's probability: cases, share where it is true, its 95 %
    binomial interval (around the bin's mean probability) and whether it holds."""
    from scipy import stats

    bands = [(t, _bands(w, exponent)) for t, w, _ in _stated(cases)]
    p = np.array([b.state_probability for _, b in bands])
    hit = np.array([_named(t, b.state) for t, b in bands])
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


#: Tempering exponents tried for dsp.wear.BAND_LOGLIK_EXPONENT on the calibration tuning set.
EXPONENTS = tuple(float(e) for e in np.round(np.arange(0.5, 3.01, 0.1), 2))
#: Calibration sets: machines x cases each (a machine's full records dominate the cost, the cases
#: on it are cheap; each set keeps >= 600 cases with a depth).
CALIBRATION_MACHINES, CALIBRATION_CASES = 8, 80
CALIBRATION_HEAD = ["| probability | cases | mean probability | share true | 95 % interval | inside |", "|---|---|---|---|---|---|"]


def _per_machine(cases, exponent: float, lo: float = 0.8, hi: float = 0.9) -> str:
    """Each machine's named-band claims with a probability in [lo, hi): right / made (a machine's
    mismatch biases all its estimates one way, so its cases are not independent)."""
    out = []
    for r in range(0, len(cases), CALIBRATION_CASES):
        claims = [(t, b) for t, b in ((t, _bands(w, exponent)) for t, w, _ in _stated(cases[r:r + CALIBRATION_CASES]))
                  if lo <= b.state_probability < hi]
        out.append(f"{sum(_named(t, b.state) for t, b in claims)}/{len(claims)}")
    return ", ".join(out)


def _calibration_block(label: str, cases, exponent: float) -> list[str]:
    rows, judged, held = _calibration_table(cases, exponent)
    return [f"{label}, exponent {exponent:g}: {len(_stated(cases))} cases with a depth of {len(cases)}; "
            f"Brier score {_brier(cases, exponent):.4f}; {held} of {judged} judged bins hold. Claims of 0.8-0.9 "
            f"right, machine by machine: {_per_machine(cases, exponent)}.", "",
            *CALIBRATION_HEAD, *rows, ""]


def bands_table(cache_dir: Path | None = None) -> None:
    """Band probabilities and the worn end: the tempering exponent chosen on one calibration set,
    checked on another; the state cut-off chosen on one seed set, checked on others; the acceptance
    runs past the limit. ``cache_dir``: the twin curves' cache (a fresh one by default)."""
    from dsp.states import state_of_bands
    from dsp.wear import BAND_LOGLIK_EXPONENT, STATE_MIN_PROBABILITY
    from tests.dsp.closed_loop import _Bench

    bench = _Bench(Path(tempfile.mkdtemp(prefix="gearwatch-curves-")) if cache_dir is None else cache_dir)
    t0 = time.process_time()
    tune_cal = _calibration_cases(bench, 26, CALIBRATION_MACHINES, CALIBRATION_CASES)
    check_cal = _calibration_cases(bench, 27, CALIBRATION_MACHINES, CALIBRATION_CASES)
    t1 = time.process_time()
    scores = {e: _brier(tune_cal, e) for e in EXPONENTS}
    exponent = min(scores, key=scores.get)
    tune = _runs_to_limit(bench, 23, 4)
    tune_rows = []
    chosen = None
    for c in CUTOFFS:
        n, unin, right = _at_cutoff(tune, c, exponent)
        # one record in nine uninformative at most, with one record to spare for other seeds
        ok = (unin + 1) * 9 <= n and right >= 0.9 * (n - unin)
        if ok:
            chosen = c
        tune_rows.append(f"| {c:.2f} | {n} | {unin} | {right}/{n - unin} | {'yes' if ok else 'no'} |")
    used = STATE_MIN_PROBABILITY if chosen is None else chosen
    check = _runs_to_limit(bench, 24, 5)
    n, unin, right = _at_cutoff(check, used, exponent)
    past = _runs_past_limit(bench, 25, 5)
    t2 = time.process_time()
    stated = _stated(past)
    covered = sum(w.ci95_um[0] <= t <= w.ci95_um[1] for t, w, _ in stated)

    def state(w, s) -> str:
        return state_of_bands(_bands(w, exponent), used).state if s.reason_code is None else s.state

    deep = [(t, w, s) for t, w, s in past if t >= LIMIT_UM + 3.0]
    deep_ok = sum(s.reason_code is None and w.depth_um > LIMIT_UM and state(w, s) == "severe"
                  and _bands(w, exponent).p_over_limit >= 0.5 for t, w, s in deep)
    past_rows = [f"| {t:.2f} | {w.depth_um:.2f} [{w.ci95_um[0]:.2f}, {w.ci95_um[1]:.2f}] | {state(w, s)} | "
                 f"{_bands(w, exponent).p_over_limit:.3f} | {'yes' if w.beyond_curve else 'no'} |" if s.reason_code is None else
                 f"| {t:.2f} | - | {s.state} ({s.reason_code}) | - | - |" for t, w, s in past if t >= LIMIT_UM - 2]
    score_row = " | ".join(f"{e:g}: {v:.4f}" for e, v in scores.items())
    lines = [
        "Command: `nice -n 10 .venv/bin/python benchmarks/bench_closed_loop.py --bands [--cache DIR]` (DIR: a twin-curve",
        "cache to share between runs; by default a fresh one, the curves at each 1 % speed step built in the run)",
        "",
        "Full synthetic records (10 s at 25.6 kHz, 1 % speed drift, the 47/58 mesh present, a random path and gain;",
        "each machine's wear states made once and shared by its records), a baseline at 0 um each machine, estimated",
        "as the service does (the curve at the record's speed snapped to 1 %, torque fitted), wear limit 20 um,",
        "thresholds 5/10/20 um. The bands' probabilities integrate the profile likelihood raised to a tempering",
        "exponent (dsp.wear.BAND_LOGLIK_EXPONENT; the 95 % interval keeps the untempered one); the state is the most",
        "probable band unless its probability is below the cut-off.",
        "",
        "### Calibration of the band probabilities",
        "",
        f"Two calibration sets, seed sets 26 (tuning) and 27 (check): {CALIBRATION_MACHINES} machines each with the continuous",
        f"mismatch of --mismatch (each factor drawn per machine, its records at its own load and speed), {CALIBRATION_CASES} cases",
        "a machine with truths uniform over 0 to 1.3 x the limit. A full record per case costs ~2.5 s of CPU (worn",
        "stiffness, dynamics, synthesis); the cases are made the cheapest honest way: each machine calibrated on a full",
        "0 um record; each case's harmonics the machine's own, interpolated in log amplitude between its noise-free full",
        "records every 4 um from 0 to 28 um (at the case's load and speed), with complex Gaussian noise at the standard",
        "errors its noisy records there measured. Per bin of the named (most probable) band's probability: the share",
        "of cases where it is the true band against the 95 % binomial interval of the bin's mean probability (bins of",
        ">= 50 cases are judged). The cases of one machine share its mismatch, which biases its estimates one way:",
        "they are not independent, and a bin's share scatters over sets of few machines more than its binomial",
        "interval allows (the claims of 0.8-0.9 machine by machine show it).",
        "",
        f"Exponent chosen on seed set 26: the lowest Brier score of the named band's probability over "
        f"{EXPONENTS[0]:g} to {EXPONENTS[-1]:g} (step 0.1). Chosen: {exponent:g}; in use "
        f"(dsp.wear.BAND_LOGLIK_EXPONENT): {BAND_LOGLIK_EXPONENT:g}.",
        "",
        f"Brier score by exponent, seed set 26: {score_row}.",
        "",
        *_calibration_block("Seed set 26 (tuning), untempered", tune_cal, 1.0),
        *(_calibration_block("Seed set 26 (tuning), chosen", tune_cal, exponent) if exponent != 1.0 else []),
        *_calibration_block("Seed set 27 (check), untempered", check_cal, 1.0),
        *(_calibration_block("Seed set 27 (check), chosen", check_cal, exponent) if exponent != 1.0 else []),
        f"CPU of the calibration cases {t1 - t0:.0f} s.",
        "",
        "### The state's cut-off, and past the limit (band probabilities at the chosen exponent)",
        "",
        "Cut-off chosen on seed set 23 (4 runs of the paper's gearbox, as `gearwatch simulate`: 9 records each, evenly",
        "in operating hours from 0 h to 97 % of the twin's hours to the limit): the largest (the fewest bands named on",
        "a weak probability) with the named band true in >= 90 % of the rest and at most one record in nine",
        f"uninformative with one record to spare. Chosen: {chosen}; in use",
        f"(dsp.wear.STATE_MIN_PROBABILITY, GEARWATCH_STATE_MIN_PROBABILITY): {STATE_MIN_PROBABILITY}.",
        "",
        "| cut-off | records | uninformative | named band true | meets both (one to spare) |", "|---|---|---|---|---|", *tune_rows,
        "",
        f"Check on seed set 24 (5 runs as above) at {used}: {n} records, {unin} uninformative "
        f"(target <= {n / 9:.1f}), named band true in {right}/{n - unin} = {100 * right / max(n - unin, 1):.0f} % of the rest "
        "(target >= 90 %).",
        "",
        "Past the limit, seed set 25 (5 runs of the paper's gearbox, 9 records each evenly 0 to 1.3 x the limit = 26 um,",
        f"baseline at 0 um): {len(past)} records, {len(stated)} with a depth; the 95 % interval covers the truth in "
        f"{covered}/{len(past)} = {100 * covered / len(past):.0f} % (target >= 90 %); of the {len(deep)} records >= 3 um past "
        f"the limit, {deep_ok} have depth > limit, `severe` and p_over_limit >= 0.5 (target: all). Records near and past the limit:",
        "",
        "| truth (um) | depth [95 %] (um) | state | p_over_limit | beyond_curve |", "|---|---|---|---|---|", *past_rows,
        "",
        f"CPU of the runs {t2 - t1:.0f} s.",
    ]
    body = "\n".join(lines)
    write_section("DSP: wear bands and their probabilities, past the limit (bench_closed_loop.py --bands)", body)
    print(body)
