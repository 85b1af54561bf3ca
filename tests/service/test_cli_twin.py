"""CLI contract of the twin commands: names other tools rely on."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

TABLE2 = {
    "paper-gb1-stage1": (22.22, 2.8902, 1.6514),
    "paper-gb1-stage2": (20.48, 1.2889, 1.5927),
    "paper-gb2-stage1": (20.48, 1.2889, 1.5927),
    "paper-gb2-stage2": (22.22, 2.8902, 1.6518),
}

SPUR_TOML = """
name = "spur test pair"
[[stages]]
normal_module_mm = 3.0
helix_angle_deg = 0.0
face_width_mm = 20.0
[stages.driver]
teeth = 28
[stages.driven]
teeth = 47
[operating_point]
speed_rpm = 1500
torque_nm = 150
"""


@pytest.mark.contract
@pytest.mark.parametrize("name", sorted(TABLE2))
def test_geometry_json_contract(cli_json, name: str) -> None:
    data = cli_json("twin", "geometry", "--preset", name, "--convention", "paper")
    for key in ("transverse_pressure_angle_deg", "overlap_ratio", "transverse_contact_ratio",
                "transverse_contact_ratio_feasible", "base_pitch_transverse_mm", "interference",
                "mesh_frequency_hz", "shaft_speeds_rpm", "convention", "profile_shift"):
        assert key in data, key
    assert set(data["shaft_speeds_rpm"]) == {"driver", "driven"}
    assert set(data["profile_shift"]) == {"driver", "driven"}
    assert data["convention"] == "paper"
    alpha, eps_b, eps_a = TABLE2[name]
    assert round(data["transverse_pressure_angle_deg"], 2) == alpha
    assert f"{data['overlap_ratio']:.4g}" == f"{eps_b:.4g}"
    assert f"{data['transverse_contact_ratio']:.4g}" == f"{eps_a:.4g}"
    assert isinstance(data["interference"], bool)


@pytest.mark.contract
def test_geometry_defaults_and_overrides(cli_json) -> None:
    data = cli_json("twin", "geometry")
    assert data["convention"] == "iso"
    assert data["mesh_frequency_hz"] == pytest.approx(200.56, rel=1e-4)
    assert data["profile_shift"]["driven"] == pytest.approx(0.30)
    faster = cli_json("twin", "geometry", "--speed-rpm", "407.9156")
    assert faster["mesh_frequency_hz"] == pytest.approx(2 * 200.558, rel=1e-4)
    assert faster["shaft_speeds_rpm"]["driven"] == pytest.approx(407.9156 * 59 / 13)
    stage2 = cli_json("twin", "geometry", "--preset", "paper-gb2", "--stage", "2")
    assert stage2["teeth"] == {"driver": 47, "driven": 58}
    assert stage2["mesh_frequency_hz"] == pytest.approx(725.10, rel=1e-4)


@pytest.mark.contract
def test_lubrication_json_contract(cli_json) -> None:
    data = cli_json("twin", "lubrication", "--convention", "paper")
    for key in ("lambda_pitch", "lambda_min", "lambda_max", "regime", "loa_position_mm", "lambda"):
        assert key in data, key
    assert len(data["loa_position_mm"]) == len(data["lambda"]) > 10
    assert data["lambda_pitch"] == pytest.approx(0.341, rel=0.02)
    assert data["regime"] == "boundary"
    assert data["lambda_min"] <= data["lambda_pitch"] <= data["lambda_max"]
    assert data["known_discrepancy"]["paper_lambda"]
    high = cli_json("twin", "lubrication", "--preset", "paper-gb2", "--stage", "2", "--convention", "paper")
    assert high["lambda_pitch"] == pytest.approx(0.938, rel=0.02)


@pytest.mark.contract
def test_wear_json_contract(cli_json) -> None:
    data = cli_json("twin", "wear", "--hours", "180,360,540,720")
    assert data["hours"] == [180, 360, 540, 720]
    assert len(data["max_depth_um"]) == 4 and len(data["dry_archard_max_depth_um"]) == 4
    assert data["max_depth_member"] in ("driver", "driven")
    assert data["max_depth_region"] in ("root", "pitch", "tip")
    for member in ("driver", "driven"):
        m = data["members"][member]
        grid = m["depth_um"]
        assert len(grid) == len(m["profile_mm"]) and all(len(row) == len(m["width_mm"]) for row in grid)
    top = max(max(row) for row in data["members"][data["max_depth_member"]]["depth_um"])
    assert top == pytest.approx(data["max_depth_um"][-1])
    assert data["max_depth_um"] == sorted(data["max_depth_um"])


@pytest.mark.contract
def test_gear_file_json_and_toml(cli_json, tmp_path: Path) -> None:
    spur = tmp_path / "spur.toml"
    spur.write_text(SPUR_TOML)
    geo = cli_json("twin", "geometry", "--gear-file", str(spur))
    assert geo["overlap_ratio"] == 0.0
    assert geo["mesh_frequency_hz"] == pytest.approx(28 * 1500 / 60)
    wear = cli_json("twin", "wear", "--gear-file", str(spur), "--hours", "100")
    assert wear["max_depth_um"][0] > 0
    helical = tmp_path / "pair.json"
    helical.write_text(json.dumps({
        "driver": {"teeth": 59}, "driven": {"teeth": 13}, "normal_module_mm": 2, "helix_angle_deg": 13,
        "face_width_mm": 36, "centre_distance_mm": 74, "composite_roughness_um": 1.1,
        "operating_point": {"speed_rpm": 203.957781, "torque_nm": 491.7},
    }))
    a = cli_json("twin", "lubrication", "--gear-file", str(helical))
    b = cli_json("twin", "lubrication")
    assert a["lambda_pitch"] == pytest.approx(b["lambda_pitch"], rel=1e-4)


@pytest.mark.parametrize("args, needle", [
    (["twin", "geometry", "--preset", "nope"], "preset='nope'"),
    (["twin", "geometry", "--stage", "3"], "stage"),
    (["twin", "geometry", "--speed-rpm", "-5"], "--speed-rpm"),
    (["twin", "wear", "--hours", "abc"], "--hours"),
    (["twin", "wear", "--hours", "360,180"], "increasing"),
    (["twin", "geometry", "--gear-file", "/nonexistent/gear.toml"], "does not exist"),
    (["twin", "geometry", "--preset", "paper-gb2", "--gear-file", "x.toml"], "not both"),
])
def test_cli_errors_are_one_line(cli, args, needle) -> None:
    code, out, err = cli(*args)
    assert code == 2
    assert out == ""
    assert needle in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("content, needle", [
    ("{not json", "not valid JSON"),
    ("stages = [", "not valid TOML"),
    ('{"driver": {"teeth": 0}, "driven": {"teeth": 13}, "normal_module_mm": 2, "helix_angle_deg": 13, '
     '"face_width_mm": 36, "operating_point": {"speed_rpm": 100, "torque_nm": 10}}', "teeth=0"),
    ('{"driver": {"teeth": 59}, "driven": {"teeth": 13}, "normal_module_mm": 2, "helix_angle_deg": 47, '
     '"face_width_mm": 36, "operating_point": {"speed_rpm": 100, "torque_nm": 10}}', "helix_angle_deg"),
    ('{"driver": {"teeth": 59}, "driven": {"teeth": 13}, "normal_module_mm": 2, "helix_angle_deg": 13, '
     '"face_width_mm": 36, "centre_distance_mm": 50, "operating_point": {"speed_rpm": 100, "torque_nm": 10}}',
     "centre_distance_mm=50"),
])
def test_bad_gear_files(cli, tmp_path: Path, content: str, needle: str) -> None:
    path = tmp_path / ("g.json" if content.startswith("{") else "g.toml")
    path.write_text(content)
    code, out, err = cli("twin", "geometry", "--gear-file", str(path))
    assert code == 2 and out == ""
    assert needle in err and "Traceback" not in err


@pytest.mark.contract
def test_console_script_json_stdout_is_pure() -> None:
    exe = Path(sys.executable).with_name("gearwatch")
    proc = subprocess.run([str(exe), "twin", "geometry", "--convention", "paper", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert math.isclose(data["transverse_contact_ratio"], 1.5927, rel_tol=1e-4)


@pytest.mark.contract
def test_stiffness_json_contract(cli_json, tmp_path: Path) -> None:
    data = cli_json("twin", "stiffness", "--convention", "paper")
    assert data["hours"] == [0]
    for key in ("mean_n_per_m", "max_n_per_m", "min_n_per_m", "peak_to_peak_ratio", "static_te_mean_um"):
        assert isinstance(data[key], list) and len(data[key]) == 1, key
    assert len(data["mesh_phase"]) == len(data["total_n_per_m"]) == 512
    assert data["mean_n_per_m"][0] == pytest.approx(5.16e8, rel=0.10)
    assert abs(data["peak_to_peak_ratio"][0] - 0.125) < 0.03
    assert data["direction"] == "transverse line of action"
    worn = cli_json("twin", "stiffness", "--hours", "0,180,360,540,720", "--points-per-mesh", "128")
    assert len(worn["mean_n_per_m"]) == 5 and len(worn["total_n_per_m"]) == 128
    assert worn["mean_n_per_m"] == sorted(worn["mean_n_per_m"], reverse=True)
    assert worn["static_te_mean_um"] == sorted(worn["static_te_mean_um"])
    spur = tmp_path / "spur.toml"
    spur.write_text(SPUR_TOML)
    spur_data = cli_json("twin", "stiffness", "--gear-file", str(spur))
    assert spur_data["peak_to_peak_ratio"][0] > 0.3  # one and two pairs alternate
    assert spur_data["normal_to_transverse_factor"] == 1.0


def test_stiffness_bad_options(cli) -> None:
    code, out, err = cli("twin", "stiffness", "--points-per-mesh", "2")
    assert code == 2 and "points_per_mesh" in err and out == ""
    code, out, err = cli("twin", "stiffness", "--damping-ratio", "3")
    assert code == 2 and "damping_ratio" in err


@pytest.mark.contract
def test_params_json_contract(cli_json) -> None:
    data = cli_json("twin", "params")
    assert data["friction_coefficient"] == {"value": 0.05, "unit": "1"}
    assert data["driven_bearing_radial_n_per_m"]["unit"] == "N/m"
    assert all(set(v) == {"value", "unit"} for v in data.values())


@pytest.mark.contract
def test_curves_json_contract(cli_json) -> None:
    data = cli_json("twin", "curves", "--hours", "0,360,720", "--harmonics", "3")
    for key in ("hours", "wear_depth_um", "mesh_frequency_hz", "amplitudes", "units", "sensor", "solver"):
        assert key in data, key
    assert data["hours"] == [0, 360, 720]
    assert len(data["amplitudes"]) == 3 and all(len(row) == 3 for row in data["amplitudes"])
    assert data["units"] == "m/s^2"
    assert data["mesh_frequency_hz"] == pytest.approx(200.558, rel=1e-5)
    assert data["solver"].startswith("periodic")
    assert data["periodic"] is True and data["periodic_states"] == [True, True, True]
    paper = cli_json("twin", "curves", "--depths-um", "0,5", "--wear-coupling", "paper")
    assert paper["wear_coupling"] == "paper" and paper["wear_depth_um"] == pytest.approx([0, 5])


@pytest.mark.contract
@pytest.mark.parametrize("suffix", [".wav", ".npz", ".csv"])
def test_simulate_contract_and_round_trip(cli_json, tmp_path: Path, suffix: str) -> None:
    import numpy as np
    from scipy.io import wavfile

    out = tmp_path / f"rec{suffix}"
    truth = cli_json("simulate", "--hours", "360", "--duration", "3", "--fs", "12800", "--snr-db", "40",
                     "--gain", "2", "--path-seed", "5", "--seed", "9", "--out", str(out))
    for key in ("wear_depth_um", "hours", "mesh_frequency_hz", "shaft_hz", "mesh_order", "fs", "seed", "path_seed"):
        assert key in truth, key
    assert truth["mesh_order"] == 59 and truth["seed"] == 9 and truth["path_seed"] == 5
    assert truth["mesh_frequency_hz"] == pytest.approx(truth["shaft_hz"] * 59)
    if suffix == ".wav":
        fs, data = wavfile.read(out)
        assert data.dtype == np.float32 and data.shape == (3 * 12800, 2)
        vib, tacho = data[:, 0], data[:, 1]
    elif suffix == ".npz":
        with np.load(out, allow_pickle=False) as z:
            vib, tacho, fs = z["vibration"], z["tacho"], float(z["fs"])
    else:
        table = np.loadtxt(out, delimiter=",", skiprows=1)
        fs = 1 / np.diff(table[:, 0]).mean()
        vib, tacho = table[:, 1], table[:, 2]
    assert fs == pytest.approx(12800, rel=1e-6)
    edges = np.flatnonzero(np.diff((tacho > 2.5).astype(int)) == 1)
    assert fs / np.diff(edges).mean() == pytest.approx(truth["shaft_hz"], rel=5e-3)
    spec = np.abs(np.fft.rfft(vib * np.hanning(vib.size)))
    f = np.fft.rfftfreq(vib.size, 1 / fs)
    i = np.argmin(abs(f - truth["mesh_frequency_hz"]))
    assert spec[i - 3:i + 4].max() > 20 * np.median(spec)


def test_simulate_same_samples_as_twin(cli_json, tmp_path: Path) -> None:
    """The WAV holds exactly the float32 samples the twin synthesised (no rescaling, no dither)."""
    import numpy as np
    from scipy.io import wavfile

    from service.analysis.twin_views import resolve, simulate_record
    from twin.synthesis import SynthesisSpec

    out = tmp_path / "r.wav"
    cli_json("simulate", "--depth-um", "4", "--duration", "1", "--fs", "8000", "--seed", "3", "--out", str(out))
    ctx = resolve()
    sim = simulate_record(ctx, hours=None, depth_um=4.0, synthesis=SynthesisSpec(
        duration_s=1.0, fs_hz=8000.0, seed=3, other_mesh_orders=ctx.gearbox.other_mesh_orders(0)))
    _, data = wavfile.read(out)
    np.testing.assert_array_equal(data[:, 0], sim.record.vibration)
    np.testing.assert_array_equal(data[:, 1], sim.record.tacho)


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--hours", "1", "--duration", "1", "--fs", "8000", "--out", "x.mp3"], "unsupported extension"),
    (["simulate", "--duration", "1", "--fs", "8000", "--out", "x.wav"], "exactly one"),
    (["simulate", "--hours", "1", "--depth-um", "2", "--duration", "1", "--fs", "8000", "--out", "x.wav"], "exactly one"),
    (["simulate", "--hours", "1", "--duration", "1", "--fs", "300", "--out", "x.wav"], "fs_hz"),
    (["simulate", "--hours", "1", "--duration", "1", "--fs", "8000", "--out", "x.wav", "--set", "mu"], "NAME=VALUE"),
    (["simulate", "--hours", "1", "--duration", "1", "--fs", "8000", "--out", "x.wav", "--set", "mass=2"], "unknown"),
    (["simulate", "--hours", "1", "--duration", "1", "--fs", "8000.5", "--out", "x.wav"], "integer sampling rate"),
    (["simulate", "--hours", "1", "--duration", "1", "--fs", "8000", "--out", "/nonexistent/dir/x.wav"], "does not exist"),
    (["twin", "curves", "--hours", "0,1", "--depths-um", "1"], "not both"),
    (["twin", "curves", "--depths-um", "5,1"], "increasing"),
])
def test_simulate_and_curves_errors(cli, tmp_path: Path, monkeypatch, args, needle) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(*args)
    assert code == 2, err
    assert needle in err and "Traceback" not in err
    assert not list(tmp_path.glob("*.wav"))  # nothing half-written
