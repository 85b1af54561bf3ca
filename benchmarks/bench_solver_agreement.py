"""Benchmark: where time marching settles to a period-1 response with contact lost for more than
10 % of the mesh period, the Newton-shooting solver and time marching agree on harmonics 1-4
(target: within 1 %). The cases: the spur rig of benchmarks/gearbox_generator.py (32/80, m 1.5 mm,
b 12 mm, 1800 rpm, gear file at 5 N m) at 2.5 and 5 N m over wear depths 0.5-20 um, 1024 RK4 steps
per mesh period (the curves' setting).

Reference (the baseline, same run): RK4 time marching from rest until harmonics 1-4 change by less
than 1e-6 (relative) per mesh period, at most 200 periods; contact lost = the fraction of the period
in which at least one slice of the path is open, on the marched response.

    .venv/bin/python benchmarks/bench_solver_agreement.py
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402
from gearbox_generator import rig  # noqa: E402

from twin.curves import CurveSettings, excitations, wear_states  # noqa: E402
from twin.dynamics import default_dynamics_spec  # noqa: E402
from twin.errors import TwinError  # noqa: E402
from twin.geometry import mesh_geometry  # noqa: E402
from twin.marching import time_march  # noqa: E402
from twin.shooting import steady_response  # noqa: E402
from twin.gear_file import gearbox_from_dict  # noqa: E402

DEPTHS_UM = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0)
TORQUES_NM = (2.5, 5.0)


def main() -> None:
    box = gearbox_from_dict(rig(5.0))
    pair, op0 = box.stage(0), box.stage_operating_point(0)
    geom = mesh_geometry(pair)
    spec = default_dynamics_spec(geom, pair)
    states = wear_states(geom, pair, op0, box.lubricant, depths_m=[d * 1e-6 for d in DEPTHS_UM])
    excs = excitations(geom, pair, op0, states, CurveSettings())
    g = np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0])  # spur: delta_N = y_g - y_p + d
    rows = []
    for torque in TORQUES_NM:
        op = replace(op0, torque_nm=torque)
        for depth, exc in zip(DEPTHS_UM, excs):
            t0 = time.process_time()
            new = steady_response(exc, spec, geom, pair, op)
            t_new = time.process_time() - t0
            t0 = time.process_time()
            try:
                ref = time_march(exc, spec, geom, pair, op, tolerance=1e-6, max_periods=200)
            except TwinError:
                ref = None
            t_ref = time.process_time() - t0
            if ref is None:
                rows.append((torque, depth, new, None, t_new, t_ref, float("nan"), float("nan")))
                continue
            delta = g @ ref.displacement_m
            lost = float(np.mean(np.any((exc.stiffness_n[::2] > 0) & (exc.gap_n[::2] >= delta[:, None]), axis=1)))
            diff = float(np.max(np.abs(new.harmonics() / ref.harmonics() - 1)))
            rows.append((torque, depth, new, ref, t_new, t_ref, lost, diff))
            print(f"{torque} N m {depth} um: {new.solver} / marched {ref.periods} periods, lost {lost:.2f}, "
                  f"diff {diff:.1e}", flush=True)

    lines = ["Command: `.venv/bin/python benchmarks/bench_solver_agreement.py` (CPU seconds, time.process_time)", "",
             "| torque | depth um | new solver | periodic | new CPU s | marching: periods (CPU s) | contact lost, share of the period | harmonics 1-4 max rel. diff |",
             "|---|---|---|---|---|---|---|---|"]
    checked = worst = 0.0
    count = 0
    for torque, depth, new, ref, t_new, t_ref, lost, diff in rows:
        marched = "did not settle in 200" if ref is None else f"{ref.periods} ({t_ref:.1f})"
        lines.append(f"| {torque:g} N m | {depth:g} | {new.solver} | {new.periodic} | {t_new:.2f} | {marched} | "
                     f"{lost:.2f} | {diff:.1e} |")
        if ref is not None and lost > 0.10:
            count += 1
            worst = max(worst, diff)
    checked = count
    lines += ["", f"- Cases where marching settled period-1 with contact lost > 10 % of the period: {checked}; "
              f"largest difference on harmonics 1-4: {worst:.1e} (target 1 %: {'met' if worst < 0.01 else 'MISSED'})."]
    body = "\n".join(lines)
    write_section("Light-load solver: Newton shooting against time marching (bench_solver_agreement.py)", body)
    print(body)


if __name__ == "__main__":
    main()
