"""The speed search's fast walks against their plain definitions: the ramp walk (contiguous runs of
one stride phase summed slice by slice, scattered candidates gathered, single precision) and its
upper bound against a sum over every ramp and segment, and the multiples' shaft penalty (scattered from the evident
strides) against the maximum over every multiple, on random scores of several seeds; a kind of score walked
alone against the same kind walked beside the others, the window maxima by doubling against every window's
maximum, and the windows' means from half-windows against the windows' own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsp.linespectra import half_overlap_means
from dsp.rampwalk import RAMP_STRIDE, SHAFT, TOTAL, Ramps, window_maxima
from dsp.speedsearch import LOG_STEP, SHAFT_EVIDENT, WEIGHT_SHAFT, _multiple_penalty


def _walk(per_segment: np.ndarray, tau: np.ndarray, ramps: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Per kind and candidate, the best mean over the segments along any ramp (-inf where every
    ramp leaves the candidate range)."""
    kinds, segments, count = per_segment.shape
    best = np.full((kinds, at.size), -np.inf)
    for r in ramps:
        pos = at[None, :] + np.rint(r * tau / LOG_STEP).astype(np.int64)[:, None]
        inside = (pos >= 0) & (pos < count)
        vals = np.where(inside[None], per_segment[:, np.arange(segments)[:, None], np.clip(pos, 0, count - 1)], -np.inf)
        best = np.maximum(best, vals.sum(axis=1) / segments)
    return best


@pytest.mark.parametrize("seed", [3, 11, 29])
def test_ramp_walk_is_the_best_ramp_of_every_candidate(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count = 3000 + int(rng.integers(0, 500))
    per_segment = rng.normal(0.0, 2.0, (2, 6, count))
    per_segment[:, :, rng.integers(0, count, 5)] += 15.0  # a few strong combs
    tau = np.sort(rng.uniform(-0.45, 0.45, 6))
    walk = Ramps(per_segment, tau, LOG_STEP)
    coarse = np.arange(0, count, RAMP_STRIDE)  # the stride walk (slices)
    scattered = np.unique(np.concatenate([np.arange(c, c + 20) for c in rng.integers(0, count - 20, 9)]))
    for at in (coarse, scattered):
        (total, shaft), ramp = walk.best(at)
        expected = _walk(per_segment, tau, walk.ramps, at)
        assert np.all(walk.bound(at) >= expected - 1e-5)  # the bound that spares most of the ceiling's walk
        for got, want in zip((total, shaft), expected):
            finite = np.isfinite(want)
            assert np.array_equal(np.isfinite(got), finite)
            np.testing.assert_allclose(got[finite], want[finite], rtol=1e-5, atol=1e-5)
        # the ramp taken scores the best total
        pos = at[None, :] + np.rint(ramp[:, None] * tau[None, :] / LOG_STEP).astype(np.int64).T
        inside = np.isfinite(total)
        along = per_segment[0, np.arange(6)[:, None], np.clip(pos, 0, count - 1)].mean(axis=0)
        np.testing.assert_allclose(along[inside], total[inside], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("seed", [5, 17])
def test_multiple_penalty_is_the_best_evident_multiple(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count, stride = 20000, RAMP_STRIDE
    coarse = np.arange(0, count, stride)
    shaft = rng.normal(0.0, 1.5, coarse.size)
    shaft[rng.random(coarse.size) < 0.01] = 2.5 * WEIGHT_SHAFT * SHAFT_EVIDENT
    multiples = [d for d in (round(math.log(m) / LOG_STEP) for m in range(2, count)) if d < count]
    for at in (coarse, np.sort(rng.choice(count, 400, replace=False))):
        own = rng.normal(0.0, 1.5, at.size)
        best = np.full(at.size, -np.inf)
        for d in multiples:
            pos = at + d
            near = np.minimum(np.floor(pos / stride + 0.5).astype(np.int64), coarse.size)
            values = np.append(shaft, shaft[-1])[near]
            best = np.maximum(best, np.where(pos < count, values, -np.inf))
        expected = np.where(best >= WEIGHT_SHAFT * SHAFT_EVIDENT, np.maximum(0.0, best - own), 0.0)
        asked: list[np.ndarray] = []

        def own_at(i: np.ndarray, own: np.ndarray = own) -> np.ndarray:
            asked.append(i)
            return own[i]

        got = _multiple_penalty(shaft, stride, at, own_at, count)
        assert (got > 0).any()
        np.testing.assert_array_equal(got, expected)
        # the own evidence is asked for only where a multiple is evident (the rest is not walked)
        assert len(asked) == 1 and np.array_equal(asked[0], np.flatnonzero(best >= WEIGHT_SHAFT * SHAFT_EVIDENT))
    assert not _multiple_penalty(np.zeros(coarse.size), stride, coarse, lambda i: np.zeros(i.size), count).any()


@pytest.mark.parametrize("seed", [7, 23])
def test_a_kind_walked_alone_is_the_kind_walked_beside_the_others(seed: int) -> None:
    rng = np.random.default_rng(seed)
    count = 2500
    per_segment = rng.normal(0.0, 2.0, (2, 6, count))
    walk = Ramps(per_segment, np.sort(rng.uniform(-0.45, 0.45, 6)), LOG_STEP)
    at = np.unique(np.concatenate([np.arange(0, count, RAMP_STRIDE), rng.integers(0, count, 300)]))
    (total, shaft), ramp = walk.best(at)
    (total_alone,), ramp_alone = walk.best(at, TOTAL)
    (shaft_alone,), _ = walk.best(at, SHAFT)
    np.testing.assert_array_equal(total_alone, total)
    np.testing.assert_array_equal(ramp_alone, ramp)
    np.testing.assert_array_equal(shaft_alone, shaft)


@pytest.mark.parametrize("seed", [2, 19])
def test_a_candidate_walked_among_others_is_the_candidate_walked_among_a_few(seed: int) -> None:
    """The walk of some candidates (the shaft share where a multiple is evident) is that of the
    same candidates in a longer walk: a run of one stride phase summed by slices and the same
    candidates gathered add the same numbers in the same order."""
    rng = np.random.default_rng(seed)
    count = 2600
    per_segment = rng.normal(0.0, 2.0, (2, 6, count)).astype(np.float32)
    walk = Ramps(per_segment, np.sort(rng.uniform(-0.45, 0.45, 6)), LOG_STEP)
    at = np.unique(np.concatenate([np.arange(0, count, RAMP_STRIDE), np.arange(700, 1500), rng.integers(0, count, 300)]))
    (total, shaft), ramp = walk.best(at)
    for part in (np.sort(rng.choice(at.size, 40, replace=False)), np.flatnonzero(at % RAMP_STRIDE == 0)[::3]):
        (total_part, shaft_part), ramp_part = walk.best(at[part])
        np.testing.assert_array_equal(total_part, total[part])
        np.testing.assert_array_equal(shaft_part, shaft[part])
        np.testing.assert_array_equal(ramp_part, ramp[part])


@pytest.mark.parametrize("width", [1, 2, 3, 8, 33, 250])
def test_window_maxima_are_the_maxima_of_every_window(width: int) -> None:
    values = np.random.default_rng(width).normal(size=(2, 3, 700)).astype(np.float32)
    expected = np.lib.stride_tricks.sliding_window_view(values, width, axis=2).max(axis=3)
    np.testing.assert_array_equal(window_maxima(values, width), expected)


def test_half_overlap_means_are_the_windows_means() -> None:
    x = np.random.default_rng(1).normal(3.0, 1.0, 100_003)
    for n in (512, 8192):
        windows = np.lib.stride_tricks.sliding_window_view(x, n)[:: n // 2]
        np.testing.assert_allclose(half_overlap_means(x, n), windows.mean(axis=1), rtol=0, atol=1e-12)
