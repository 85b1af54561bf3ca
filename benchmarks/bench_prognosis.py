"""Twin prognosis along the wear law: hours to the wear limit on 10 seeded synthetic machines, and the
latency of GET /api/v1/assets/{id}/prognosis with 10,000 records and 5 inspections.

Each machine has its own twin mismatch: a wear-rate scale s drawn log-normal (sigma 0.5) and a
friction coefficient (flash temperature) perturbed by log-normal 0.2; its true wear is
``simulate_wear`` under its own load history (torque uniform in nominal x [0.75, 1.25], a new value
every 24 h, the worn profile carried) to the 20 um limit. Records every 24 h carry the torque in
force until the next one. The vibration estimates are NOT run through the vibration pipeline here:
each record's single-record likelihood is generated from a model of the estimator's error taken
from bench_closed_loop.py's figures under twin mismatch (median relative error up to 6 %, 95 %
half-widths 0.3-0.7 um): a machine-level error shared by all its records, N(0, 0.3 um) plus
N(0, 5 %) of the depth, and per record N(0, sigma_i) with sigma_i = 0.2 um + 3 % of the depth, the
interval it reports; the record stores depth and 95 % interval, so the service takes its Gaussian
fallback. Everything else is the service's own path: records and analyses
stored in its database, inspections over the API, the prognosis over the API.

    .venv/bin/python benchmarks/bench_prognosis.py [--part accuracy|latency|oracle] [--seed-sets 0 10 20]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from dataclasses import replace
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent))

from fastapi.testclient import TestClient  # noqa: E402

from _results import write_section  # noqa: E402
from db.migrate import upgrade  # noqa: E402
from db.models import Analysis, Record  # noqa: E402
from db.session import make_engine  # noqa: E402
from dsp.wear import loglik_grid  # noqa: E402
from service.app import create_app  # noqa: E402
from service.access.keys import create_key  # noqa: E402
from service.asset_prognosis import FALLBACK_GRID_UM, build_table, recent_load_factor, recent_load_spread, table_settings  # noqa: E402
from service.records.documents import service_sessions  # noqa: E402
from service.records.rows import row_columns  # noqa: E402
from service.settings import Settings  # noqa: E402
from twin.geometry import mesh_geometry  # noqa: E402
from twin.presets import preset  # noqa: E402
from twin.prognosis import Observations, gaussian_loglik, group_records, update  # noqa: E402
from twin.wear import LoadHistory, simulate_wear  # noqa: E402
from twin.wear_law import WearRateTable, integrate_segments, tabulate_wear_rate  # noqa: E402


#: The profile grid of the paper gearbox's analysis curve at the default 20 um limit (0-30 um).
LOGLIK_GRID_UM = loglik_grid(30.0)

PRESET = "paper-gb2-stage1"
LIMIT_UM = 20.0
MACHINES = 10
T0 = datetime(2026, 1, 1, tzinfo=timezone.utc)
#: Profilometer inspections (1 um) of the two-inspection case; the one-inspection case has the first.
INSPECTION_HOURS = (300.0, 500.0)


def paper() -> tuple:
    """The benchmark's gearbox: (gearbox, monitored pair, its nominal point, its mesh geometry)."""
    box = preset(PRESET)
    pair = box.stage(box.monitored_stage)
    return box, pair, box.stage_operating_point(box.monitored_stage), mesh_geometry(pair)


def truth_of(seed: int) -> dict:
    """One machine: its scale, its load per 24 h, and its true depth every 24 h to the limit."""
    rng = np.random.default_rng(1000 + seed)
    scale = float(np.exp(rng.normal(0.0, 0.5)))
    friction = float(0.05 * np.exp(rng.normal(0.0, 0.2)))
    box, pair, op, geom = paper()
    _, wear_settings = table_settings(Settings())
    settings = replace(wear_settings, wear_coefficient_m2_n=wear_settings.wear_coefficient_m2_n * scale,
                       friction_coefficient=friction)
    end = min(60000.0, 3.0 * 2500.0 / scale)
    starts = np.arange(0.0, end, 24.0)
    factors = rng.uniform(0.75, 1.25, starts.size)
    history = LoadHistory(tuple(starts), tuple(replace(op, torque_nm=op.torque_nm * f) for f in factors))
    hours = np.arange(24.0, end + 1.0, 24.0)
    result = simulate_wear(geom, pair, op, box.lubricant, hours, settings, load_history=history,
                           stop_depth_m=LIMIT_UM * 1e-6)
    depth = result.max_depth_m * 1e6
    if depth[-1] < LIMIT_UM:
        raise RuntimeError(f"machine {seed} does not reach the limit by {end:g} h")
    k = int(np.argmax(depth >= LIMIT_UM))
    h_prev, d_prev = (0.0, 0.0) if k == 0 else (result.hours[k - 1], depth[k - 1])
    limit_h = h_prev + (LIMIT_UM - d_prev) / (depth[k] - d_prev) * (result.hours[k] - h_prev)
    bias, gain = float(rng.normal(0.0, 0.3)), float(rng.normal(0.0, 0.05))
    # one error per record hour and per inspection hour, drawn once: the cases of a machine differ
    # only in which inspections they see (a draw per case made "no inspection" vs "one inspection"
    # a comparison of two noise realisations, which moved the count from 8 to 5 of 10 by itself)
    return {"seed": seed, "scale": scale, "friction": friction, "hours": result.hours, "depth": depth,
            "torque": op.torque_nm * factors, "limit_h": float(limit_h), "bias": bias, "gain": gain,
            "record_noise": rng.normal(0.0, 1.0, result.hours.size),
            "inspection_error": dict(zip(INSPECTION_HOURS, rng.normal(0.0, 1.0, len(INSPECTION_HOURS)).tolist()))}


def add_records(settings: Settings, asset_id: int, hours: np.ndarray, torque: np.ndarray, depth: np.ndarray,
                sigma: np.ndarray, profiles: np.ndarray | None = None) -> None:
    """Records and their analyses as the service stores them (bulk inserts: 10,000 ORM objects
    would take minutes on this machine); ``profiles`` (N, G): likelihood rows on
    LOGLIK_GRID_UM stored as the analysis stores them (else the Gaussian fallback's)."""
    engine = make_engine(settings.database)
    with service_sessions(settings, engine)() as s:
        first = (s.scalar(sa.select(sa.func.max(Record.id))) or 0) + 1
        ids = range(first, first + hours.size)
        at = [T0 + timedelta(hours=float(h)) for h in hours]
        s.execute(sa.insert(Record), [dict(id=i, asset_id=asset_id, recorded_at=t, operating_hours=float(h), torque_nm=float(tq),
                                           content_hash=f"{i:064d}", blob=f"b{i}", filename="r.wav", size_bytes=1, fs_hz=12800.0,
                                           samples=1, channels=["v"], read_options={}, created_at=T0)
                                      for i, t, h, tq in zip(ids, at, hours, torque)])
        rows = []
        grid = LOGLIK_GRID_UM.tolist()
        for k, (i, t, d, sg) in enumerate(zip(ids, at, depth, sigma)):
            lo, hi = float(d - 1.96 * sg), float(d + 1.96 * sg)
            wear = {"depth_um": float(d), "ci95_um": [lo, hi], "state": "healthy"}
            if profiles is not None:
                wear["loglik"] = {"depth_um": grid, "value": [round(float(v), 3) for v in profiles[k]]}
            # the row's columns as the service fills them (the profile in its compact column, which the
            # prognosis reads); no document: the prognosis reads none
            rows.append({**row_columns({"wear": wear}, None, None), "record_id": i, "asset_id": asset_id,
                         "recorded_at": t, "created_at": T0})
        s.execute(sa.insert(Analysis), rows)
        s.commit()
    engine.dispose()


def case_data(m: dict, until_h: float, inspect_at: tuple[float, ...]) -> dict:
    """What a case stores: records every 24 h before ``until_h`` (hours, the torque in force until
    the next record, the vibration depth and its 1-sigma) and the inspections' measured depths."""
    keep = m["hours"] <= until_h - 12.0
    hours, true = m["hours"][keep], m["depth"][keep]
    sigma = 0.2 + 0.03 * true
    return {"hours": hours, "torque": m["torque"][np.searchsorted(np.arange(0.0, 1e6, 24.0), hours, side="right") - 1],
            "depth": true * (1 + m["gain"]) + m["bias"] + sigma * m["record_noise"][keep], "sigma": sigma,
            "inspections": [(at, float(np.interp(at, m["hours"], m["depth"]) + m["inspection_error"][at])) for at in inspect_at]}


def own_chance(median: float, lo: float, hi: float | None, tol: float) -> float:
    """The chance, by the prognosis's own posterior (log-normal through its median and 90 %
    interval), that the truth is within ``tol`` of the median: what a calibrated posterior expects
    its within-tolerance count to be, whatever the truth."""
    if hi is None or not (0 < lo < median < hi):
        return 0.0
    sigma = math.log(hi / lo) / (2 * 1.6448536269514722)
    phi = lambda x: 0.5 * (1 + math.erf(x / math.sqrt(2)))  # noqa: E731
    return phi(-math.log(1 - tol) / sigma) - phi(-math.log(1 + tol) / sigma)


def run_case(client: TestClient, admin: str, settings: Settings, m: dict, name: str, until_h: float,
             inspect_at: tuple[float, ...]) -> dict:
    r = client.post("/api/v1/assets", json={"name": name, "preset": PRESET}, headers={"X-API-Key": admin})
    asset_id = r.json()["id"]
    case = case_data(m, until_h, inspect_at)
    add_records(settings, asset_id, case["hours"], case["torque"], case["depth"], case["sigma"])
    for at, measured in case["inspections"]:
        r = client.post(f"/api/v1/assets/{asset_id}/inspections", headers={"X-API-Key": admin}, json={
            "inspected_at": (T0 + timedelta(hours=at)).isoformat(), "operating_hours": at,
            "max_wear_depth_um": measured, "uncertainty_um": 1.0, "member": "driven", "method": "profilometer"})
        assert r.status_code == 201, r.text
    p = client.get(f"/api/v1/assets/{asset_id}/prognosis", headers={"X-API-Key": admin}).json()
    now = p["at_operating_hours"]
    truth = m["limit_h"] - now
    med, (lo, hi) = p["hours_to_limit"]["median"], p["hours_to_limit"]["ci90"]
    lin = p["linear"]["hours_to_limit"]
    return {"truth": truth, "median": med, "lo": lo, "hi": hi, "err": abs(med - truth) / truth,
            "covered": lo <= truth <= (math.inf if hi is None else hi), "linear": lin,
            "linear_err": None if lin is None else abs(lin - truth) / truth, "scale": p["wear_rate_scale"]["median"],
            "gain": p["vibration_gain"]["median"],
            "chance": {tol: own_chance(med, lo, hi, tol) for tol in (0.10, 0.15)}}


def direct_case(table: WearRateTable, m: dict, until_h: float, inspect_at: tuple[float, ...]) -> dict:
    """One case through :func:`twin.prognosis.update` with the inputs the service would give it (the
    Gaussian fallback on its grid, the nominal speed, the recent load spectrum), for tables the
    service does not build."""
    _, _, op, _ = paper()
    case = case_data(m, until_h, inspect_at)
    hours, depth, sigma = case["hours"], case["depth"], case["sigma"]
    at = np.array([a for a, _ in case["inspections"]])
    speed = np.full(hours.size, op.speed_rpm)
    loglik = gaussian_loglik(FALLBACK_GRID_UM, depth, np.stack([depth - 1.96 * sigma, depth + 1.96 * sigma], axis=1))
    obs = Observations(group_records(table, hours, speed, case["torque"], FALLBACK_GRID_UM, loglik),
                       at, np.array([d for _, d in case["inspections"]]), np.ones(at.size), np.ones(at.size, dtype=np.intp))
    now = float(max(hours.max(), at.max(initial=0.0)))
    p = update(table, obs, now, LIMIT_UM, recent_load_factor(table, hours, speed, case["torque"], now, (op.speed_rpm, op.torque_nm)),
               future_load_log_sigma=recent_load_spread(table, hours, speed, case["torque"], now))
    truth = m["limit_h"] - now
    med, (lo, hi) = p.hours_to_limit.median, p.hours_to_limit.ci90
    return {"err": abs(med - truth) / truth, "covered": lo <= truth <= (math.inf if hi is None else hi),
            "chance": {tol: own_chance(med, lo, hi, tol) for tol in (0.10, 0.15)}}


def oracle(seeds: range) -> list[str]:
    """The same cases on the update directly: with the service's table (it must give the API's
    counts) and with a table built at each machine's own friction coefficient (a twin without the
    friction mismatch): rows of counts, each with the count its posteriors' own widths expect."""
    box, pair, op, geom = paper()
    grid, wear_settings = table_settings(Settings())
    service_table = tabulate_wear_rate(geom, pair, op, box.lubricant, grid, wear_settings)
    cases = (("one", 300.0, INSPECTION_HOURS[:1], 0.15), ("two", 500.0, INSPECTION_HOURS, 0.10), ("none", 300.0, (), 0.15))
    found: dict[str, dict[str, list[dict]]] = {"service": {c[0]: [] for c in cases}, "own": {c[0]: [] for c in cases}}
    for seed in seeds:
        m = truth_of(seed)
        own = tabulate_wear_rate(geom, pair, op, box.lubricant, replace(grid, friction_factors=(1.0,)),
                                 replace(wear_settings, friction_coefficient=m["friction"]))
        for name, until_h, inspect_at, _ in cases:
            found["service"][name].append(direct_case(service_table, m, until_h, inspect_at))
            found["own"][name].append(direct_case(own, m, until_h, inspect_at))
        print(seed, "oracle", {k: round(v[-1]["err"], 3) for k, v in found["own"].items()}, flush=True)
    rows = []
    for label, key in (("the service's table (friction 0.05)", "service"), ("a table at the machine's own friction", "own")):
        cells = [f"{sum(r['err'] <= tol for r in found[key][name])} / {len(seeds)} and "
                 f"{sum(r['covered'] for r in found[key][name])} / {len(seeds)} "
                 f"(expected {sum(r['chance'][tol] for r in found[key][name]):.1f})" for name, _, _, tol in cases]
        rows.append(f"| {seeds.start}-{seeds.stop - 1} | {label} | " + " | ".join(cells) + " |")
    return rows


def skewed_profiles(measured: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Likelihood rows on LOGLIK_GRID_UM of a split normal at ``measured``: 0.6 sigma below
    it, 1.4 sigma above (not quadratic, as the stored profiles are not)."""
    x = LOGLIK_GRID_UM[None, :] - measured[:, None]
    return np.where(x > 0, -0.5 * (x / (1.4 * sigma[:, None])) ** 2, -0.5 * (x / (0.6 * sigma[:, None])) ** 2)


def latency(client: TestClient, admin: str, settings: Settings, profiles: bool) -> dict:
    """The prognosis's answer times for 10,000 records and 5 inspections: records with the
    Gaussian fallback, or with stored likelihood profiles (``profiles``)."""
    load = os.getloadavg()
    r = client.post("/api/v1/assets", json={"name": f"big{int(profiles)}", "preset": PRESET}, headers={"X-API-Key": admin})
    asset_id = r.json()["id"]
    rng = np.random.default_rng(5)
    hours = np.arange(1.0, 10001.0)
    depth = 20.0 * (hours / 10000.0) ** 0.55
    sigma = 0.5 + 0.1 * depth
    measured = depth + sigma * rng.normal(size=hours.size)
    t = time.perf_counter()
    add_records(settings, asset_id, hours, 491.7 * rng.uniform(0.75, 1.25, hours.size), measured, sigma,
                skewed_profiles(measured, sigma) if profiles else None)
    fill_s = time.perf_counter() - t
    for at in (1000.0, 3000.0, 5000.0, 7000.0, 9000.0):
        made = client.post(f"/api/v1/assets/{asset_id}/inspections", headers={"X-API-Key": admin}, json={
            "inspected_at": (T0 + timedelta(hours=at)).isoformat(), "operating_hours": at,
            "max_wear_depth_um": float(20.0 * (at / 10000.0) ** 0.55), "uncertainty_um": 1.0, "member": "driven",
            "method": "replica"})
    out = {"fill_s": fill_s, "load": load}
    t = time.perf_counter()
    r = client.get(f"/api/v1/assets/{asset_id}/prognosis", headers={"X-API-Key": admin})
    assert r.status_code == 200, r.text
    out["first_s"] = time.perf_counter() - t  # the record arrays built from the 10,000 rows
    # the update's own cost: each change of an inspection (here its note) is a new input
    times = []
    for k in range(20):
        client.patch(f"/api/v1/assets/{asset_id}/inspections/{made.json()['id']}", headers={"X-API-Key": admin},
                     json={"note": f"revision {k}"})
        t = time.perf_counter()
        r = client.get(f"/api/v1/assets/{asset_id}/prognosis", headers={"X-API-Key": admin})
        times.append(time.perf_counter() - t)
        assert r.status_code == 200, r.text
    out["prognosis_update"] = (float(np.percentile(times, 50)) * 1e3, float(np.percentile(times, 95)) * 1e3)
    for label, url in (("prognosis", f"/api/v1/assets/{asset_id}/prognosis"), ("wear_rate", f"/api/v1/assets/{asset_id}/wear-rate")):
        client.get(url, headers={"X-API-Key": admin})  # warm
        times = []
        for _ in range(40):
            t = time.perf_counter()
            r = client.get(url, headers={"X-API-Key": admin})
            times.append(time.perf_counter() - t)
            assert r.status_code == 200, r.text
        out[label] = (float(np.percentile(times, 50)) * 1e3, float(np.percentile(times, 95)) * 1e3)
    out["inputs"] = client.get(f"/api/v1/assets/{asset_id}/prognosis", headers={"X-API-Key": admin}).json()["inputs"]
    # a new record is a new input of the records' part too: its row is read and appended to the kept arrays
    times = []
    for k in range(20):
        at = np.array([10001.0 + k])
        new = 20.0 * (at / 10000.0) ** 0.55
        add_records(settings, asset_id, at, np.array([491.7]), new, np.array([2.5]),
                    skewed_profiles(new, np.array([2.5])) if profiles else None)
        t = time.perf_counter()
        r = client.get(f"/api/v1/assets/{asset_id}/prognosis", headers={"X-API-Key": admin})
        times.append(time.perf_counter() - t)
        assert r.status_code == 200, r.text
    out["prognosis_record"] = (float(np.percentile(times, 50)) * 1e3, float(np.percentile(times, 95)) * 1e3)
    return out


def accuracy(client: TestClient, admin: str, settings: Settings, seeds: range) -> tuple[str, str]:
    """The three cases and the linear fit on the machines of ``seeds``: (summary rows, machine table)."""
    rows = []
    for seed in seeds:
        m = truth_of(seed)
        one = run_case(client, admin, settings, m, f"m{seed}-one", 300.0, INSPECTION_HOURS[:1])
        two = run_case(client, admin, settings, m, f"m{seed}-two", 500.0, INSPECTION_HOURS)
        none = run_case(client, admin, settings, m, f"m{seed}-none", 300.0, ())
        rows.append((m, one, two, none))
        print(seed, f"s={m['scale']:.2f} limit at {m['limit_h']:.0f} h", {k: round(v["err"], 3) for k, v in
                                                                           (("one", one), ("two", two), ("none", none))}, flush=True)

    def count(idx: int, tol: float, bold: str = "") -> str:
        within = sum(1 for r in rows if r[idx]["err"] <= tol)
        covered = sum(1 for r in rows if r[idx]["covered"])
        expected = sum(r[idx]["chance"][tol] for r in rows)
        return f"{bold}{within} / {len(rows)}{bold} | {bold}{covered} / {len(rows)}{bold} | {expected:.1f}"

    def fmt(x: float | None) -> str:
        return "beyond" if x is None else f"{x:.0f}"

    name = f"seeds {seeds.start}-{seeds.stop - 1}"
    linear = sum(1 for r in rows if r[1]["linear_err"] is not None and r[1]["linear_err"] <= 0.15)
    summary = [f"| {name} | twin + inspection at 300 h (15 %) | {count(1, 0.15, '**')} |",
               f"| {name} | twin + inspections at 300 h and 500 h (10 %) | {count(2, 0.10, '**')} |",
               f"| {name} | twin, no inspection, at 300 h (15 %) | {count(3, 0.15)} |",
               f"| {name} | linear fit of the vibration depths at 300 h (GET .../wear-rate, 15 %) | {linear} / {len(rows)} | - | - |"]
    lines = ["| machine | true s | friction | gain of its records | limit at h | truth from 300 h | twin + 1 inspection: median [90 %] | err | "
             "twin, no inspection: median [90 %] | err | linear fit | err | truth from 500 h | twin + 2 inspections: median [90 %] | err |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m, one, two, none in rows:
        lines.append(f"| {m['seed']} | {m['scale']:.2f} | {m['friction']:.3f} | {m['gain']:+.3f} | {m['limit_h']:.0f} | {one['truth']:.0f} | "
                     f"{fmt(one['median'])} [{fmt(one['lo'])}, {fmt(one['hi'])}] | {one['err']:.1%} | "
                     f"{fmt(none['median'])} [{fmt(none['lo'])}, {fmt(none['hi'])}] | {none['err']:.1%} | "
                     f"{fmt(one['linear'])} | {'-' if one['linear_err'] is None else format(one['linear_err'], '.1%')} | "
                     f"{two['truth']:.0f} | {fmt(two['median'])} [{fmt(two['lo'])}, {fmt(two['hi'])}] | {two['err']:.1%} |")
    return "\n".join(summary), "\n".join(lines)


#: The wear-rate scale of the records of --part many.
MANY_SCALE = 0.25


def many_case(table: WearRateTable, op, seed: int, shape: str, n: int, step_h: float) -> dict:
    """One --part many record set: n records ``step_h`` apart from the table's law at MANY_SCALE,
    nominal friction and speed, torque x0.75-1.25 a day, each record's likelihood profile Gaussian
    (0.5 um, on the fallback's grid) or skewed (split normal, 0.3 um below its mode and 0.8 um
    above, the measured depth drawn from it, on the stored profiles' 0.1 um spacing)."""
    rng = np.random.default_rng(seed)
    hours = np.arange(1, n + 1) * step_h
    per_day = max(1, int(24 / step_h))
    torque = op.torque_nm * np.repeat(rng.uniform(0.75, 1.25, n // per_day + 1), per_day)[:n]
    speed = np.full(n, op.speed_rpm)
    rho = table.load_factor(speed, torque)
    run = np.concatenate([rho[:1], rho[:-1]])  # an interval runs at the point of the record before it
    depth = integrate_segments(table, np.diff(hours, prepend=0.0), run, np.array([MANY_SCALE]))[0]
    if shape == "Gaussian":
        measured = depth + 0.5 * rng.normal(size=n)
        grid = FALLBACK_GRID_UM
        loglik = gaussian_loglik(grid, measured, np.stack([measured - 0.98, measured + 0.98], axis=1))
    else:
        below, above = 0.3, 0.8
        measured = depth + np.where(rng.random(n) < below / (below + above), -below, above) * np.abs(rng.normal(size=n))
        grid = np.arange(0.0, 40.05, 0.1)
        x = grid[None, :] - measured[:, None]
        loglik = np.where(x > 0, -0.5 * (x / below) ** 2, -0.5 * (x / above) ** 2)
    now = float(hours[-1])
    return {"hours": hours, "speed": speed, "torque": torque, "depth": depth, "grid": grid, "loglik": loglik, "now": now,
            "future": recent_load_factor(table, hours, speed, torque, now, (op.speed_rpm, op.torque_nm)),
            "spread": recent_load_spread(table, hours, speed, torque, now)}


def many_update(table: WearRateTable, case: dict, max_groups: int) -> tuple:
    """The update of a --part many case with no inspection, its records in at most ``max_groups``
    groups: (the groups, the prognosis, the update's time in ms)."""
    import twin.prognosis as tp

    kept = tp.MAX_GROUPS  # the group limit is a module constant of the update; set for this call alone
    tp.MAX_GROUPS = max_groups
    try:
        groups = group_records(table, case["hours"], case["speed"], case["torque"], case["grid"], case["loglik"])
        obs = Observations(groups, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.intp))
        t = time.perf_counter()
        p = update(table, obs, case["now"], LIMIT_UM, case["future"], future_load_log_sigma=case["spread"])
        return groups, p, (time.perf_counter() - t) * 1e3
    finally:
        tp.MAX_GROUPS = kept


def many_records() -> tuple[list[str], list[str]]:
    """The known fault with many records (docs/model.md), through the update: two seeds grouped as
    the service groups them and into fewer and more groups (rows of the first table), and the
    service's grouping on 12 more seeds (rows of the coverage table)."""
    from twin.prognosis import MAX_GROUPS

    box, pair, op, geom = paper()
    grid, wear_settings = table_settings(Settings())
    table = tabulate_wear_rate(geom, pair, op, box.lubricant, grid, wear_settings)
    rows = []
    for seed, shape, n, step_h, cases in ((seed, shape, *size) for seed in (5, 6) for shape in ("Gaussian", "skewed")
                                          for size in ((1000, 10.0, (1024, MAX_GROUPS)), (10_000, 1.0, (MAX_GROUPS, 32, 128)))):
        case = many_case(table, op, seed, shape, n, step_h)
        for max_groups in cases:
            groups, p, took_ms = many_update(table, case, max_groups)
            lo, hi = p.wear_rate_scale.ci90
            sizes = np.diff(np.append(groups.starts, n))
            rows.append(f"| {seed} | {shape} | {n:,} every {step_h:g} h | {groups.span_hours.size} of {sizes[0]}-{sizes.max()}"
                        f"{' (the service)' if max_groups == MAX_GROUPS else ''} | "
                        f"{p.wear_rate_scale.median:.3f} [{lo:.3f}, {hi:.3f}] | {'yes' if lo <= MANY_SCALE <= hi else 'no'} | "
                        f"{p.expected_depth_um.median:.2f} | {case['depth'][-1]:.2f} | {took_ms:.0f} |")
            print(rows[-1], flush=True)
    coverage = []
    seeds = range(7, 19)
    for shape, n, step_h in (("Gaussian", 10_000, 1.0), ("skewed", 10_000, 1.0), ("Gaussian", 1000, 10.0), ("skewed", 1000, 10.0)):
        held, errors, depth_held = 0, [], 0
        for seed in seeds:
            case = many_case(table, op, seed, shape, n, step_h)
            _, p, _ = many_update(table, case, MAX_GROUPS)
            lo, hi = p.wear_rate_scale.ci90
            held += lo <= MANY_SCALE <= hi
            errors.append(p.wear_rate_scale.median / MANY_SCALE - 1.0)
            dlo, dhi = p.expected_depth_um.ci90
            depth_held += dlo <= case["depth"][-1] <= dhi
        coverage.append(f"| {shape} | {n:,} every {step_h:g} h | {held} / {len(seeds)} | {depth_held} / {len(seeds)} | "
                        f"{np.mean(errors):+.1%} | {np.max(np.abs(errors)):.1%} |")
        print(coverage[-1], flush=True)
    return rows, coverage


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--part", choices=("all", "accuracy", "latency", "oracle", "many"), default="all",
                        help="all: accuracy and latency; oracle: the accuracy cases with the twin at each machine's own "
                             "friction; many: the known fault with many records")
    parser.add_argument("--seed-sets", type=int, nargs="+", default=[0, 10, 20], metavar="FIRST",
                        help=f"first seed of each set of {MACHINES} machines (default: 0 10 20, i.e. seeds 0-9, 10-19 and 20-29)")
    args = parser.parse_args()
    command = " ".join(["`.venv/bin/python benchmarks/bench_prognosis.py", *sys.argv[1:]]) + "`"
    if args.part == "many":
        load = os.getloadavg()
        rows, coverage = many_records()
        body = f"""Command: {command}. The known fault with many records (docs/model.md): records drawn from the
service table's own wear law at s = 0.25 (nominal friction and speed, torque x0.75-1.25 a day, no
inspection), each record's likelihood profile Gaussian (0.5 um, on the fallback's 0.5 um grid) or skewed (split
normal, 0.3 um below its mode and 0.8 um above, the measured depth drawn from it, on a 0.1 um grid), through
`twin.prognosis.update`, grouped as the service groups them and into fewer and more groups (groups of a to b
records). Target: s recovered, its 90 % interval holding 0.25. Load average {load[0]:.1f} before and
{os.getloadavg()[0]:.1f} after, on 2 cores.

| seed | profiles | records | groups of records | s median [90 %] | interval holds 0.25 | depth now (um) | true depth now (um) | update (ms) |
|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

The service's grouping on seeds 7-18, the same records otherwise. Target: 90 % intervals holding the truth
in about 90 % of the seeds.

| profiles | records | s interval holds 0.25 | depth-now interval holds the truth | mean error of the s median | largest |
|---|---|---|---|---|---|
{chr(10).join(coverage)}"""
        write_section("Twin prognosis: many records (bench_prognosis.py --part many)", body)
        print(body)
        return
    if args.part == "oracle":
        rows = [row for first in args.seed_sets for row in oracle(range(first, first + MACHINES))]
        body = f"""Command: {command}. The accuracy cases of "Twin prognosis" on `twin.prognosis.update` directly,
with the inputs the service gives it: once with the service's wear-rate table (the same counts as through
the API) and once with a table built at each machine's own friction coefficient and no friction dimension,
i.e. a twin without the friction mismatch. Cells: median within tolerance and 90 % interval covering the truth,
and in brackets the count expected within tolerance by the posterior's own width (as in "Twin prognosis": the
sum over the machines of each posterior's own chance, log-normal through its median and 90 % interval, that
the truth lies within the tolerance; what a calibrated posterior of that width scores, whatever the truth).

| seeds | twin's table | one inspection at 300 h (15 %) | two, 300 h and 500 h (10 %) | no inspection (15 %) |
|---|---|---|---|---|
{chr(10).join(rows)}"""
        write_section("Twin prognosis: the friction mismatch (bench_prognosis.py --part oracle)", body)
        print(body)
        return
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", cache_dir=Path(tmp) / "cache",
                            database_url=f"sqlite:///{tmp}/bench.db", analysis_workers=0)
        upgrade(settings.database)
        engine = make_engine(settings.database)
        sessions = service_sessions(settings, engine)
        with sessions() as s:
            admin = create_key(s, "bench-admin", "admin")
        with TestClient(create_app(settings), base_url="http://localhost", client=("127.0.0.1", 50000)) as client:
            r = client.post("/api/v1/assets", json={"name": "table", "preset": PRESET}, headers={"X-API-Key": admin})
            t, table_load = time.perf_counter(), os.getloadavg()[0]
            build_table(sessions, r.json()["id"], settings)
            table_s = time.perf_counter() - t
            print(f"wear-rate table built in {table_s:.1f} s", flush=True)
            sets = [accuracy(client, admin, settings, range(first, first + MACHINES))
                    for first in (args.seed_sets if args.part in ("all", "accuracy") else [])]
            lat = [latency(client, admin, settings, profiles) for profiles in (False, True)] if args.part in ("all", "latency") else None
        engine.dispose()
    if sets:
        body = f"""Command: {command} (paper GB2 stage 1, wear limit {LIMIT_UM:g} um;
wear-rate table: the service default grid, 3 speeds x 5 torques and the reference point at 4 more friction
coefficients, 20 x 12 cells, built in {table_s:.0f} s at a load average of {table_load:.1f}).
Machines: s ~ log-normal(0, 0.5), friction 0.05 x log-normal(0, 0.2),
true wear `simulate_wear` under the machine's own torque history (uniform +-25 %, new every 24 h, worn profile
carried); records every 24 h. **The vibration estimates come from a model of the estimator's error, not the
vibration pipeline** (from bench_closed_loop.py's mismatch figures: per machine N(0, 0.3 um) + N(0, 5 %) of the
depth, per record N(0, 0.2 um + 3 % of depth); stored as depth and 95 % interval, so the service's Gaussian
fallback likelihood is what is used). Profilometer inspections (1 um) of the driven member, the deeper one.
Each machine's record and inspection errors are drawn once and shared by its three cases, so the cases differ
only in the inspections they see. Truth: hours from the prognosis time until `simulate_wear` crosses the limit.
Last column: the sum over the machines of the chance, by each prognosis's own posterior (log-normal through its
median and 90 % interval), that the truth lies within the tolerance: what a calibrated posterior of that width
expects to score, whatever the truth.

| seeds | case (tolerance) | median within tolerance | 90 % interval covers | expected within tolerance by the posterior's own width |
|---|---|---|---|---|
{chr(10).join(summary for summary, _ in sets)}

{(chr(10) * 2).join(table for _, table in sets)}"""
        write_section("Twin prognosis (bench_prognosis.py)", body)
        print(body)
    if lat is not None:
        fallback, stored = lat
        body = f"""Command: {command}; in-process HTTP client, SQLite, {fallback['inputs']['records']} records and
{fallback['inputs']['inspections']} inspections, 40 calls each after one warm-up (20 for each update row), same run. Two
assets: the records' likelihoods the Gaussian fallback (depth and 95 % interval only), or stored profiles
(`wear.loglik` on the curve's 0-30 um grid, skewed, so that the update reads their non-quadratic rest too):

| request | fallback p50 ms | p95 ms | stored profiles p50 ms | p95 ms |
|---|---|---|---|---|
| `GET .../prognosis` (the cached summary: inputs unchanged) | {fallback['prognosis'][0]:.1f} | **{fallback['prognosis'][1]:.1f}** | {stored['prognosis'][0]:.1f} | **{stored['prognosis'][1]:.1f}** |
| `GET .../prognosis` after each inspection change (the update runs on the kept record arrays) | {fallback['prognosis_update'][0]:.0f} | **{fallback['prognosis_update'][1]:.0f}** | {stored['prognosis_update'][0]:.0f} | **{stored['prognosis_update'][1]:.0f}** |
| `GET .../prognosis` after each new record (the update runs, the new row read and appended to the kept record arrays; 20 calls) | {fallback['prognosis_record'][0]:.0f} | {fallback['prognosis_record'][1]:.0f} | {stored['prognosis_record'][0]:.0f} | {stored['prognosis_record'][1]:.0f} |
| baseline `GET .../wear-rate` over the same rows | {fallback['wear_rate'][0]:.0f} | {fallback['wear_rate'][1]:.0f} | {stored['wear_rate'][0]:.0f} | {stored['wear_rate'][1]:.0f} |

The first `GET .../prognosis` of each asset builds its record arrays from the 10,000 rows: {fallback['first_s']:.1f} s with
the fallback, {stored['first_s']:.1f} s with stored profiles. `uptime` load average {fallback['load'][0]:.1f} before,
{os.getloadavg()[0]:.1f} after, on {os.cpu_count()} cores shared with other jobs. (Filling the 10,000 rows took
{fallback['fill_s']:.0f} s and {stored['fill_s']:.0f} s.)"""
        write_section("Twin prognosis latency (bench_prognosis.py)", body)
        print(body)


if __name__ == "__main__":
    main()
