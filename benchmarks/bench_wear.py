"""Benchmark: the full mixed-EHL wear simulation to 720 h for paper-gb2-stage1.

Measures wall time and peak traced memory of the default run, and the convergence of the 720 h
maximum depth as the grid and the wear-update increment are refined. Baseline, in the same run:
the same simulation to 1e-9 h (grid layout, the dry Archard reference and a single wear update:
the no-feedback estimate a plain Archard script makes), so the ratio measures what the load
redistribution over the hours costs, independent of machine speed.

    .venv/bin/python benchmarks/bench_wear.py
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import best_of, write_section  # noqa: E402

from twin.geometry import mesh_geometry  # noqa: E402
from twin.presets import preset  # noqa: E402
from twin.wear import WearSettings, simulate_wear  # noqa: E402

BUDGET_S = 10.0
HOURS = [180, 360, 540, 720]



def main() -> None:
    box = preset("paper-gb2-stage1")
    pair = box.stage(0)
    geom, op, lub = mesh_geometry(pair), box.stage_operating_point(0), box.lubricant
    default = WearSettings()

    simulate_wear(geom, pair, op, lub, [1.0], default)  # warm caches and imports
    t_base, _ = best_of(5, lambda: simulate_wear(geom, pair, op, lub, [1e-9], default))
    t_full, result = best_of(3, lambda: simulate_wear(geom, pair, op, lub, HOURS, default))
    tracemalloc.start()
    simulate_wear(geom, pair, op, lub, HOURS, default)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    rows = []
    for label, s in [
        ("default", default),
        ("grid x2", WearSettings(profile_cells=2 * default.profile_cells, width_cells=2 * default.width_cells)),
        ("increment / 2", WearSettings(max_increment_m=default.max_increment_m / 2)),
        ("increment / 4", WearSettings(max_increment_m=default.max_increment_m / 4)),
        ("grid x2, increment / 2", WearSettings(profile_cells=2 * default.profile_cells,
                                                width_cells=2 * default.width_cells,
                                                max_increment_m=default.max_increment_m / 2)),
    ]:
        t0 = time.perf_counter()
        r = simulate_wear(geom, pair, op, lub, HOURS, s)
        rows.append((label, s, r, time.perf_counter() - t0))
    ref = rows[0][2].max_depth_m[-1]

    depth = ", ".join(f"{h} h: {d * 1e6:.2f}" for h, d in zip(HOURS, result.max_depth_m))
    lines = [
        "Command: `.venv/bin/python benchmarks/bench_wear.py`",
        "",
        f"- Full wear simulation to 720 h (outputs at {HOURS} h), default grid "
        f"{default.profile_cells} x {default.width_cells} nodes (profile x width) per flank, both flanks: "
        f"**{t_full:.3f} s** (best of 3; budget {BUDGET_S:.0f} s: {'met' if t_full < BUDGET_S else 'MISSED'}), "
        f"{result.updates} wear updates (mean interval {result.mean_update_cycles:.3g} mesh cycles).",
        f"- Baseline in the same run: the same simulation to 1e-9 h (layout, dry reference, one update: the "
        f"no-feedback estimate), {t_base * 1e3:.1f} ms; "
        f"ratio full / baseline = **{t_full / t_base:.1f}**.",
        f"- Peak traced memory (tracemalloc) of the full run: **{peak / 2**20:.1f} MiB**.",
        f"- Maximum depth (um): {depth}; deepest on the {result.max_depth_member} member, "
        f"{result.max_depth_region} region. Dry Archard at 720 h: {result.dry_archard_max_depth_m[-1] * 1e6:.0f} um.",
        "",
        "Convergence of the 720 h maximum depth (target: < 2 % change on refinement):",
        "",
        "| run | grid | max increment per update (um) | updates | depth at 720 h (um) | change vs default | time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, s, r, t in rows:
        d = r.max_depth_m[-1]
        lines.append(f"| {label} | {s.profile_cells} x {s.width_cells} | {s.max_increment_m * 1e6:.4g} | {r.updates} | "
                     f"{d * 1e6:.3f} | {100 * (d / ref - 1):+.2f} % | {t:.2f} |")
    body = "\n".join(lines)
    write_section("Twin I: wear simulation (bench_wear.py)", body)
    print(body)


if __name__ == "__main__":
    main()
