"""The update's unknowns on a synthetic wear law (no simulate_wear: a power law in torque and a rate
that falls with depth), where the truth is known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from twin.prognosis import MAX_GROUPS, Observations, append_records, gaussian_loglik, group_records, group_starts, update
from twin.wear_law import WearRateTable, depth_history_um, rate_clock

DEPTH = np.arange(0.0, 40.25, 0.25)
TORQUE = np.array([0.5, 0.75, 1.0, 1.25, 1.5]) * 500.0
FRICTION = np.exp(np.array([-0.6, -0.3, 0.0, 0.3, 0.6]))
EXPONENT = 1.8
BELOW, ABOVE = 0.3, 0.8


def _rate(h: np.ndarray, friction: float = 1.0) -> np.ndarray:
    """g_ref(h) in um/h: 0.04 at 0 um, falling as the flank conforms; lower friction wears slower
    early (the shape changes, as the flash temperature does in the twin)."""
    return 0.04 * friction ** (1.0 - h / 40.0) / (1.0 + h / 4.0)


def _table() -> WearRateTable:
    rate = (TORQUE / 500.0)[:, None] ** EXPONENT * _rate(DEPTH)[None, :]
    return WearRateTable(DEPTH, np.array([1500.0]), TORQUE, rate[None], np.ones((2, DEPTH.size)), (0, 2),
                         FRICTION, np.stack([_rate(DEPTH, f) for f in FRICTION]))


def _truth(scale: float, friction: float, hours: np.ndarray) -> np.ndarray:
    """Depth at constant nominal load: H(s t) on the clock of g_ref at that friction."""
    clock = rate_clock(DEPTH, _rate(DEPTH, friction))
    return np.interp(scale * hours, clock, DEPTH)


def test_load_factor_is_exact_for_a_power_law() -> None:
    table = _table()
    torque = np.array([400.0, 437.5, 560.0, 700.0])
    rho = table.load_factor(np.full(torque.size, 1500.0), torque)
    assert np.allclose(rho, (torque / 500.0)[:, None] ** EXPONENT, rtol=1e-9)
    # the integrated depth under alternating load follows the mean rate, not the chord's
    hours = np.arange(24.0, 721.0, 24.0)
    alternating = np.where(np.arange(hours.size) % 2 == 0, 0.875, 1.125) * 500.0
    ran = (np.concatenate([alternating[:1], alternating[:-1]]) / 500.0) ** EXPONENT  # each 24 h ran at the record before
    mean_rho = ran.mean()
    depth = depth_history_um(table, hours, np.full(hours.size, 1500.0), alternating)[0, -1]
    assert depth == pytest.approx(_truth(mean_rho, 1.0, np.array([720.0]))[0], rel=0.005)


def test_a_gain_in_the_vibration_depths_is_not_read_as_a_faster_wear_rate() -> None:
    """Records 12 % too deep (a gain, not an offset) and two good inspections: the old update (an
    additive bias only) took the records' slope as wear and ended 20 % early on a benchmark machine
    (docs/model.md). With the gain an unknown, the inspections fix the level and the limit follows."""
    table = _table()
    scale, gain = 0.8, 0.12
    hours = np.arange(24.0, 500.0, 24.0)
    true = _truth(scale, 1.0, hours)
    rng = np.random.default_rng(3)
    sigma = 0.05 + 0.01 * true
    measured = true * (1 + gain) + sigma * rng.normal(size=hours.size)
    grid = np.arange(0.0, 60.25, 0.25)
    at = np.array([300.0, 500.0])
    loglik = gaussian_loglik(grid, measured, np.stack([measured - 1.96 * sigma, measured + 1.96 * sigma], axis=1))
    obs = Observations(group_records(table, hours, np.full(hours.size, 1500.0), np.full(hours.size, 500.0), grid, loglik),
                       at, _truth(scale, 1.0, at), np.full(2, 0.1), np.ones(2, dtype=np.intp))
    p = update(table, obs, 500.0, 20.0, table.load_factor([1500.0], [500.0])[0])
    limit_h = np.interp(20.0, _truth(scale, 1.0, np.arange(0.0, 20000.0, 1.0)), np.arange(0.0, 20000.0, 1.0))
    assert p.gain.median == pytest.approx(gain, abs=0.03)
    assert p.wear_rate_scale.median == pytest.approx(scale, rel=0.05)
    assert p.hours_to_limit.median == pytest.approx(limit_h - 500.0, rel=0.05)


def test_future_load_uncertainty_widens_the_interval_not_the_median() -> None:
    table = _table()
    none = np.zeros(0)
    obs = Observations(group_records(table, none, none, none, np.arange(4.0), np.zeros((0, 4))), np.array([300.0]),
                       _truth(1.0, 1.0, np.array([300.0])), np.array([0.2]), np.array([1]))
    rho = table.load_factor([1500.0], [500.0])[0]
    sure = update(table, obs, 300.0, 20.0, rho)
    unsure = update(table, obs, 300.0, 20.0, rho, future_load_log_sigma=0.1)
    lo, hi = sure.hours_to_limit.ci90
    lo2, hi2 = unsure.hours_to_limit.ci90
    assert lo2 < lo and hi2 > hi
    assert unsure.hours_to_limit.median == pytest.approx(sure.hours_to_limit.median, rel=0.02)


def _records(n: int, seed: int = 3) -> tuple[np.ndarray, ...]:
    """n records: hours increasing with repeats and gaps, torque over the table, Gaussian profiles."""
    rng = np.random.default_rng(seed)
    hours = np.cumsum(rng.choice([0.0, 1.0, 24.0, 60.0], n))
    torque = rng.uniform(300.0, 700.0, n)
    grid = np.linspace(0.0, 40.0, 81)
    depth = 0.002 * hours + rng.normal(0.0, 0.5, n)
    loglik = gaussian_loglik(grid, depth, np.stack([depth - 1.0, depth + 1.0], axis=1))
    return hours, np.full(n, 1500.0), torque, grid, loglik


@pytest.mark.parametrize("n", [1, 17, 63, 64, 65, 200, 1000])
def test_pooling_at_once_equals_appending_one_by_one_and_in_chunks(n: int) -> None:
    """The groups stay as they were as records arrive (log-structured: group boundaries that a level
    up halves, the last group partial, neighbours merging past MAX_GROUPS): pooled at once, record
    by record or in chunks, the same groups to 1e-12."""
    table = _table()
    hours, speed, torque, grid, loglik = _records(n)
    at_once = group_records(table, hours, speed, torque, grid, loglik)
    assert at_once.end_hours.size <= MAX_GROUPS and at_once.end_hours.size == group_starts(at_once.level, n).size
    assert at_once.level == 0 or group_starts(at_once.level - 1, n).size > MAX_GROUPS  # the lowest level that fits
    assert n <= MAX_GROUPS or at_once.end_hours.size > MAX_GROUPS // 2
    one_by_one = group_records(table, hours[:0], speed[:0], torque[:0], grid, loglik[:0])
    for i in range(n):
        one_by_one = append_records(table, one_by_one, hours[i:i + 1], speed[i:i + 1], torque[i:i + 1], loglik[i:i + 1])
    cuts = np.unique(np.concatenate([[0, n], np.random.default_rng(n).integers(0, n, 5)]))
    chunked = group_records(table, hours[:cuts[1]], speed[:cuts[1]], torque[:cuts[1]], grid, loglik[:cuts[1]])
    for a, b in zip(cuts[1:-1], cuts[2:]):
        chunked = append_records(table, chunked, hours[a:b], speed[a:b], torque[a:b], loglik[a:b])
    for other in (one_by_one, chunked):
        assert other.level == at_once.level
        for name in ("record_hours", "span_hours", "load_sum", "loglik_sum", "end_hours", "load_factor"):
            np.testing.assert_allclose(getattr(other, name), getattr(at_once, name), rtol=1e-12, atol=0, err_msg=name)
        for a, b in zip(other.reading, at_once.reading):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
        np.testing.assert_allclose(other.loglik, at_once.loglik, rtol=0, atol=1e-12 * np.abs(at_once.loglik_sum).max())


def test_a_group_pools_its_records_as_the_update_reads_them() -> None:
    """Each group: read where the two-point rule of its records' hours puts it (their mean depth
    for a depth cubic in time), the time-weighted mean rho of the intervals it spans (each at the
    record before it), its profiles summed."""
    table = _table()
    hours, speed, torque, grid, loglik = _records(300)
    groups = group_records(table, hours, speed, torque, grid, loglik)
    starts = groups.starts
    sizes = np.diff(starts)
    assert groups.level == 2 and sizes[0] < sizes[-1] and np.all(np.diff(sizes) >= -1)  # the groups grow along the records
    rho = table.load_factor(speed, torque)
    ran = rho[np.maximum(np.arange(hours.size) - 1, 0)]
    dt = np.diff(hours, prepend=0.0)
    g = 5
    part = slice(starts[g], starts[g + 1])
    assert groups.end_hours[g] == hours[starts[g + 1] - 1]
    at, weights = groups.reading
    assert hours[part].min() <= at[g, 0] <= at[g, 1] <= hours[part].max()
    cubic = np.polynomial.Polynomial([0.3, -0.02, 4e-4, -3e-6])  # any depth cubic in time
    assert weights[g] @ cubic(at[g]) == pytest.approx(cubic(hours[part]).mean(), rel=1e-9)
    np.testing.assert_allclose(groups.load_factor[g], (ran[part] * dt[part, None]).sum(axis=0) / dt[part].sum(), rtol=1e-12)
    summed = loglik[part].sum(axis=0)
    np.testing.assert_allclose(groups.loglik[g], summed - summed.max(), atol=1e-9)


def test_appending_refuses_records_before_the_last_one() -> None:
    table = _table()
    hours, speed, torque, grid, loglik = _records(10)
    groups = group_records(table, hours, speed, torque, grid, loglik)
    with pytest.raises(ValueError, match="from the groups' last record on"):
        append_records(table, groups, hours[-1:] - 1.0, speed[:1], torque[:1], loglik[:1])


def _skewed_records(n: int, scale: float, seed: int) -> tuple[np.ndarray, ...]:
    """n hourly records from the synthetic law at ``scale``, torque x0.75-1.25 a day, each with a
    skewed (split-normal) likelihood profile: sigma 0.3 um below its mode, 0.8 um above, and the
    measured depth drawn from that same model (so the profiles are honest, and not quadratic)."""
    table = _table()
    rng = np.random.default_rng(seed)
    hours = np.arange(1.0, n + 1.0)
    torque = 500.0 * np.repeat(rng.uniform(0.75, 1.25, n // 24 + 1), 24)[:n]
    true = depth_history_um(table, hours, np.full(n, 1500.0), torque, scale)[0]
    below, above = BELOW, ABOVE  # the measurement's spread below and above the true depth
    low = rng.random(n) < below / (below + above)
    measured = true + np.where(low, -below, above) * np.abs(rng.normal(size=n))
    grid = np.arange(0.0, 40.25, 0.25)
    x = grid[None, :] - measured[:, None]  # true depth minus the measurement
    loglik = np.where(x > 0, -0.5 * (x / below) ** 2, -0.5 * (x / above) ** 2)
    return table, hours, torque, grid, loglik, true


@pytest.mark.parametrize("max_groups", [64, 16])
def test_many_records_recover_the_scale_whatever_the_grouping(max_groups: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The known fault of the release before (docs/model.md): with thousands of records the grid
    over (s, b, c) settled on the wrong point of the thin ridge along which s and the gain trade
    off (s 37 % low, its interval excluding the truth), and a group's profiles were read at one
    depth. 3,000 hourly records with skewed profiles, no inspection, in 48 groups and in 12: the
    90 % intervals of the scale and of the depth now hold the truth, and the scale is within 10 %
    (also so on seeds 12 and 13, which this test does not run)."""
    import twin.prognosis as tp

    monkeypatch.setattr(tp, "MAX_GROUPS", max_groups)
    scale = 0.6
    table, hours, torque, grid, loglik, true = _skewed_records(3000, scale, seed=11)
    groups = group_records(table, hours, np.full(hours.size, 1500.0), torque, grid, loglik)
    assert max_groups // 2 < groups.span_hours.size <= max_groups
    none = np.zeros(0)
    obs = Observations(groups, none, none, none, np.zeros(0, dtype=np.intp))
    p = update(table, obs, float(hours[-1]), 30.0, table.load_factor([1500.0], [500.0])[0])
    lo, hi = p.wear_rate_scale.ci90
    assert lo <= scale <= hi and hi - lo < 0.25 * scale
    assert p.wear_rate_scale.median == pytest.approx(scale, rel=0.10)
    lo, hi = p.expected_depth_um.ci90
    assert lo <= true[-1] <= hi


def test_the_bias_and_gain_grid_integrates_them_out() -> None:
    """At each (s, f) the bias and gain are summed over a grid of their own: a grid twice as fine
    and twice as wide gives the same posterior (here skewed profiles, whose non-quadratic rest is
    read on the grid, and one inspection). The scale, the depth and the hours to the limit agree to
    1 % of their 90 % width; the bias's and gain's quantiles, read off the grids' points, to 5 %."""
    import twin.prognosis as tp

    table, hours, torque, grid, loglik, true = _skewed_records(240, 0.9, seed=4)
    groups = group_records(table, hours, np.full(hours.size, 1500.0), torque, grid, loglik)
    obs = Observations(groups, np.array([200.0]), np.array([true[199] + 0.3]), np.array([1.0]), np.array([1]))
    answers = []
    for points, widen in ((tp.LOCAL_POINTS, tp.LOCAL_WIDEN), (2 * tp.LOCAL_POINTS + 1, 2 * tp.LOCAL_WIDEN)):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(tp, "LOCAL_POINTS", points)
            mp.setattr(tp, "LOCAL_WIDEN", widen)
            answers.append(update(table, obs, 240.0, 30.0, table.load_factor([1500.0], [500.0])[0]))
    coarse, fine = answers
    for name, tol in (("wear_rate_scale", 0.01), ("expected_depth_um", 0.01), ("hours_to_limit", 0.01), ("bias_um", 0.05),
                      ("gain", 0.05)):
        a, b = getattr(coarse, name), getattr(fine, name)
        width = b.ci90[1] - b.ci90[0]
        assert abs(a.median - b.median) < tol * width, name
        assert np.allclose(a.ci90, b.ci90, atol=tol * width), name


def test_pooling_refuses_non_finite_profiles() -> None:
    """-inf for an impossible depth would read as 0 nats once the quadratic part is split off."""
    table = _table()
    hours, speed, torque, grid, loglik = _records(3)
    loglik[1, 0] = -np.inf
    with pytest.raises(ValueError, match="must be finite"):
        group_records(table, hours, speed, torque, grid, loglik)
