"""The real recordings in ../shared/data and their known answers (shared/data/README.md).
Skipped, with the reason, where the shared folder is absent."""

from __future__ import annotations

import json

import pytest

from tests.conftest import SHARED

DATA = SHARED / "data"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared recordings not found at {DATA}")


def run(cli, *args):
    code, out, err = cli("analyze", *args, "--json")
    assert code == 0, err
    return json.loads(out)


@pytest.mark.contract
def test_spectraquest_speed_consistent_across_channels(cli) -> None:
    for name in ("h30hz0", "b30hz0"):
        speeds = [run(cli, str(DATA / "spectraquest-gearbox" / f"{name}.csv.gz"), "--teeth", "32", "--fs", "12800",
                      "--channel", str(c))["speed"]["shaft_hz"] for c in range(4)]
        assert (max(speeds) - min(speeds)) / min(speeds) < 1e-3, (name, speeds)
        assert 29 < speeds[0] < 31  # a 30 Hz setting, fs assumed 12800 Hz (the true fs is unknown)


@pytest.mark.contract
def test_spectraquest_healthy_vs_broken_harmonics(cli) -> None:
    healthy = run(cli, str(DATA / "spectraquest-gearbox" / "h30hz0.csv.gz"), "--teeth", "32", "--fs", "12800")
    broken = run(cli, str(DATA / "spectraquest-gearbox" / "b30hz0.csv.gz"), "--teeth", "32", "--fs", "12800")
    h = [x["amplitude"] for x in healthy["harmonics"]]
    b = [x["amplitude"] for x in broken["harmonics"]]
    assert healthy["mesh"]["found"] and broken["mesh"]["found"]
    assert h[1] > h[0] and h[2] > h[0]  # healthy: harmonics 2-3 dominate
    assert b[0] == max(b)  # broken: harmonic 1 dominates
    assert healthy["record"]["channels"] == ["a1", "a2", "a3", "a4"] and healthy["record"]["vibration_channel"] == "a1"


@pytest.mark.contract
def test_cwru_has_no_gear_mesh_and_the_bpfi_envelope_line(cli) -> None:
    ir = run(cli, str(DATA / "cwru-bearing" / "IR007_0.mat"), "--fs", "12000")
    assert ir["mesh"]["found"] is False and ir["wear"] is None
    assert ir["speed"]["shaft_rpm"] == pytest.approx(1797.0)  # the file's RPM variable
    # 5.3984 x the nominal 1797 rpm; an independent scipy Butterworth + Hilbert gives the same line
    # (161.68 Hz): the shaft ran ~0.3 % below nominal. To two decimals it is the known 5.40.
    assert 5.40 <= round(ir["envelope"]["peak_order"], 2) <= 5.42
    with_teeth = run(cli, str(DATA / "cwru-bearing" / "IR007_0.mat"), "--fs", "12000", "--teeth", "32")
    assert with_teeth["mesh"]["found"] is False and with_teeth["wear"] is None
    normal = run(cli, str(DATA / "cwru-bearing" / "normal_0.mat"), "--fs", "12000", "--preset", "paper-gb2-stage1")
    assert normal["mesh"]["found"] is False and normal["wear"] is None
