"""Exact load sharing among contacts with gaps (physics-reference 4.7)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from twin.errors import TwinError
from twin.loadshare import contact_forces, solve_approach


@settings(max_examples=200, deadline=None)
@given(
    arrays(np.float64, 12, elements=st.one_of(st.just(0.0), st.floats(1e3, 1e9))),
    arrays(np.float64, 12, elements=st.floats(0.0, 20e-6)),
    st.floats(1.0, 1e4),
)
def test_balance_and_complementarity(k, e, force) -> None:
    if not np.any(k > 0):
        with pytest.raises(TwinError):
            solve_approach(k, e, force)
        return
    delta = solve_approach(k, e, force)
    f = contact_forces(k, e, force)
    assert f.sum() == pytest.approx(force, rel=1e-9)
    assert np.all(f >= 0)
    loaded = f > 0
    assert np.all(e[loaded] <= delta + 1e-15)
    assert np.all((k == 0) | (e >= delta - 1e-12) | loaded)


def test_equal_gaps_share_by_stiffness() -> None:
    f = contact_forces([1e8, 3e8, 0.0], [0.0, 0.0, 0.0], 400.0)
    assert f == pytest.approx([100.0, 300.0, 0.0])


def test_large_gap_loses_contact() -> None:
    f = contact_forces([1e8, 1e8], [0.0, 10e-6], 100.0)  # approach 1 um < gap: the second is off
    assert f == pytest.approx([100.0, 0.0])


def test_vectorised_over_leading_axes() -> None:
    k = np.full((3, 4, 5), 1e8)
    e = np.zeros((3, 4, 5))
    delta = solve_approach(k, e, np.full((3, 4), 500.0))
    assert delta.shape == (3, 4)
    assert delta == pytest.approx(np.full((3, 4), 1e-6))
