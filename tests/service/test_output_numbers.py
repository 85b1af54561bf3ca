"""Numbers the service derives from its inputs come out as the inputs' decimals (no float noise
from a grid or a round trip)."""

from __future__ import annotations

import re

import numpy as np

from db.models import Asset
from dsp.wear import even_grid
from service.analysis.twin_views import context_for, geometry_payload
from service.fleet.assets import asset_machine, operating_range_of
from tests.service.helpers import PRESET, h, synthetic_wav, upload

def _short(x: float) -> bool:
    """A value on a 0.05 um grid (or a tolerance in whole per cent) printed as its decimal."""
    return len(repr(float(x)).split(".")[-1]) <= 4


def test_even_grid_points_are_their_decimals() -> None:
    g = even_grid(0.0, 20.0, 401)
    assert all(float(x) == i / 20 for i, x in enumerate(g))  # each the double nearest its decimal i / 20
    assert all(_short(x) for x in g) and g[0] == 0.0 and g[-1] == 20.0
    assert np.allclose(g, np.linspace(0.0, 20.0, 401), rtol=0, atol=1e-12)


def test_upload_json_and_fleet_csv_carry_no_float_noise(client, keys) -> None:
    w = h(keys["write"])
    a = client.post("/api/v1/assets", json={"name": "c", "preset": PRESET}, headers=w).json()
    for i, depth in enumerate((0.0, 7.5)):
        res = upload(client, keys["write"], a["id"], synthetic_wav(depth, 300 + i, duration_s=2.0), f"r{i}.wav",
                     recorded_at=f"2026-03-0{i + 1}T06:00:00+00:00", operating_hours=10.1 * i,
                     speed_rpm=204.1, **({"baseline_depth_um": 0} if i == 0 else {}))
        assert res.status_code == 201, res.text
        d = res.json()["analysis"]
        assert d["speed"]["tolerance_pct"] == 10.0, d["speed"]
        assert all(_short(x) for x in d["wear"]["ci95_um"]), d["wear"]["ci95_um"]
    fleet = client.get("/api/v1/fleet/health", headers={**w, "Accept": "text/csv"}).text
    assert not re.search(r"\d\.\d*(0{6,}|9{6,})\d", fleet), fleet


def test_a_gear_files_speed_reads_back_as_given() -> None:
    """A gear file's 1000 rpm is 1000 in the asset's default operating range and the twin's shaft
    speeds (the twin keeps rpm; rad/s is derived for the physics only)."""
    box = {"stages": [{"driver": {"teeth": 32}, "driven": {"teeth": 80}, "normal_module_mm": 1.5,
                       "helix_angle_deg": 0.0, "face_width_mm": 12.0}],
           "operating_point": {"speed_rpm": 1000, "torque_nm": 10.1}}
    asset = Asset(name="rig", gearbox=box, preset=None, stage=None, operating_range=None)
    assert operating_range_of(asset) == {"speed_rpm": [500.0, 1500.0], "torque_nm": [5.05, 15.15]}
    ctx = context_for(asset_machine(asset), "rig", None)
    assert ctx.op.speed_rpm == 1000 and geometry_payload(ctx)["shaft_speeds_rpm"]["driver"] == 1000
    assert geometry_payload(ctx)["shaft_speeds_rpm"]["driven"] == 400
