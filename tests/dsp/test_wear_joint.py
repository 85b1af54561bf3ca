"""The joint wear estimate of several sensors on a toy twin (fast; the twin's own closed loop is
benchmarks/bench_closed_loop.py --mismatch --sensors)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dsp.errors import DSPError
from dsp.wear import BaselineHarmonics, CurveArrays, calibrate, estimate_wear
from dsp.wear_joint import (N_PRIOR, RHO_PRIOR, ChannelHarmonics, between_channel_correlation, channel_defect,
                             estimate_joint, measurement_correlation)

DEPTHS = np.array([0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0])
TORQUES = np.array([100.0, 150.0, 200.0])
K = 12


def _toy(position: int, seed: int) -> CurveArrays:
    """A position's harmonics: each rises or falls with wear at its own rate, and with load."""
    rng = np.random.default_rng([seed, position])
    rate = rng.normal(0.0, 0.08, K)
    load = rng.normal(1.0, 0.3, K)
    base = np.exp(rng.normal(0.0, 0.7, K))

    # an alternative twin changes each position's harmonics its own way (another resonance nearby)
    wobble = rng.normal(0.0, 0.3, K)

    def amp(t: float, f: float = 0.0) -> np.ndarray:
        return base[:, None] * np.exp(np.outer(rate + f * wobble * 0.08, DEPTHS) + np.outer(load, np.log(t / 150.0)))

    alts = np.stack([amp(150.0, f) for f in (-1.0, 1.0)])
    return CurveArrays(DEPTHS, DEPTHS * 10, amp(150.0), alts, ("slow", "fast"), TORQUES,
                       np.stack([amp(t) for t in TORQUES]), 150.0, 100.0, "reach", f"p{position}")


def _case(curves, truth: float, torque: float, seed: int, noise: float = 0.03):
    rng = np.random.default_rng(seed)
    common = rng.normal(0.0, 0.05, K)  # model error every position shares (the mesh's excitation)
    chans = []
    for c, curve in enumerate(curves):
        path = np.exp(rng.normal(0.0, 0.5, K))
        base = curve.at(0.0, 150.0) * path * np.exp(common + rng.normal(0, noise, K))
        worn = curve.at(truth, torque) * path * np.exp(common + rng.normal(0, noise, K))
        cal = calibrate([BaselineHarmonics(base, base * noise, 150.0)], curve, 0.0)
        chans.append(ChannelHarmonics(f"c{c}", worn, worn * noise, curve, cal))
    return chans


def test_joint_narrows_covers_and_one_channel_is_unchanged() -> None:
    curves = [_toy(p, 3) for p in range(3)]
    widths = {1: [], 3: []}
    covered = 0
    for i in range(12):
        truth = 1.0 + 1.5 * i
        chans = _case(curves, truth, 120.0 + 5 * i, 100 + i)
        one = estimate_joint(chans[:1])
        alone = estimate_wear(chans[0].amplitude, chans[0].stderr, curves[0], chans[0].calibration)
        # exactly the single-channel answer
        assert one.channels == ("c0",) and one.estimate.depth_um == alone.depth_um
        assert one.estimate.ci95_um == alone.ci95_um and np.array_equal(one.estimate.loglik, alone.loglik)
        three = estimate_joint(chans)
        assert three.channels == ("c0", "c1", "c2") and len(three.per_channel) == 3
        assert three.correlation.shape == (3, 3) and np.all(three.correlation[np.triu_indices(3, 1)] > 0)
        covered += three.estimate.ci95_um[0] <= truth <= three.estimate.ci95_um[1]
        for n, j in ((1, one), (3, three)):
            widths[n].append(j.estimate.ci95_um[1] - j.estimate.ci95_um[0])
    assert covered >= 11
    assert np.median(widths[3]) < 0.8 * np.median(widths[1])


def test_noise_and_clipped_channels_are_left_out_by_name() -> None:
    curves = [_toy(p, 5) for p in range(3)]
    chans = _case(curves, 7.0, 170.0, 9)
    rng = np.random.default_rng(1)
    noise = np.abs(rng.normal(0, 1, K)) * np.mean(chans[1].amplitude)  # white noise: no twin pattern
    spoilt = [chans[0], ChannelHarmonics("c1", noise, noise * 0.03, curves[1], chans[1].calibration),
              ChannelHarmonics("c2", chans[2].amplitude, chans[2].stderr, curves[2], chans[2].calibration,
                               defect="clipped")]
    j = estimate_joint(spoilt)
    assert j.channels == ("c0",) and dict(j.left_out)["c2"] == "clipped"
    assert "does not explain" in dict(j.left_out)["c1"]
    clean = estimate_joint(chans[:1]).estimate
    assert clean.ci95_um[0] <= j.estimate.depth_um <= clean.ci95_um[1]
    with pytest.raises(DSPError, match="no channel"):
        estimate_joint([ChannelHarmonics("dead", None, None, curves[0], defect="flat")])


def test_channel_defects_and_correlation_shrinkage() -> None:
    x = np.sin(np.arange(4000) * 0.1)
    assert channel_defect(x) is None and channel_defect(np.zeros(100)) == "flat"
    assert channel_defect(np.clip(x, -0.5, 0.5)) == "clipped"
    same = np.random.default_rng(2).normal(size=(2, 5, 9))
    rho = between_channel_correlation([same, same])
    assert RHO_PRIOR < rho[0, 1] < 0.95  # identical witnesses pull the prior up, shrinkage keeps it below one
    opposed = between_channel_correlation([same, -same])[0, 1]
    assert opposed == pytest.approx((N_PRIOR * RHO_PRIOR - 2) / (N_PRIOR + 2))  # two alternatives' witness against the prior


def test_measurement_correlation_is_the_segments_shared_wander() -> None:
    rng = np.random.default_rng(4)
    wander = rng.normal(0.0, 0.1, (40, 1))  # a load wander moves every harmonic of both channels
    a, b = wander + rng.normal(0.0, 0.1, (40, K)), wander + rng.normal(0.0, 0.1, (40, K))
    q = measurement_correlation([a, b, None])
    assert q[0, 1] == pytest.approx(0.5, abs=0.1)  # equal shares of wander and own noise
    assert q[0, 2] == 0.0 and q[1, 2] == 0.0  # no segments: nothing shared assumed
    independent = measurement_correlation([rng.normal(size=(40, K)), rng.normal(size=(40, K))])[0, 1]
    assert independent < 0.1


def test_the_tracked_estimate_reads_the_joint_profile() -> None:
    """The service's wear object of several sensors stores the joint profile, and the tracked
    estimate (what the prognosis reads) follows it, not the first channel's."""
    from dsp.analysis import AnalysisOptions
    from service.analysis.multi_sensor import ChannelReading, joint_wear
    from service.analysis.tracking import RunPoint, loglik_of, tracked
    from service.sensors import SensorChannel
    from twin.sensors import sensor_of
    from datetime import datetime, timedelta, timezone

    positions = ("driven_y", "driver_y", "driven_z")
    curves = [replace(_toy(p, 3), position=positions[p]) for p in range(3)]
    first = replace(curves[0], more=tuple(curves[1:]))
    points, joints = [], []
    for i, truth in enumerate((6.0, 6.3, 6.6)):
        chans = _case(curves, truth, 140.0, 300 + i)
        readings = [ChannelReading(SensorChannel(f"a{c + 1}", sensor_of(positions[c])),
                                   {"amplitude": ch.amplitude.tolist(), "stderr": ch.stderr.tolist(), "mesh_found": True,
                                    "shaft_hz": None, "segments": None, "defect": None})
                    for c, ch in enumerate(chans)]
        wear, warnings = joint_wear({"depth_um": 0.0}, readings, first, [ch.calibration for ch in chans], AnalysisOptions())
        joint = estimate_joint(chans)
        alone = estimate_joint(chans[:1]).estimate
        assert warnings == [] and wear["channels"] == ["a1", "a2", "a3"]
        profile = loglik_of(wear)
        assert np.allclose(profile.value, joint.estimate.loglik, atol=1e-3)
        assert not np.allclose(profile.value, alone.loglik, atol=1e-2)
        points.append(RunPoint(datetime(2026, 1, 1, tzinfo=timezone.utc) + timedelta(days=i), 100.0 * i, profile))
        joints.append(joint.estimate)
    t = tracked(points, first)
    assert t is not None and t["records"] == 3
    assert joints[-1].ci95_um[0] <= t["depth_um"] <= joints[-1].ci95_um[1]
