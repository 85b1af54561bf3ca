"""Film-thickness ratio (paper Eq. 3) against physics-reference 2.4.

The paper's own lambda (1.48 / 5) is a known discrepancy: not reproducible from its inputs
(physics-reference section 0 item 4). These tests pin the reference values, not the paper's.
"""

from __future__ import annotations

import numpy as np
import pytest

from twin.geometry import mesh_geometry
from twin.lubrication import lubrication_along_path, minimum_film_thickness, regime
from twin.presets import preset


def lam(name: str, convention: str, formula: str = "dh1966"):
    box = preset(name)
    pair = box.stage(0).with_convention(convention)
    return lubrication_along_path(mesh_geometry(pair), pair, box.stage_operating_point(0), box.lubricant, formula=formula)


@pytest.mark.parametrize("name, ref", [("paper-gb2-stage1", 0.341), ("paper-gb2-stage2", 0.938)])
def test_lambda_pitch_reference_paper_convention(name: str, ref: float) -> None:
    assert lam(name, "paper").lambda_pitch == pytest.approx(ref, rel=0.02)


@pytest.mark.parametrize("name, ref", [("paper-gb2-stage1", 0.341), ("paper-gb2-stage2", 0.938)])
def test_lambda_pitch_reference_iso(name: str, ref: float) -> None:
    assert lam(name, "iso").lambda_pitch == pytest.approx(ref, rel=0.05)


def test_stage_ratio_and_regimes() -> None:
    low, high = lam("paper-gb2-stage1", "paper"), lam("paper-gb2-stage2", "paper")
    assert high.lambda_pitch / low.lambda_pitch == pytest.approx(2.75, rel=0.03)
    assert low.regime == "boundary" and high.regime == "boundary"


def test_dh1977_agrees_with_dh1966() -> None:
    a, b = lam("paper-gb2-stage1", "paper"), lam("paper-gb2-stage1", "paper", "dh1977")
    assert b.lambda_pitch == pytest.approx(a.lambda_pitch, rel=2e-3)


def test_lambda_along_path_shape() -> None:
    """Reference 2.4: ~0.5 at the wheel root, ~0.34 at the pitch point, falling to 0 at a clipped N2."""
    r = lam("paper-gb2-stage1", "paper")
    assert r.lambda_[0] == pytest.approx(0.52, abs=0.03)
    assert r.lambda_min < 0.1  # the clipped end, where the pinion's radius of curvature goes to 0
    assert np.all(np.diff(r.lambda_[len(r.lambda_) // 2:]) < 0)
    iso = lam("paper-gb2-stage1", "iso")
    assert iso.lambda_min > 0.1  # the ISO geometry keeps rho > 0 on the whole path


def test_regime_thresholds() -> None:
    assert [regime(x) for x in (0.5, 0.999, 1.0, 2.0, 3.0, 3.01, 10)] == [
        "boundary", "boundary", "mixed", "mixed", "mixed", "full", "full"]


def test_film_thickness_scaling() -> None:
    """h ~ u^0.7 R^0.43 w^-0.13 (paper Eq. 3)."""
    base = minimum_film_thickness(1.0, 0.01, 1e5, 0.1, 2e-8, 2.17e11)
    assert minimum_film_thickness(2.0, 0.01, 1e5, 0.1, 2e-8, 2.17e11) / base == pytest.approx(2**0.7)
    assert minimum_film_thickness(1.0, 0.02, 1e5, 0.1, 2e-8, 2.17e11) / base == pytest.approx(2**0.43)
    assert minimum_film_thickness(1.0, 0.01, 2e5, 0.1, 2e-8, 2.17e11) / base == pytest.approx(2**-0.13)
