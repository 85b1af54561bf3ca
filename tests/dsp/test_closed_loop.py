"""The main test of the DSP: the closed loop twin -> synthetic record -> TSA/FFT -> matching.

Figures are printed (pytest -s shows them) and written to benchmarks/RESULTS.md by
benchmarks/bench_closed_loop.py, which runs the same cases.
"""

from __future__ import annotations

import pytest

from tests.dsp.closed_loop import run_cases, summary

MISMATCHES = {
    "bearings +30 %": {"driver_bearing_radial_n_per_m": 6.5e8, "driver_bearing_axial_n_per_m": 6.5e8,
                       "driven_bearing_radial_n_per_m": 6.5e8, "driven_bearing_axial_n_per_m": 6.5e8},
    "bearings -30 %": {"driver_bearing_radial_n_per_m": 3.5e8, "driver_bearing_axial_n_per_m": 3.5e8,
                       "driven_bearing_radial_n_per_m": 3.5e8, "driven_bearing_axial_n_per_m": 3.5e8},
    "mesh damping x2": {"mesh_damping_ratio": 0.14},
    "friction x2": {"friction_coefficient": 0.10},
}
# The alternatives the estimator fits against contain the named mismatches above exactly; these
# lie between or beyond them, so they test the method rather than the alternative set.
OFF_GRID = {
    "friction x1.5, bearings -15 %": {"friction_coefficient": 0.075, "driver_bearing_radial_n_per_m": 4.25e8,
                                      "driver_bearing_axial_n_per_m": 4.25e8, "driven_bearing_radial_n_per_m": 4.25e8,
                                      "driven_bearing_axial_n_per_m": 4.25e8},
    "mesh damping x1.4, friction x0.7": {"mesh_damping_ratio": 0.098, "friction_coefficient": 0.035},
    "friction x2.5": {"friction_coefficient": 0.125},
}


@pytest.mark.contract
def test_closed_loop_same_model(curve_cache) -> None:
    figures = summary(run_cases(20, curve_cache))
    print("\nclosed loop, same model:", figures)
    assert figures["within_20pct_or_1um"] >= 0.90
    assert figures["ci95_coverage"] >= 0.85


#: The mismatch cases `make test` runs (one of the alternatives' own, one between them): each case
#: builds its own twin and analyses 10 records; `make test-all` runs all seven.
IN_FAST_SUBSET = ("friction x2", "friction x1.5, bearings -15 %")


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.contract) if n in IN_FAST_SUBSET else n
                                  for n in sorted(MISMATCHES) + sorted(OFF_GRID)])
def test_closed_loop_model_mismatch(curve_cache, name: str) -> None:
    """The synthesis differs from the twin; the estimate stays within 35 % in >= 80 % of the cases,
    or its interval widens so that it still covers the truth in >= 80 %."""
    figures = summary(run_cases(10, curve_cache, seed=7, changes={**MISMATCHES, **OFF_GRID}[name]))
    print(f"\nclosed loop, {name}:", figures)
    assert figures["within_35pct_or_1um"] >= 0.80 or figures["ci95_coverage"] >= 0.80
