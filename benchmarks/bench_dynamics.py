"""Benchmark: the periodic steady-state solver against time marching, and the twin-curve budgets,
for paper-gb2-stage1 at the test condition.

Baseline, in the same run: the reference integrator, vectorised fixed-step RK4 at T_m/1024 from
rest, marched until the sensor's harmonic amplitudes 1..4 change by less than 0.1 % from one mesh
period to the next. The periodic solver works on the same RK4 step (the one-period map's fixed
point), so "equal accuracy" means agreement with the marched answer, reported per state.

    .venv/bin/python benchmarks/bench_dynamics.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from rich.progress import Progress

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402

from twin.curves import CurveSettings, curve_grid, excitations, twin_curve, wear_states  # noqa: E402
from twin.dynamics import default_dynamics_spec  # noqa: E402
from twin.geometry import mesh_geometry  # noqa: E402
from twin.marching import time_march  # noqa: E402
from twin.presets import preset  # noqa: E402
from twin.shooting import steady_response  # noqa: E402

HOURS = [0, 180, 360, 540, 720]
CURVE_BUDGET_S, GRID_BUDGET_S = 5.0, 120.0


def main() -> None:
    box = preset("paper-gb2-stage1")
    pair = box.stage(0)
    geom, op, lub = mesh_geometry(pair), box.stage_operating_point(0), box.lubricant
    spec = default_dynamics_spec(geom, pair)
    settings = CurveSettings()  # 1024 RK4 steps per mesh period

    states = wear_states(geom, pair, op, lub, hours=HOURS)
    excs = excitations(geom, pair, op, states, settings)
    rows = []
    for h, exc in zip(HOURS, excs):
        t0 = time.perf_counter()
        periodic = steady_response(exc, spec, geom, pair, op)
        t_p = time.perf_counter() - t0
        t0 = time.perf_counter()
        marched = time_march(exc, spec, geom, pair, op, tolerance=1e-3)
        t_m = time.perf_counter() - t0
        err = float(np.max(np.abs(periodic.harmonics() / marched.harmonics() - 1)))
        wave = float(np.sqrt(np.mean((periodic.sensor_m_s2 - marched.sensor_m_s2) ** 2) / np.mean(marched.sensor_m_s2**2)))
        rows.append((h, t_p, t_m, marched.periods, err, wave, periodic.solver))

    t0 = time.perf_counter()
    curve_states = wear_states(geom, pair, op, lub, hours=HOURS)
    curve = twin_curve(geom, pair, op, lub, curve_states, spec, settings=settings)
    t_curve = time.perf_counter() - t0

    speeds = np.linspace(0.5, 1.5, 10) * op.speed_rpm
    torques = np.linspace(0.2, 1.2, 10) * op.torque_nm
    t0 = time.perf_counter()
    with Progress(transient=True) as bar:
        task = bar.add_task("10 x 10 grid", total=1.0)
        grid = curve_grid(geom, pair, op, lub, curve_states, spec, speeds, torques, settings=settings,
                          progress=lambda f: bar.update(task, completed=f))
    t_grid = time.perf_counter() - t0

    ratios = [m / p for _, p, m, *_ in rows]
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_dynamics.py`",
        "",
        "Periodic steady-state solver (shooting on the exact RK4 one-period map) vs the reference time",
        "marching (RK4 at T_m/1024 from rest until harmonics 1-4 change < 0.1 % per mesh period), per wear state:",
        "",
        "| hours | periodic (s) | time marching (s) | periods marched | speed-up | harmonics 1-4 max rel. diff | waveform RMS diff | solver |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (h, t_p, t_m, n, err, wave, solver), ratio in zip(rows, ratios):
        lines.append(f"| {h} | {t_p:.3f} | {t_m:.2f} | {n} | **{ratio:.0f}x** | {err:.1e} | {wave:.1e} | {solver} |")
    lines += [
        "",
        f"- Speed-up range {min(ratios):.0f}x-{max(ratios):.0f}x (target >= 20x at equal accuracy: "
        f"{'met' if min(ratios) >= 20 else 'MISSED'}).",
        f"- Full 5-state twin curve including wear and stiffness: **{t_curve:.2f} s** "
        f"(budget {CURVE_BUDGET_S:.0f} s: {'met' if t_curve < CURVE_BUDGET_S else 'MISSED'}).",
        f"- 10 x 10 operating-point grid ({speeds[0]:.0f}-{speeds[-1]:.0f} rpm x {torques[0]:.0f}-{torques[-1]:.0f} N m), "
        f"5 wear states each, wear and worn stiffness shared: **{t_grid:.1f} s** "
        f"(budget {GRID_BUDGET_S:.0f} s: {'met' if t_grid < GRID_BUDGET_S else 'MISSED'}).",
        f"- Curve amplitudes (m/s^2, sensor {curve.sensor.label}), harmonic x hours: "
        + "; ".join(f"h{k + 1}: " + ", ".join(f"{a:.4f}" for a in curve.amplitudes_m_s2[k]) for k in range(4)),
        f"- Grid amplitude range of h1: {grid.amplitudes_m_s2[:, :, 0].min():.4f}-{grid.amplitudes_m_s2[:, :, 0].max():.4f} m/s^2.",
    ]
    body = "\n".join(lines)
    write_section("Twin III: dynamics and twin curves (bench_dynamics.py)", body)
    print(body)


if __name__ == "__main__":
    main()
