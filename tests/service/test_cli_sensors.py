"""`simulate --sensor` and `analyze --sensor`: one channel per position from one solution, every
channel measured (the SpectraQuest rig's four accelerometers: tests/service/test_sensor_uploads.py)."""

from __future__ import annotations

import numpy as np


def test_simulate_writes_a_channel_per_position_and_analyze_reads_each(cli, cli_json, tmp_path) -> None:
    out = tmp_path / "three.npz"
    truth = cli_json("simulate", "--out", str(out), "--depth-um", "4", "--duration", "4", "--path-seed", "8",
                     "--sensor", "driven_y", "--sensor", "driver_y", "--sensor", "0.98*driven_z + 0.17*driven_y")
    assert [s["channel"] for s in truth["sensors"]] == ["driven_y", "driver_y", "vibration_3"]
    with np.load(out) as z:
        assert sorted(z.files) == ["driven_y", "driver_y", "fs", "tacho", "vibration_3"]
        # each position its own pattern and path: no channel a scaled copy of another
        assert abs(np.corrcoef(z["driven_y"], z["driver_y"])[0, 1]) < 0.99
    a = cli_json("analyze", str(out), "--teeth", "59", "--sensor", "driven_y=driven_y", "--sensor", "driver_y=driver_y",
                 "--sensor", "vibration_3=0.98*driven_z + 0.17*driven_y")
    assert [s["position"] for s in a["sensors"]] == ["driven_y", "driver_y", "0.98*driven_z + 0.17*driven_y"]
    assert all(s["mesh_found"] for s in a["sensors"]) and a["record"]["vibration_channel"] == "driven_y"
    assert len({round(s["shaft_hz"], 6) for s in a["sensors"]}) == 1  # one tacho: one speed for every channel
    one = cli_json("analyze", str(out), "--teeth", "59", "--sensor", "driven_y=driven_y", "--sensor", "driver_y=driver_y",
                   "--channel", "driver_y")
    assert one["record"]["vibration_channel"] == "driver_y" and "sensors" not in one
    code, _, err = cli("analyze", str(out), "--teeth", "59", "--sensor", "driven_y=driven_q")
    assert code != 0 and "driven_q" in err
    code, _, err = cli("analyze", str(out), "--teeth", "59", "--sensor", "driven_y=driven_y", "--channel", "tacho")
    assert code != 0 and "--channel 'tacho'" in err

