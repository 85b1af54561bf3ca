"""`--wear-rate-scale S` on `gearwatch twin wear` and `gearwatch simulate`: s multiplies
the wear coefficient, so the wear after H hours at s is the twin's after s H hours."""

from __future__ import annotations

import pytest

COARSE = ("--profile-cells", "12", "--width-cells", "8")


def test_twin_wear_scale_rescales_hours(cli_json) -> None:
    fast = cli_json("twin", "wear", "--hours", "180", "--wear-rate-scale", "2", *COARSE)
    slow = cli_json("twin", "wear", "--hours", "360", *COARSE)
    assert fast["wear_rate_scale"] == 2.0 and slow["wear_rate_scale"] == 1.0
    assert fast["max_depth_um"][0] == pytest.approx(slow["max_depth_um"][0], rel=0.02)


def test_simulate_scale_is_the_depth_of_scaled_hours(cli_json, tmp_path) -> None:
    common = ("simulate", "--duration", "0.5", "--fs", "4000")
    fast = cli_json(*common, "--out", str(tmp_path / "a.npz"), "--hours", "40", "--wear-rate-scale", "3")
    slow = cli_json(*common, "--out", str(tmp_path / "b.npz"), "--hours", "120")
    assert fast["hours"] == 40 and fast["wear_rate_scale"] == 3.0
    assert fast["wear_depth_um"] == pytest.approx(slow["wear_depth_um"], rel=1e-6)


@pytest.mark.parametrize("args", [
    ["twin", "wear", "--wear-rate-scale", "0"],
    ["simulate", "--out", "x.npz", "--duration", "1", "--fs", "4000", "--hours", "10", "--wear-rate-scale", "-1"],
])
def test_bad_scale_is_one_line(cli, args) -> None:
    code, out, err = cli(*args)
    assert code == 2 and "--wear-rate-scale" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
