"""The wear estimate under a changing load: the torque profiled out, each baseline at
its own load, a record the twin cannot explain stated as such, and the tracked estimate. The seeded
statistics are benchmarks/bench_closed_loop.py --mismatch; these are the contract's cases."""

from __future__ import annotations

import numpy as np
import pytest

from dsp.analysis import estimate_from_harmonics
from dsp.wear import TrackedEstimate, loglik_grid, track
from tests.dsp.closed_loop import run_perturbed

#: Load only (no speed change: the session's cached curve at the nominal speed serves every case).
LOAD_ONLY = {"record_torque": (0.8, 1.2), "baseline_torque": (0.95, 1.05)}
#: The profile grid of a 0-20 um curve (the tracking cases' depths stay within it).
GRID_UM = loglik_grid(20.0)


@pytest.fixture(scope="module")
def load_cases(curve_cache):
    return run_perturbed(3, curve_cache, seed=4, ranges=LOAD_ONLY, depth_um=(4.0, 14.0))


@pytest.mark.contract
def test_a_load_change_is_fitted_not_read_as_wear(load_cases) -> None:
    """Records at +-20 % of the baseline's load: each estimate within 25 % (or 1 um), the fitted
    torque within 10 % of the true one; a 95 % interval may miss, but not in most of three cases."""
    for c in load_cases:
        assert c.state != "unexplained" and c.within, c
        assert abs(c.torque_nm / c.true_torque_nm - 1) < 0.10, c
    assert sum(c.covered for c in load_cases) >= 2, load_cases
    assert any(abs(c.true_torque_nm / 491.7 - 1) > 0.08 for c in load_cases)  # the load did change


@pytest.mark.contract
def test_a_band_the_twin_cannot_make_is_unexplained(curve_cache) -> None:
    """One band of harmonics (9-16) five times what the record measured: no depth, unexplained."""
    from dsp.wear import BaselineHarmonics, calibrate
    from service.analysis.pipeline import analysis_curve
    from service.analysis.twin_views import resolve

    curve = analysis_curve(resolve("paper-gb2-stage1"), curve_cache)[0]
    amp = curve.at(6.0).copy()[:57]
    err = amp * 0.01
    cal = calibrate([BaselineHarmonics(curve.at(0.0)[:57], curve.at(0.0)[:57] * 0.01)], curve)
    fine, state, _ = estimate_from_harmonics(amp, err, True, False, curve, cal)
    assert state.reason_code is None and abs(fine.depth_um - 6.0) < 0.5
    amp[8:16] *= 5.0
    wear, state, warnings = estimate_from_harmonics(amp, err, True, False, curve, cal)
    assert state.state == "unexplained" and state.reason_code == "poor_fit", (state, wear.gof_statistic)
    assert wear.gof_p_value < 1e-3 and any("does not explain" in w for w in warnings)


def _gaussian(depth_um: float, sigma_um: float) -> np.ndarray:
    return -0.5 * ((GRID_UM - depth_um) / sigma_um) ** 2


def test_tracking_narrows_a_run_and_keeps_the_truth() -> None:
    """20 records of a slowly wearing gear (6 -> 6.4 um over 200 h), each +-1 um (1 sigma) with its own
    error: the tracked interval narrower than 0.7 x one record's and around the truth."""
    rng = np.random.default_rng(3)
    hours = np.arange(20) * 10.0
    truth = 6.0 + 0.002 * hours
    ll = np.array([_gaussian(t + rng.normal(0, 1.0), 1.0) for t in truth])
    t: TrackedEstimate = track(ll, hours, max_rate_um_per_h=0.01, depth_um=GRID_UM)
    single = 1.96  # a record's half-width
    assert (t.ci95_um[1] - t.ci95_um[0]) / 2 < 0.7 * single
    assert t.ci95_um[0] <= truth[-1] <= t.ci95_um[1] and t.records == 20


def test_tracking_follows_a_stop_then_hard_running() -> None:
    """A machine standing still for 10 days (its clock running on), then wearing 0.3 um a day, a
    record a day at +-0.9 um (1 sigma; a common rate through the run would miss the newest depth),
    the last 14 records (the service's window): over 20 seeded runs the newest tracked interval
    holds the truth in >= 18 and its median half-width is <= 0.7 x a record's."""
    hours = np.arange(20) * 24.0
    truth = 5.0 + 0.3 * np.maximum(0, np.arange(20) - 10)
    held, widths = 0, []
    for seed in range(20):
        rng = np.random.default_rng([seed, 7])
        ll = np.array([_gaussian(t + rng.normal(0, 0.9), 0.9) for t in truth])
        t = track(ll[-14:], hours[-14:], max_rate_um_per_h=0.05, depth_um=GRID_UM)
        held += t.ci95_um[0] <= truth[-1] <= t.ci95_um[1]
        widths.append((t.ci95_um[1] - t.ci95_um[0]) / 2)
    assert held >= 18 and float(np.median(widths)) <= 0.7 * 1.96 * 0.9, (held, np.median(widths))


def test_tracking_lets_wear_grow_but_not_shrink() -> None:
    """Wear does not decrease: records at 10 um then one at 4 um leave the newest depth near 10 (its
    own record alone would say 4); growth is bounded by the rate: old records at 2 um do not hold
    back a newest record at 10 um when the hours allow it."""
    shrink = track(np.array([_gaussian(10.0, 0.5)] * 5 + [_gaussian(4.0, 0.5)]), np.arange(6.0), 0.01, GRID_UM)
    assert shrink.depth_um > 8.0
    grow = track(np.array([_gaussian(2.0, 0.5)] * 3 + [_gaussian(10.0, 0.5)]), np.array([0.0, 1, 2, 1000]), 0.01, GRID_UM)
    assert abs(grow.depth_um - 10.0) < 0.5


@pytest.mark.contract
def test_a_baseline_is_read_on_the_twin_at_its_own_speed(curve_cache) -> None:
    """A baseline recorded where the twin responds otherwise (its own curve: here the record's with
    every harmonic changed by up to +-35 %, as a speed change across resonances does): calibrated on
    its own twin, the gains are the path and the record's depth comes back; read on the record's
    twin, the response difference leaves a misfit no depth explains (or the depth is off)."""
    from dataclasses import replace

    from dsp.wear import BaselineHarmonics, calibrate, estimate_wear
    from service.analysis.pipeline import analysis_curve
    from service.analysis.twin_views import resolve

    curve = analysis_curve(resolve("paper-gb2-stage1"), curve_cache)[0]
    k = 57
    shift = np.exp(0.3 * np.sin(np.arange(curve.harmonics) * 1.3))
    own = replace(curve, amplitudes=curve.amplitudes * shift[:, None], alternatives=curve.alternatives * shift[None, :, None],
                  torque_amplitudes=curve.torque_amplitudes * shift[None, :, None])
    path = np.exp(np.random.default_rng(5).normal(0.0, 0.5, k))
    base_amp, amp = own.at(0.0)[:k] * path, curve.at(6.0)[:k] * path
    own_cal = calibrate([BaselineHarmonics(base_amp, base_amp * 0.01, curve=own)], curve)
    np.testing.assert_allclose(own_cal.gains, path, rtol=1e-9)
    np.testing.assert_allclose(own_cal.twin_log_amplitude, np.log(own.at(0.0)[:k]), rtol=1e-9)
    right = estimate_wear(amp, amp * 0.01, curve, own_cal)
    assert abs(right.depth_um - 6.0) < 0.3 and right.ci95_um[0] <= 6.0 <= right.ci95_um[1], right.ci95_um
    wrong = estimate_wear(amp, amp * 0.01, curve, calibrate([BaselineHarmonics(base_amp, base_amp * 0.01)], curve))
    assert not right.poor_fit and (wrong.poor_fit or abs(wrong.depth_um - 6.0) > 1.0), (wrong.depth_um, wrong.gof_p_value)
