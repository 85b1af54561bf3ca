"""The real recordings in ../shared/data and their known answers (shared/data/README.md).
Skipped, with the reason, where the shared folder is absent."""

from __future__ import annotations

import json

import pytest

from tests.conftest import SHARED
from twin.presets import PRESET_NAMES

DATA = SHARED / "data"
SQ = DATA / "spectraquest-gearbox"
CWRU = DATA / "cwru-bearing"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared recordings not found at {DATA}")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("curves")


def run(cli, *args):
    code, out, err = cli("analyze", *args, "--json")
    assert code == 0, err
    return json.loads(out)


def _sq_speed(cli, name: str, channel: int, fs: int) -> float:
    """The speed as if fs were 12800 Hz: the record's speed in orders of the true one."""
    d = run(cli, str(SQ / f"{name}.csv.gz"), "--teeth", "32", "--fs", str(fs), "--channel", str(channel))
    assert d["channel"] == f"a{channel + 1}" and 0 <= d["speed"]["confidence"] <= 1
    return d["speed"]["shaft_hz"] * 12800 / fs


def _agree(speeds: list[float]) -> None:
    assert (max(speeds) - min(speeds)) / min(speeds) < 1e-3, speeds
    assert speeds[0] == pytest.approx(29.75, rel=2e-3)


@pytest.mark.contract
def test_spectraquest_speed_consistent_across_channels(cli) -> None:
    """No tacho, 32 teeth: the four channels of the healthy file and the default one of the broken
    file at 12800 Hz, and channel a1 at 12900 Hz, agree within 0.1 %, within 0.2 % of 29.75 Hz."""
    _agree([_sq_speed(cli, "h30hz0", c, 12800) for c in range(4)] + [_sq_speed(cli, "h30hz0", 0, 12900),
                                                                      _sq_speed(cli, "b30hz0", 0, 12800)])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["h30hz0", "b30hz0"])
def test_spectraquest_speed_every_channel_and_rate(cli, name) -> None:
    _agree([_sq_speed(cli, name, c, fs) for fs in (12800, 12900) for c in range(4)])


@pytest.mark.contract
def test_spectraquest_healthy_vs_broken_harmonics(cli) -> None:
    healthy = run(cli, str(SQ / "h30hz0.csv.gz"), "--teeth", "32", "--fs", "12800")
    broken = run(cli, str(SQ / "b30hz0.csv.gz"), "--teeth", "32", "--fs", "12800")
    h = [x["amplitude"] for x in healthy["harmonics"]]
    b = [x["amplitude"] for x in broken["harmonics"]]
    assert healthy["mesh"]["found"] and broken["mesh"]["found"]
    assert h[1] > h[0] and h[2] > h[0]  # healthy: harmonics 2-3 dominate
    assert b[0] == max(b)  # broken: harmonic 1 dominates
    assert healthy["record"]["channels"] == ["a1", "a2", "a3", "a4"] and healthy["record"]["vibration_channel"] == "a1"
    # a tooth count is a gear model without a twin curve: a wear object, no depth
    assert healthy["wear"]["depth_um"] is None and healthy["wear"]["reason_code"] == "no_curve"


@pytest.mark.contract
def test_spectraquest_under_the_wrong_gearbox_has_no_depth(cli, cache, monkeypatch) -> None:
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(cache))
    d = run(cli, str(SQ / "h30hz0.csv.gz"), "--preset", "paper-gb2-stage1", "--fs", "12800")
    assert d["wear"]["depth_um"] is None and d["wear"]["state"] in ("no_model", "unexplained")


@pytest.mark.contract
def test_cwru_has_no_gear_mesh_and_the_bpfi_envelope_line(cli) -> None:
    ir = run(cli, str(CWRU / "IR007_0.mat"), "--fs", "12000")
    assert ir["mesh"]["found"] is False and ir["wear"] is None
    assert any("no gear model given" in w for w in ir["quality"]["warnings"])
    assert ir["speed"]["shaft_rpm"] == pytest.approx(1797.0)  # the file's RPM variable
    # 5.3984 x the nominal 1797 rpm; an independent scipy Butterworth + Hilbert gives the same line
    # (161.68 Hz): the shaft ran ~0.3 % below nominal. To two decimals it is the known 5.40.
    assert 5.40 <= round(ir["envelope"]["peak_order"], 2) <= 5.42


@pytest.mark.contract
@pytest.mark.parametrize("teeth", [13, 23, 32, 47, 59, 80])
def test_cwru_no_mesh_for_any_tooth_count(cli, teeth) -> None:
    for name in ("IR007_0", "normal_0"):
        d = run(cli, str(CWRU / f"{name}.mat"), "--fs", "12000", "--teeth", str(teeth))
        assert d["mesh"]["found"] is False, (name, d["speed"], d["mesh"])
        assert d["wear"]["depth_um"] is None


@pytest.mark.contract
def test_cwru_no_depth_under_the_paper_preset(cli, cache, monkeypatch) -> None:
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(cache))
    for name in ("IR007_0", "normal_0"):
        d = run(cli, str(CWRU / f"{name}.mat"), "--fs", "12000", "--preset", "paper-gb2-stage1")
        assert d["mesh"]["found"] is False and d["wear"]["depth_um"] is None


@pytest.mark.slow
@pytest.mark.parametrize("preset", [p for p in PRESET_NAMES if p != "paper-gb2-stage1"])
def test_cwru_no_depth_under_any_preset(cli, cache, monkeypatch, preset) -> None:
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(cache))
    for name in ("IR007_0", "normal_0"):
        d = run(cli, str(CWRU / f"{name}.mat"), "--fs", "12000", "--preset", preset)
        assert d["wear"]["depth_um"] is None, (name, preset, d["wear"], d["speed"])
