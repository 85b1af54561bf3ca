"""Benchmark: healthy and five worn mesh-stiffness curves for paper-gb2-stage1.

512 points per mesh period, 120 slices (the defaults). The wear maps come from the wear model
(computed first, timed separately). The quadrature is checked in the same run against
scipy.integrate.quad on a sample of contact positions. Baseline, in the same run: the same
per-width stiffness evaluated point by point with scipy.integrate.quad (what a plain script does),
per contact position; the ratio says how much the vectorised Gauss-Legendre tabulation saves.

    .venv/bin/python benchmarks/bench_stiffness.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_section  # noqa: E402

from twin.geometry import mesh_geometry  # noqa: E402
from twin.presets import preset  # noqa: E402
from twin.stiffness import (  # noqa: E402
    FlankWear,
    StiffnessSettings,
    half_tooth_angle_base,
    involute_compliance,
    involute_compliance_quad,
    mesh_stiffness,
    upper_section_angle,
)
from twin.wear import simulate_wear  # noqa: E402

BUDGET_S = 2.0
HOURS = [144, 288, 432, 576, 720]


def main() -> None:
    box = preset("paper-gb2-stage1")
    pair = box.stage(0)
    geom, op = mesh_geometry(pair), box.stage_operating_point(0)
    settings = StiffnessSettings()

    t0 = time.perf_counter()
    wear = simulate_wear(geom, pair, op, box.lubricant, HOURS)
    t_wear = time.perf_counter() - t0
    flanks = [FlankWear(wear.profile_s_m, wear.width_z_m, wear.depth_m[i]) for i in range(len(HOURS))]

    mesh_stiffness(geom, pair, op, settings)  # warm-up
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        curves = [mesh_stiffness(geom, pair, op, settings)] + [mesh_stiffness(geom, pair, op, settings, wear=f)
                                                              for f in flanks]
        runs.append(time.perf_counter() - t0)
    t_curves = min(runs)

    # quadrature check and baseline: both members, a sample of contact positions
    e, nu = pair.driver.material.youngs_modulus_pa, pair.driver.material.poisson_ratio
    worst, n_points, t_quad, t_gl = 0.0, 0, 0.0, 0.0
    for member in (0, 1):
        rb, rf = geom.base_radius_m[member], geom.root_radius_m[member]
        gear = pair.driver if member == 0 else pair.driven
        a2 = half_tooth_angle_base(gear.teeth, geom.profile_shift[member], geom)
        a_up = upper_section_angle(rb, rf, a2)
        s = np.linspace(geom.path_start_m, geom.path_end_m, 25)
        rho = s if member == 0 else geom.line_of_action_m - s
        a1 = rho / rb - a2
        t0 = time.perf_counter()
        ref = np.array([involute_compliance_quad(x, a2, a_up, e, nu) for x in a1]).T
        t_quad += time.perf_counter() - t0
        ours = np.array(involute_compliance(a1, a2, a_up, rb, e, nu, nodes=settings.quadrature_nodes))
        # per-position cost at the size the model uses: the whole stiffness table at once
        table = np.linspace(a1.min(), a1.max(), settings.table_points)
        t0 = time.perf_counter()
        involute_compliance(table, a2, a_up, rb, e, nu, nodes=settings.quadrature_nodes)
        t_gl += (time.perf_counter() - t0) * a1.size / table.size
        worst = max(worst, float(np.max(np.abs(ours / ref - 1))))
        n_points += a1.size

    lines = [
        "Command: `.venv/bin/python benchmarks/bench_stiffness.py`",
        "",
        f"- Healthy + {len(HOURS)} worn curves ({', '.join(map(str, HOURS))} h), {settings.points_per_mesh} points "
        f"per mesh period, {settings.slices} slices, {settings.quadrature_nodes}-node Gauss-Legendre, "
        f"{settings.table_points}-point stiffness table: **{t_curves:.3f} s** in total (best of 3; budget "
        f"{BUDGET_S:.0f} s: {'met' if t_curves < BUDGET_S else 'MISSED'}).",
        f"- The wear maps themselves (wear simulation to 720 h, timed apart): {t_wear:.2f} s.",
        f"- Quadrature vs `scipy.integrate.quad` (epsrel 1e-12) on {n_points} contact positions, bending, shear "
        f"and axial integrals of both members: largest relative difference **{worst:.2e}** (target < 1e-6).",
        f"- Baseline in the same run: scipy.quad per contact position {1e3 * t_quad / n_points:.2f} ms vs "
        f"vectorised Gauss-Legendre over the {settings.table_points}-point table {1e6 * t_gl / n_points:.2f} us: "
        f"ratio **{t_quad / t_gl:.0f}x**.",
        "",
        "| hours | max wear (um) | mean (N/m) | max (N/m) | min (N/m) | p-p / mean | static TE mean (um) |",
        "|---|---|---|---|---|---|---|",
    ]
    for h, d, r in zip([0] + HOURS, [0.0] + [f.max_depth_m for f in flanks], curves):
        lines.append(f"| {h} | {d * 1e6:.2f} | {r.mean_n_per_m:.5e} | {r.max_n_per_m:.4e} | {r.min_n_per_m:.4e} | "
                     f"{r.peak_to_peak_ratio:.4f} | {r.static_te_m.mean() * 1e6:.3f} |")
    body = "\n".join(lines)
    write_section("Twin II: mesh stiffness (bench_stiffness.py)", body)
    print(body)


if __name__ == "__main__":
    main()
