"""Invariants of the geometry (hypothesis): contact-line mean, symmetry under swapping roles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from twin.errors import GeometryError
from twin.geometry import contact_line_shape, mesh_geometry, total_contact_line_length
from twin.spec import Gear, GearPair


@st.composite
def pairs(draw):
    z1 = draw(st.integers(12, 90))
    z2 = draw(st.integers(12, 90))
    helix = draw(st.floats(0.0, 35.0))
    module = draw(st.sampled_from([1.0, 1.25, 2.0, 3.0, 5.0])) * 1e-3
    width = draw(st.floats(5.0, 80.0)) * 1e-3
    convention = draw(st.sampled_from(["iso", "paper"]))
    stretch = draw(st.floats(0.0, 0.02))
    a0 = module * (z1 + z2) / (2 * math.cos(math.radians(helix)))
    pair = GearPair(Gear(z1), Gear(z2), module, math.radians(helix), width, centre_distance_m=a0 * (1 + stretch),
                    convention=convention)
    try:
        mesh_geometry(pair)
    except GeometryError:
        assume(False)
    return pair


@settings(max_examples=60, deadline=None)
@given(pairs())
def test_contact_line_mean(pair: GearPair) -> None:
    g = mesh_geometry(pair)
    phase = np.linspace(0.0, 1.0, 4000, endpoint=False)
    mean = total_contact_line_length(g, phase).mean()
    expected = g.transverse_contact_ratio_feasible * g.face_width_m / math.cos(g.base_helix_angle_rad)
    assert mean == pytest.approx(expected, rel=2e-3)


@settings(max_examples=60, deadline=None)
@given(pairs())
def test_swap_symmetry(pair: GearPair) -> None:
    a, b = mesh_geometry(pair), mesh_geometry(pair.swapped())
    assert b.transverse_contact_ratio == pytest.approx(a.transverse_contact_ratio, rel=1e-12)
    assert b.transverse_contact_ratio_feasible == pytest.approx(a.transverse_contact_ratio_feasible, rel=1e-12)
    assert b.overlap_ratio == pytest.approx(a.overlap_ratio, rel=1e-12)
    assert b.base_pitch_transverse_m == pytest.approx(a.base_pitch_transverse_m, rel=1e-12)
    assert b.line_of_action_m == pytest.approx(a.line_of_action_m, rel=1e-12)
    assert b.profile_shift == pytest.approx(a.profile_shift[::-1], abs=1e-12)
    assert b.tip_radius_m == pytest.approx(a.tip_radius_m[::-1], rel=1e-12)
    assert b.interference == a.interference
    # the pitch point divides N1N2 in the ratio of the base radii, seen from the other end
    assert b.pitch_point_m == pytest.approx(a.line_of_action_m - a.pitch_point_m, rel=1e-9)


@given(st.floats(0.1, 3.0), st.floats(0.1, 3.0))
def test_shape_function_integral(eps_a: float, eps_b: float) -> None:
    """gamma rises over lo, holds over hi - lo, falls over lo: its integral is hi."""
    tau = np.linspace(-0.5, eps_a + eps_b + 0.5, 200001)
    gamma = contact_line_shape(tau, eps_a, eps_b)
    assert np.trapezoid(gamma, tau) == pytest.approx(max(eps_a, eps_b), rel=1e-3)
    assert gamma.max() == pytest.approx(1.0)
    assert gamma.min() == 0.0


def test_spur_pair_contact_line_is_face_width() -> None:
    g = mesh_geometry(GearPair(Gear(20), Gear(40), 2e-3, 0.0, 20e-3))
    assert g.overlap_ratio == 0.0
    length = total_contact_line_length(g, np.linspace(0, 1, 1000, endpoint=False))
    assert set(np.round(length / 20e-3, 9)) == {1.0, 2.0}
