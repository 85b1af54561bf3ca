"""Baseline change (dsp/change.py) and local faults (dsp/localfault.py) on angular records built
here: a mesh of 13 teeth on its own shaft, white noise, and a damaged tooth as a dip of the mesh
vibration over its engagement. The synthetic-gear and real-record figures are in
benchmarks/bench_change.py."""

from __future__ import annotations

import numpy as np
import pytest

from dsp.change import FeatureSet, ShaftSegments, change_test, record_features
from dsp.errors import DSPError
from dsp.localfault import ShaftAverage, ShaftReference, local_fault
from dsp.tsa import AngularRecord

TEETH, PPR, REVS = 13, 1024, 96


def angular(seed: int, *, gain: float = 1.0, dip_tooth: int | None = None, dip: float = 0.0,
            noise: float = 0.3, shape: float = 0.3) -> NDArray:
    rng = np.random.default_rng(seed)
    theta = np.arange(PPR) / PPR
    mesh = np.sin(2 * np.pi * TEETH * theta) + shape * np.sin(2 * np.pi * 2 * TEETH * theta + 0.4)
    # a machine's own small tooth-to-tooth differences (the same in every record)
    mesh *= 1 + 0.01 * np.random.default_rng(99).standard_normal(TEETH)[(theta * TEETH).astype(int)]
    if dip_tooth is not None:  # the tooth's engagement: a smooth dip over 2 pitches
        u = (theta - dip_tooth / TEETH) % 1.0 * TEETH
        mesh *= 1 - dip * np.where(u < 2, np.sin(np.pi * u / 2) ** 2, 0.0)
    return gain * mesh[None, :] + noise * rng.standard_normal((REVS, PPR))


NDArray = np.ndarray


def avg(a: NDArray, name: str = "driven") -> ShaftAverage:
    return ShaftAverage(name, 59 / 13, TEETH, AngularRecord(a), float(PPR))


def features(a: NDArray) -> FeatureSet:
    x = a.ravel()
    return record_features([ShaftSegments("driven", TEETH, a)], x, 25600.0)


def test_same_machine_is_not_significant_and_load_scaling_is_invisible() -> None:
    base = [features(angular(s)) for s in (1, 2)]
    for seed in range(3, 8):
        for gain in (0.97, 1.0, 1.03):  # a load change scales the mesh vibration (and the noise with it)
            r = change_test(features(angular(seed, gain=gain, noise=0.3 * gain)), base)
            assert not r.significant and 0 <= r.p_value <= 1 and r.statistic >= 0
    # one p-value for the whole set, from the features' correlation over the baselines' segments
    assert r.features > 10 and 0 < r.dof <= r.features and r.scale >= 1


def test_changed_shape_is_significant_with_its_drivers() -> None:
    base = [features(angular(s)) for s in (1, 2)]
    r = change_test(features(angular(5, shape=0.45)), base)
    assert r.significant and r.p_value < 1e-6
    assert r.drivers[0].feature in {"h2_rel_db", "h1_rel_db"} and abs(r.drivers[0].z) > 5
    assert [abs(d.z) for d in r.drivers] == sorted((abs(d.z) for d in r.drivers), reverse=True)
    d = r.to_dict()
    assert set(d) >= {"statistic", "p_value", "significant", "drivers"}
    assert set(d["drivers"][0]) == {"feature", "value", "baseline", "z"}


def test_features_round_trip_and_errors() -> None:
    f = features(angular(1))
    assert FeatureSet.from_dict(f.to_dict()) == f
    with pytest.raises(DSPError, match="not readable"):
        FeatureSet.from_dict({"values": 3})
    with pytest.raises(DSPError, match="at least one baseline"):
        change_test(f, [])
    with pytest.raises(DSPError, match="revolutions"):
        record_features([ShaftSegments("driven", TEETH, angular(1)[:4])], np.zeros(100), 25600.0)


def test_damaged_tooth_is_found_on_its_shaft_at_its_tooth() -> None:
    bases = {"driven": [avg(angular(s)).reference() for s in (1, 2)]}
    for tooth in (0, 4, 12):
        lf = local_fault([avg(angular(10 + tooth, dip_tooth=tooth, dip=0.4)),
                          avg(angular(30 + tooth), "driver")], bases, angle_reference=True, engagement_teeth=2.0)
        assert lf.found and lf.shaft == "driven" and lf.tooth == tooth and lf.severity_db > 10
        assert lf.to_dict()["indicators"]["driven"]["na4"] > 3
    # without a tacho there is no tooth index
    lf = local_fault([avg(angular(10, dip_tooth=4, dip=0.4))], bases, angle_reference=False, engagement_teeth=2.0)
    assert lf.found and lf.tooth is None


def test_healthy_and_uniformly_changed_records_give_no_local_fault() -> None:
    bases = {"driven": [avg(angular(s)).reference() for s in (1, 2)]}
    for seed in range(3, 9):
        for a in (angular(seed), angular(seed, gain=1.03), angular(seed, shape=0.45)):
            lf = local_fault([avg(a)], bases, angle_reference=True, engagement_teeth=2.0)
            assert not lf.found and lf.shaft is None and lf.tooth is None
        assert not local_fault([avg(angular(seed))], {}, angle_reference=True).found


def test_stored_reference_round_trip() -> None:
    ref = avg(angular(1)).reference(max_points=512)
    assert ref.tsa.size == 512
    back = ShaftReference.from_dict(ref.to_dict())
    assert back.name == "driven" and np.allclose(back.tsa, ref.tsa, rtol=1e-6, atol=1e-6)
    with pytest.raises(DSPError, match="not readable"):
        ShaftReference.from_dict({"name": "x"})
