"""The wear answer at the worn end: band probabilities from the likelihood profile, the estimate past
the wear limit on a curve that reaches 1.5 x it, the interval that reaches the curve's end, and
profiles of a shorter (older) curve read alongside today's."""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from scipy import stats

from dsp.analysis import estimate_from_harmonics
from dsp.errors import DSPError
from dsp.states import UNINFORMATIVE, state_of_bands
from dsp.wear import BaselineHarmonics, Bands, band_probabilities, calibrate, loglik_grid


def test_band_probabilities_sum_to_one_and_match_a_gaussian_by_hand() -> None:
    grid = loglik_grid(30.0)
    mu, sigma = 8.0, 2.0
    bands = band_probabilities(grid, -0.5 * ((grid - mu) / sigma) ** 2, (5.0, 10.0, 20.0), wear_limit_um=9.0)
    cdf = stats.norm(mu, sigma).cdf
    span = cdf(30.0) - cdf(0.0)
    by_hand = [(cdf(b) - cdf(a)) / span for a, b in ((0, 5), (5, 10), (10, 20), (20, 30))]
    assert math.isclose(sum(bands.probabilities), 1.0, abs_tol=1e-12)
    np.testing.assert_allclose(bands.probabilities, by_hand, atol=2e-4)
    assert bands.p_over_limit == pytest.approx((cdf(30.0) - cdf(9.0)) / span, abs=2e-4)
    assert bands.state == "mild" and bands.state_probability == pytest.approx(by_hand[1], abs=2e-4)


def test_the_state_is_the_most_probable_band_unless_below_the_cut_off() -> None:
    bands = Bands((0.1, 0.55, 0.3, 0.05), 0.02)
    assert state_of_bands(bands, 0.5).state == "mild"
    assert state_of_bands(bands, 0.6).state == UNINFORMATIVE
    with pytest.raises(DSPError, match="cut-off"):
        state_of_bands(bands, 0.0)


def test_loglik_grid_runs_to_the_curve_end_and_an_old_grid_is_its_head() -> None:
    old = np.round(np.arange(201) * 0.1, 10)  # the 0-20 um grid of profiles stored before
    new = loglik_grid(30.0)
    assert new[-1] == 30.0 and new.size == 301
    np.testing.assert_array_equal(new[:201], old)
    long = loglik_grid(1500.0)  # a 1000 um limit: the step grows, the points stay few
    assert long.size <= 601 and long[-1] <= 1500.0


def _harmonics_at(curve, depth_um: float, gains: np.ndarray, rng: np.random.Generator):
    """Measured harmonics of the twin at ``depth_um`` through per-harmonic path gains, 2 % noise."""
    k = 40
    amp = curve.at(depth_um)[:k] * gains[:k] * np.exp(rng.normal(0.0, 0.02, k))
    return amp, 0.02 * amp


@pytest.fixture(scope="module")
def paper_curve(curve_cache):
    from service.analysis.pipeline import analysis_curve
    from service.analysis.twin_views import resolve

    return analysis_curve(resolve("paper-gb2-stage1"), curve_cache)[0]


def test_a_record_past_the_limit_is_a_depth_past_it_and_severe(paper_curve) -> None:
    curve = paper_curve
    assert curve.depth_end_um >= 1.5 * 20.0 and curve.end_reason == "1.5 x wear limit"
    rng = np.random.default_rng(35)
    gains = np.exp(rng.normal(0.0, 0.5, curve.harmonics))
    base_amp, base_err = _harmonics_at(curve, 0.0, gains, rng)
    cal = calibrate([BaselineHarmonics(base_amp, base_err)], curve, 0.0)
    amp, err = _harmonics_at(curve, 24.0, gains, rng)
    wear, state, _ = estimate_from_harmonics(amp, err, True, False, curve, cal, wear_limit_um=20.0)
    assert wear.depth_um > 20.0 and wear.ci95_um[0] <= 24.0 <= wear.ci95_um[1]
    assert state.state == "severe" and wear.bands.p_over_limit >= 0.5
    assert not wear.beyond_curve
    assert wear.loglik_depth_um[-1] == pytest.approx(curve.depth_end_um) and wear.loglik.size == wear.loglik_depth_um.size


def test_an_interval_reaching_the_curve_end_says_beyond_curve(paper_curve) -> None:
    curve = paper_curve
    rng = np.random.default_rng(36)
    gains = np.ones(curve.harmonics)
    base_amp, base_err = _harmonics_at(curve, 0.0, gains, rng)
    cal = calibrate([BaselineHarmonics(base_amp, base_err)], curve, 0.0)
    amp, err = _harmonics_at(curve, curve.depth_end_um, gains, rng)
    wear, state, warnings = estimate_from_harmonics(amp, err, True, False, curve, cal)
    assert wear.beyond_curve and wear.ci95_um[1] == pytest.approx(curve.depth_end_um)
    assert state.state == "severe"
    assert any("deepest state" in w for w in warnings)


def test_profiles_of_an_older_shorter_curve_join_the_tracked_estimate() -> None:
    from service.analysis.tracking import Profile, RunPoint, loglik_of, tracked
    from dsp.wear import CurveArrays

    curve = CurveArrays(np.array([0.0, 30.0]), np.array([0.0, 3000.0]), np.ones((2, 2)))
    old_grid, new_grid = np.round(np.arange(201) * 0.1, 10), loglik_grid(30.0)
    t0 = datetime(2026, 1, 1, tzinfo=timezone.utc)

    def point(i: int, grid: np.ndarray, depth: float) -> RunPoint:
        wear = {"depth_um": depth, "loglik": {"depth_um": grid.tolist(),
                                              "value": (-0.5 * ((grid - depth) / 0.5) ** 2).tolist()}}
        return RunPoint(t0 + timedelta(days=i), 24.0 * i, loglik_of(wear))

    run = [point(0, old_grid, 18.0), point(1, old_grid, 18.5), point(2, new_grid, 19.0)]
    assert isinstance(run[0].loglik, Profile) and len(run[0].loglik.value) == 201
    out = tracked(run, curve)
    assert out is not None and out["records"] == 3 and 17.0 < out["depth_um"] < 21.0


def test_the_bands_are_the_tempered_stored_profile_and_the_interval_the_untempered(paper_curve) -> None:
    """The bands integrate the stored profile raised to BAND_LOGLIK_EXPONENT (what the benchmark
    that chose the exponent recomputes from each estimate); a larger exponent sharpens them; the 95 %
    interval is the untempered profile's."""
    from dsp.wear import BAND_LOGLIK_EXPONENT

    curve = paper_curve
    rng = np.random.default_rng(37)
    gains = np.exp(rng.normal(0.0, 0.5, curve.harmonics))
    base_amp, base_err = _harmonics_at(curve, 0.0, gains, rng)
    cal = calibrate([BaselineHarmonics(base_amp, base_err)], curve, 0.0)
    amp, err = _harmonics_at(curve, 7.5, gains, rng)  # mid-band: tempering sharpens its band
    wear, _, _ = estimate_from_harmonics(amp, err, True, False, curve, cal, wear_limit_um=20.0)
    tempered = band_probabilities(wear.loglik_depth_um, BAND_LOGLIK_EXPONENT * wear.loglik, wear_limit_um=20.0)
    np.testing.assert_allclose(wear.bands.probabilities, tempered.probabilities, atol=1e-12)
    assert wear.bands.p_over_limit == pytest.approx(tempered.p_over_limit, abs=1e-12)
    sharper = band_probabilities(wear.loglik_depth_um, 2 * BAND_LOGLIK_EXPONENT * wear.loglik, wear_limit_um=20.0)
    assert wear.bands.state == sharper.state == "mild" and sharper.state_probability > wear.bands.state_probability
    # the 95 % interval is where the untempered profile is within 3.84 / 2 of its top
    inside = wear.loglik_depth_um[wear.loglik >= -0.5 * 3.84]
    assert inside.min() == pytest.approx(wear.ci95_um[0], abs=0.11) and inside.max() == pytest.approx(wear.ci95_um[1], abs=0.11)
