"""Speed without a tacho on the twin's records with traps: mains lines,
strong shaft harmonics, a missing first mesh harmonic, a bearing tone comb, +-5 % ramps, 10 dB SNR,
a record at 3x the nominal speed. Seeds 7-9: the method was tuned on seeds 1-3."""

from __future__ import annotations

import numpy as np
import pytest

from dsp.analysis import AnalysisOptions, analyze, measure
from dsp.recording import Channel, Recording
from dsp.speed import speed_from_vibration
from dsp.wear import CurveArrays
from service.analysis.twin_views import resolve
from tests.dsp import traps

CTX = resolve("paper-gb2-stage1")
KIN = traps.kinematics(CTX)
NOMINAL_HZ = CTX.op.speed_rad_s / (2 * np.pi)


@pytest.fixture(scope="module")
def base() -> traps.Trap:
    return traps.base(7)


def _check(trap: traps.Trap) -> None:
    profile = speed_from_vibration(trap.vibration, trap.fs_hz, KIN)
    assert profile.shaft_hz == pytest.approx(trap.shaft_hz, rel=2e-3)
    assert 0.0 <= profile.confidence <= 1.0


@pytest.mark.parametrize("trap", ["mains 50 Hz", "mains 60 Hz", "shaft harmonics", "bearing comb", "no first harmonic"])
def test_speed_traps(base, trap) -> None:
    make = {"mains 50 Hz": lambda b: traps.mains(b, 50.08), "mains 60 Hz": lambda b: traps.mains(b, 59.91),
            "shaft harmonics": traps.shaft_harmonics, "bearing comb": traps.bearing_comb,
            "no first harmonic": lambda b: traps.without_first_mesh_harmonic(b, 59)}[trap]
    _check(make(base))


def test_speed_at_10_db_snr() -> None:
    _check(traps.base(8, snr_db=10.0))


def _record(trap: traps.Trap) -> Recording:
    return Recording(trap.fs_hz, (Channel("vibration", trap.vibration.astype(np.float32)),), 0, None)


def test_ramps_keep_the_tsa_harmonics() -> None:
    """+-5 % over the record (no other wander): the speed within 0.2 %, the mesh harmonics below
    fs/4 that the constant-speed record measures to 1 % within 3 % of its. (Above fs/4 the order
    tracking's interpolation loses a few per cent more at the ramp's faster end: seen at 3.2 % on
    the top harmonic once the transfer path became a function of frequency and lifted it.)"""
    options = AnalysisOptions(teeth=59, shaft_orders=KIN.shaft_orders, mesh_orders=KIN.mesh_orders, harmonics=64)
    constant = traps.base(9, fluctuation_pct=0.0)
    ref = measure(_record(constant), options)
    below = ref.harmonics.orders * constant.shaft_hz < constant.fs_hz / 4
    strong = np.flatnonzero((ref.harmonics.amplitude > 100 * ref.harmonics.stderr) & below)
    assert strong.size >= 8
    for drift in (5.0, -5.0):
        ramp = traps.base(9, drift_pct=drift, fluctuation_pct=0.0)
        m = measure(_record(ramp), options)
        assert m.speed.shaft_hz == pytest.approx(ramp.shaft_hz, rel=2e-3)
        assert 3.5 < m.speed.variation_pct < 6.0
        ratio = m.harmonics.amplitude[strong] / ref.harmonics.amplitude[strong]
        assert np.all(np.abs(ratio - 1) < 0.03), ratio


def test_three_times_the_nominal_speed_is_a_mismatch_without_depth() -> None:
    fast = traps.base(8, speed_rpm=3 * NOMINAL_HZ * 60)
    options = AnalysisOptions(teeth=59, shaft_hz=NOMINAL_HZ, shaft_orders=KIN.shaft_orders, mesh_orders=KIN.mesh_orders)
    rng = np.random.default_rng(0)  # any curve: the mismatch must stop the fit before it is used
    curve = CurveArrays(np.linspace(0, 20, 5), np.linspace(0, 700, 5), rng.uniform(0.1, 1.0, (30, 5)))
    result = analyze(_record(fast), options, curve).to_dict()
    assert result["speed"]["shaft_hz"] == pytest.approx(fast.shaft_hz, rel=2e-3)  # the measured speed
    assert [e["code"] for e in result["quality"]["errors"]] == ["speed_mismatch"]
    wear = result["wear"]
    assert wear["depth_um"] is None and wear["state"] == "no_model" and wear["reason_code"] == "speed_mismatch"
    assert result["speed"]["nominal_hz"] == pytest.approx(NOMINAL_HZ) and result["speed"]["tolerance_pct"] == pytest.approx(10)
