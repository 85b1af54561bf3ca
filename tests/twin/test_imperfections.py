"""Gears with imperfections (twin/imperfections.py): the repeat span, the tooth layout of
the mesh cycles, the superposition, and the synthesis over several mesh periods."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import SpecError
from twin.geometry import mesh_geometry
from twin.imperfections import GearImperfections, ToothDamage, place_cycles, cycle_sequences, response_periods
from twin.presets import preset
from twin.synthesis import SynthesisSpec, synthesize


def test_repeat_span_is_the_revolution_or_the_hunting_period() -> None:
    assert response_periods(GearImperfections(), 59, 13) == 1
    assert response_periods(GearImperfections(damage=(ToothDamage("driven", 4, 10.0),)), 59, 13) == 13
    assert response_periods(GearImperfections(damage=(ToothDamage("driver", 4, 10.0),)), 59, 13) == 59
    assert response_periods(GearImperfections(pitch_error_um=1.0), 59, 13) == 767
    assert response_periods(GearImperfections(runout_um=1.0), 40, 20) == 40
    assert GearImperfections().ideal and not GearImperfections(wear_scatter_pct=1.0).ideal


def test_cycles_mesh_each_tooth_with_every_tooth_of_the_other_gear() -> None:
    pair = preset("paper-gb2-stage1").stages[0]
    geom = mesh_geometry(pair)
    imp = GearImperfections(pitch_error_um=2.0, runout_um=5.0, wear_scatter_pct=5.0,
                            damage=(ToothDamage("driven", 4, 10.0),), seed=3)
    seq = cycle_sequences(imp, 59, 13, geom)
    assert seq.driver_tooth.size == 767 and np.all(seq.driven_tooth == np.arange(767) % 13)
    pairs = set(zip(seq.driver_tooth[seq.driven_tooth == 4].tolist(), [4] * 59))
    assert len(pairs) == 59  # coprime: tooth 4 of the pinion meets all 59 wheel teeth once
    assert np.all((seq.damage_index == 0) == (seq.driven_tooth == 4))
    assert abs(seq.te_n_m.mean()) < 1e-15 and 1e-7 < seq.te_n_m.std() < 1e-5
    again = cycle_sequences(imp, 59, 13, geom)  # the machine's gears: the same draw every time
    assert np.array_equal(again.te_n_m, seq.te_n_m) and np.array_equal(again.wear_eps, seq.wear_eps)
    with pytest.raises(SpecError, match="beyond"):
        cycle_sequences(GearImperfections(damage=(ToothDamage("driven", 13, 10.0),)), 59, 13, geom)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(member="pinion", tooth=1, stiffness_loss_pct=5.0), "member"),
    (dict(member="driven", tooth=-1, stiffness_loss_pct=5.0), "tooth"),
    (dict(member="driven", tooth=1, stiffness_loss_pct=100.0), "stiffness_loss_pct"),
])
def test_bad_damage_is_refused(kwargs, needle) -> None:
    with pytest.raises(SpecError, match=needle):
        ToothDamage(**kwargs)


def test_placement_is_the_sum_of_shifted_kernels() -> None:
    rng = np.random.default_rng(1)
    steps, periods = 8, 5
    kernel = rng.standard_normal(7 * steps)  # longer than the span: wraps
    w = rng.standard_normal(periods)
    direct = np.zeros(periods * steps)
    for m in range(periods):
        for i, v in enumerate(kernel):
            direct[(m * steps + i) % direct.size] += w[m] * v
    assert np.allclose(place_cycles(kernel, w, steps), direct)


def test_synthesis_over_several_identical_periods_is_the_one_period_record() -> None:
    t = np.arange(64) / 64
    period = np.sin(2 * np.pi * t) + 0.3 * np.cos(4 * np.pi * t)
    spec = SynthesisSpec(duration_s=2.0, fs_hz=12800.0, snr_db=30.0, seed=2, path_seed=4, other_mesh_orders=(47.0,))
    one = synthesize(period, 3.4, 59, spec)
    many = synthesize(np.tile(period, 13), 3.4, 59, spec, periods=13)
    assert np.allclose(one.vibration, many.vibration, atol=1e-4 * float(np.abs(one.vibration).max()))
    with pytest.raises(SpecError, match="periods"):
        synthesize(period, 3.4, 59, spec, periods=0)
