"""CLI contract of `gearwatch analyze` and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.analysis.synthetic_files import write_record
from service.analysis.twin_views import resolve, simulate_record
from twin.synthesis import SynthesisSpec


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    d = tmp_path_factory.mktemp("records")
    ctx = resolve()
    spec = dict(duration_s=20.0, fs_hz=25600.0, snr_db=20.0, gain=3.0, path_seed=11,
                other_mesh_orders=ctx.gearbox.other_mesh_orders(0))
    base = simulate_record(ctx, hours=None, depth_um=0.0, synthesis=SynthesisSpec(**spec, seed=1)).record
    worn = simulate_record(ctx, hours=None, depth_um=8.0, synthesis=SynthesisSpec(**spec, seed=2)).record
    out = {"base": write_record(base, d / "base.wav"), "worn": write_record(worn, d / "worn.wav"),
           "worn_npz": write_record(worn, d / "worn.npz")}
    # a broken tooth: one impulse per revolution of the reference shaft, on the worn record
    rev = (np.diff((worn.tacho > 2.5).astype(int)) == 1).nonzero()[0]
    broken = worn.vibration.copy()
    for i in rev:
        broken[i + 300:i + 330] += 4.0 * np.hanning(30)
    from dataclasses import replace

    out["broken"] = write_record(replace(worn, vibration=broken.astype(np.float32)), d / "broken.wav")
    return out


@pytest.mark.contract
def test_analyze_json_contract(cli, records, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(tmp_path / "cache"))
    code, out, err = cli("analyze", str(records["worn"]), "--preset", "paper-gb2-stage1",
                         "--baseline", str(records["base"]), "--json")
    assert code == 0, err
    d = json.loads(out)
    assert set(d["speed"]) >= {"source", "shaft_hz", "variation_pct"} and d["speed"]["source"] == "tacho"
    assert set(d["tsa"]) >= {"revolutions", "points_per_rev"}
    assert set(d["mesh"]) >= {"found", "snr_db", "teeth", "order", "frequency_hz"} and d["mesh"]["found"]
    assert d["mesh"]["order"] == 59
    assert [h["k"] for h in d["harmonics"]] == [1, 2, 3, 4]
    assert all(set(h) >= {"k", "order", "frequency_hz", "amplitude"} for h in d["harmonics"])
    assert d["harmonics"][0]["sidebands"]["orders"] == [56, 57, 58, 60, 61, 62]
    names = {"rms", "peak", "crest_factor", "kurtosis", "fm0", "fm4", "na4", "nb4", "m6a", "m8a", "energy_ratio",
             "sideband_level_factor"}
    assert names <= set(d["indicators"])
    w = d["wear"]
    assert set(w) >= {"depth_um", "ci95_um", "hours_equivalent", "state", "calibrated", "fit_residual"}
    assert w["calibrated"] is True and w["state"] == "mild" and w["wear_state"] == "mild" and w["reason_code"] is None
    assert d["channel"] == d["record"]["vibration_channel"] and d["quality"]["errors"] == []
    sp = d["speed"]
    assert sp["confidence"] == 1.0 and sp["nominal_hz"] == pytest.approx(sp["shaft_hz"], rel=0.02)
    assert sp["tolerance_pct"] == pytest.approx(10.0) and isinstance(sp["alternatives"], list)
    assert w["ci95_um"][0] <= 8.0 <= w["ci95_um"][1] and abs(w["depth_um"] - 8.0) < 1.6
    assert isinstance(d["quality"]["warnings"], list)
    # the curve is cached: a second run reuses it
    assert list((tmp_path / "cache").glob("curve-*.npz"))
    # the baseline change test against the --baseline, and the local-fault finding
    assert set(d["change"]) >= {"statistic", "p_value", "significant", "drivers"}
    assert isinstance(d["change"]["significant"], bool) and 0 <= d["change"]["p_value"] <= 1
    assert all(set(x) == {"feature", "value", "baseline", "z"} for x in d["change"]["drivers"])
    assert set(d["local_fault"]) >= {"found", "shaft", "tooth", "severity_db", "indicators"}
    assert d["local_fault"]["found"] is False and d["local_fault"]["tooth"] is None
    code, out2, _ = cli("analyze", str(records["worn_npz"]), "--preset", "paper-gb2-stage1", "--json")
    assert json.loads(out2)["change"] is None
    u = json.loads(out2)["wear"]
    assert u["calibrated"] is False and u["ci95_um"][1] - u["ci95_um"][0] > w["ci95_um"][1] - w["ci95_um"][0]


def test_analyze_without_gear_model_has_no_wear(cli, records) -> None:
    code, out, _ = cli("analyze", str(records["worn"]), "--teeth", "59", "--json")
    d = json.loads(out)
    assert code == 0 and d["mesh"]["found"]
    assert d["wear"]["depth_um"] is None and d["wear"]["state"] == "no_model" and d["wear"]["reason_code"] == "no_curve"
    code, out, _ = cli("analyze", str(records["worn"]), "--json")
    d = json.loads(out)
    assert code == 0 and d["wear"] is None and d["mesh"]["teeth"] is None
    assert any("no gear model given" in w for w in d["quality"]["warnings"])
    code, out, _ = cli("analyze", "--help")
    assert "default" not in out.split("--preset")[1].split("--gear-file")[0]


@pytest.mark.contract
@pytest.mark.xfail(strict=True, reason="not yet met: an impulse added to an 8 um record, judged against a 0 um "
                   "baseline, is not found by the localised-energy test (the wear change dilutes it: 9.8 dB alone, "
                   "below the 12 dB threshold); the synthetic damaged-tooth figures are in benchmarks/RESULTS.md")
def test_local_fault_is_not_reported_as_wear(cli, records, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("GEARWATCH_CACHE_DIR", str(tmp_path / "cache"))
    code, out, err = cli("analyze", str(records["broken"]), "--preset", "paper-gb2-stage1",
                         "--baseline", str(records["base"]), "--json")
    d = json.loads(out)
    lf = d["local_fault"]
    assert lf["found"] and lf["shaft"] == "driver" and isinstance(lf["tooth"], int) and lf["severity_db"] > 10
    assert set(lf["indicators"]) == {"driver", "driven"} and "na4" in lf["indicators"]["driver"]
    assert d["wear"]["state"] == "unexplained" and d["wear"]["reason_code"] == "local_fault"
    assert d["wear"]["depth_um"] is None and "local fault" in d["wear"]["reason"]
    assert any("local fault" in w for w in d["quality"]["warnings"])
    ch = d["change"]
    assert ch["significant"] and ch["p_value"] < 1e-3 and ch["drivers"]
    assert set(ch["drivers"][0]) == {"feature", "value", "baseline", "z"}


@pytest.mark.parametrize("args, needle", [
    (["analyze", "/nonexistent.wav", "--teeth", "59"], "does not exist"),
    (["analyze", "{worn}", "--teeth", "59", "--channel", "7"], "does not exist"),
    (["analyze", "{worn}", "--teeth", "59", "--tacho-channel", "x"], "not found"),
    (["analyze", "{worn}", "--teeth", "59", "--shaft-rpm", "100", "--shaft-hz", "2"], "one of them"),
    (["analyze", "{worn}", "--teeth", "59", "--preset", "paper-gb2"], "one of them"),
    (["analyze", "{worn}", "--baseline", "{base}"], "needs a gear model"),
    (["analyze", "{worn}", "--teeth", "59", "--pulses-per-rev", "0"], "pulses-per-rev"),
])
def test_analyze_errors_are_one_line(cli, records, args, needle) -> None:
    args = [a.format(worn=records["worn"], base=records["base"]) for a in args]
    code, out, err = cli(*args)
    assert code == 2, err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1 and out == ""


def test_analyze_short_record_and_missing_fs(cli, tmp_path: Path) -> None:
    short = tmp_path / "short.npy"
    np.save(short, np.sin(np.arange(20000) * 0.3))
    code, _, err = cli("analyze", str(short), "--teeth", "59", "--fs", "25600", "--shaft-rpm", "20")
    assert code == 2 and "revolutions" in err
    code, _, err = cli("analyze", str(short), "--teeth", "59")
    assert code == 2 and "give fs" in err


def test_a_flat_float32_channel_is_named_with_its_value_not_numpy_repr(cli, tmp_path: Path) -> None:
    flat = tmp_path / "flat.npy"
    np.save(flat, np.zeros(51200, dtype=np.float32))
    code, _, err = cli("analyze", str(flat), "--teeth", "59", "--fs", "25600")
    assert code == 2 and "is flat (all samples 0)" in err and "np." not in err, err
