"""Physically absurd inputs: each is a 422 naming the field and its bound, before any
analysis, and nothing is stored; values at the bounds are taken."""

from __future__ import annotations

import io

import numpy as np
import pytest
import soundfile as sf

from db.models import Asset
from service.fleet.assets import nominal_operating_point
from service.ingest.readers import ReadOptions, UnreadableRecord, read_bytes
from service.records.meta import FIELD_BOUNDS, UploadMeta
from tests.service.helpers import PRESET, h, synthetic_wav, upload


ABSURD = [
    ("fs", "1e-300", "from 100 to 1e+06 Hz"),
    ("fs", "1e300", "from 100 to 1e+06 Hz"),
    ("fs", "99.9", "from 100 to 1e+06 Hz"),
    ("speed_rpm", "1e300", "from 1 to 100000 rpm"),
    ("speed_rpm", "0.5", "from 1 to 100000 rpm"),
    ("speed_rpm", "inf", "from 1 to 100000 rpm"),
    ("torque_nm", "1e300", "from 0 to 1e+07 N m"),
    ("torque_nm", "-1", "from 0 to 1e+07 N m"),
    ("operating_hours", "-1", "from 0 to 1e+06 h"),
    ("operating_hours", "1e7", "from 0 to 1e+06 h"),
    ("pulses_per_rev", "10001", "from 1 to 10000 pulses"),
    ("baseline_depth_um", "-0.1", "from 0 to 1000 um"),
    ("torque_uncertainty_pct", "0", "from 0.1 to 99 %"),
    ("torque_uncertainty_pct", "150", "from 0.1 to 99 %"),
]


def test_absurd_fields_are_422_naming_field_and_bound(client, keys, asset) -> None:
    for field, value, bound in ABSURD:
        r = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), **{field: value})
        assert r.status_code == 422, (field, value, r.text)
        detail = r.json()["detail"]
        assert detail.startswith(f"{field}=") and bound in detail, (field, value, detail)
    assert client.get(f"/api/v1/assets/{asset['id']}/records", headers=h(keys["read"])).json()["count"] == 0


def test_torque_within_ten_times_the_assets_nominal(client, keys, asset) -> None:
    nominal = nominal_operating_point(Asset(preset=PRESET, gearbox=None, stage=None))[1]
    assert 0 < 10.5 * nominal < 1e7  # inside the absolute bound: only the asset's own bound refuses it
    for torque in (10.5 * nominal, nominal / 10.5):
        r = upload(client, keys["write"], asset["id"], synthetic_wav(0.0, 0), torque_nm=f"{torque:.6g}")
        assert r.status_code == 422, r.text
        assert "torque_nm=" in r.json()["detail"] and "10x" in r.json()["detail"]


def test_values_at_the_bounds_are_taken() -> None:
    at_bounds = {name: lo for name, (lo, _, _) in FIELD_BOUNDS.items()}
    UploadMeta(**at_bounds).check()
    UploadMeta(**{name: hi for name, (_, hi, _) in FIELD_BOUNDS.items()}).check()


def test_sampling_rate_carried_by_the_file_is_bounded() -> None:
    buf = io.BytesIO()
    sf.write(buf, np.sin(np.arange(4000) / 3.0), 50, format="WAV", subtype="FLOAT")
    with pytest.raises(UnreadableRecord, match=r"fs=50.0 \(carried by the wav file\) is outside its bounds"):
        read_bytes(buf.getvalue(), "slow.wav")
    with pytest.raises(UnreadableRecord, match="from 100 to 1e"):
        read_bytes(buf.getvalue(), "slow.wav", ReadOptions(fs_hz=2e6, force_fs=True))
