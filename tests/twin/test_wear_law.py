"""The wear law over a load history against simulate_wear carrying the worn profile, and the update
recovering a machine's wear-rate scale from an inspection."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from twin.geometry import mesh_geometry
from twin.presets import preset
from twin.wear import LoadHistory, WearSettings, simulate_wear
from twin.prognosis import Observations, group_records, update
from twin.wear_law import TableGrid, depth_history_um, tabulate_wear_rate

#: The coarse grid the service tabulates with (service/asset_prognosis.py), both sides alike.
SETTINGS = WearSettings(profile_cells=20, width_cells=12, max_update_hours=400.0)
HOURS = tuple(float(h) for h in np.geomspace(2.0, 1200.0, 24))


@pytest.fixture(scope="module")
def paper():
    box = preset("paper-gb2-stage1")
    pair = box.stage(box.monitored_stage)
    op = box.stage_operating_point(box.monitored_stage)
    geom = mesh_geometry(pair)
    grid = TableGrid(speed_factors=(1.0,), torque_factors=(0.75, 1.0, 1.25), depth_max_um=16.0, hours=HOURS)
    return geom, pair, op, box.lubricant, tabulate_wear_rate(geom, pair, op, box.lubricant, grid, SETTINGS)


def test_alternating_torque_matches_simulate_wear(paper) -> None:
    geom, pair, op, lub, table = paper
    starts = np.arange(0.0, 720.0, 24.0)
    factors = np.where(np.arange(starts.size) % 2 == 0, 1.25, 0.75)
    points = tuple(replace(op, torque_nm=op.torque_nm * f) for f in factors)
    truth = simulate_wear(geom, pair, op, lub, [720.0], SETTINGS,
                          load_history=LoadHistory(tuple(starts), points)).max_depth_m[-1] * 1e6
    record_hours = np.append(starts[1:], 720.0)  # a record at each change; its point runs until the next
    torque = np.append(op.torque_nm * factors[1:], op.torque_nm)
    ours = depth_history_um(table, np.concatenate([[0.0], record_hours]), np.full(starts.size + 1, op.speed_rpm),
                            np.concatenate([[op.torque_nm * factors[0]], torque]))[0, -1]
    assert truth > 5.0
    print(f"alternating +-25 % torque, 720 h: integrated {ours:.3f} um, simulate_wear {truth:.3f} um")
    assert abs(ours - truth) / truth < 0.05, (ours, truth)


def test_higher_torque_wears_as_simulate_wear_says(paper) -> None:
    geom, pair, op, lub, table = paper
    hours = np.arange(24.0, 721.0, 24.0)
    nominal = depth_history_um(table, hours, np.full(hours.size, op.speed_rpm), np.full(hours.size, op.torque_nm))[0, -1]
    heavy = depth_history_um(table, hours, np.full(hours.size, op.speed_rpm), np.full(hours.size, 1.25 * op.torque_nm))[0, -1]
    sim_nominal = simulate_wear(geom, pair, op, lub, [720.0], SETTINGS).max_depth_m[-1] * 1e6
    sim_heavy = simulate_wear(geom, pair, replace(op, torque_nm=1.25 * op.torque_nm), lub, [720.0], SETTINGS).max_depth_m[-1] * 1e6
    assert heavy > nominal * 1.05
    assert abs(heavy / nominal - sim_heavy / sim_nominal) < 0.05 * (sim_heavy / sim_nominal)
    assert abs(nominal - sim_nominal) / sim_nominal < 0.05


def test_scale_rescales_time(paper) -> None:
    _, _, op, _, table = paper
    hours = np.array([100.0, 200.0, 400.0, 800.0])
    depth = depth_history_um(table, hours, np.full(4, op.speed_rpm), np.full(4, op.torque_nm), [1.0, 2.0])
    assert np.allclose(depth[1, :3], depth[0, 1:], rtol=1e-6)


def test_an_exact_inspection_recovers_the_scale_and_the_limit(paper) -> None:
    """The check behind docs/model.md's finding that the update is not why an inspection seemed to
    hurt: a machine wearing 1.6 times the twin's rate at constant load, no vibration records, one
    near-exact inspection of the driven member (the deeper one) at 300 h."""
    geom, pair, op, lub, table = paper
    scale, limit_um = 1.6, 12.0
    hours = np.arange(10.0, 4000.0, 10.0)
    truth = simulate_wear(geom, pair, op, lub, hours, replace(SETTINGS, wear_coefficient_m2_n=SETTINGS.wear_coefficient_m2_n * scale),
                          stop_depth_m=limit_um * 1e-6)
    depth = truth.max_depth_m * 1e6
    limit_h = np.interp(limit_um, depth, truth.hours)
    none = np.zeros(0)
    obs = Observations(group_records(table, none, none, none, np.arange(4.0), np.zeros((0, 4))), np.array([300.0]),
                       np.array([np.interp(300.0, truth.hours, depth)]), np.array([0.05]), np.array([1]))
    p = update(table, obs, 300.0, limit_um, table.load_factor([op.speed_rpm], [op.torque_nm])[0])
    assert p.wear_rate_scale.median == pytest.approx(scale, rel=0.02)
    assert p.hours_to_limit.median == pytest.approx(limit_h - 300.0, rel=0.02)
