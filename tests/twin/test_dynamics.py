"""8-DOF dynamics (paper Eq. 28-31; physics-reference section 5): solver agreement, closed-form
limits, energy, friction, natural frequencies."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from twin.dynamics import (
    COORDINATES,
    DynamicsSpec,
    MeshExcitation,
    Sensor,
    default_dynamics_spec,
    natural_frequencies_hz,
)
from twin.errors import SpecError
from twin.geometry import mesh_geometry
from twin.marching import time_march, transient
from twin.presets import preset
from twin.shooting import solve_response, steady_response
from twin.spec import Gear, GearPair, OperatingPoint
from twin.stiffness import FlankWear, StiffnessSettings, equivalent_mass, mesh_stiffness
from twin.wear import simulate_wear

STEPS = 256  # RK4 steps per mesh period in these tests; the benchmark runs the default 1024


@pytest.fixture(scope="module")
def stage1():
    box = preset("paper-gb2-stage1")
    pair = box.stage(0)
    geom = mesh_geometry(pair)
    op = box.stage_operating_point(0)
    wear = simulate_wear(geom, pair, op, box.lubricant, [720])
    settings = StiffnessSettings(points_per_mesh=2 * STEPS)
    healthy = MeshExcitation.from_stiffness(mesh_stiffness(geom, pair, op, settings), geom)
    worn = MeshExcitation.from_stiffness(
        mesh_stiffness(geom, pair, op, settings, wear=FlankWear(wear.profile_s_m, wear.width_z_m, wear.depth_m[0])), geom)
    return pair, geom, op, default_dynamics_spec(geom, pair), healthy, worn


@pytest.mark.parametrize("state", ["healthy", "worn"])
def test_periodic_solver_matches_time_marching(stage1, state) -> None:
    pair, geom, op, spec, healthy, worn = stage1
    exc = healthy if state == "healthy" else worn
    periodic = steady_response(exc, spec, geom, pair, op)
    marched = time_march(exc, spec, geom, pair, op, tolerance=1e-5)
    assert periodic.solver.startswith("periodic")
    assert marched.periods > 3
    assert periodic.harmonics() == pytest.approx(marched.harmonics(), rel=0.01)
    rms = np.sqrt(np.mean((periodic.sensor_m_s2 - marched.sensor_m_s2) ** 2) / np.mean(periodic.sensor_m_s2**2))
    assert rms < 0.02
    assert not periodic.contact_loss


def test_mean_mesh_force_carries_the_load(stage1) -> None:
    pair, geom, op, spec, healthy, _ = stage1
    r = steady_response(healthy, replace(spec, friction_coefficient=0.0), geom, pair, op)
    f_bt = op.torque_nm / geom.base_radius_m[0]
    assert r.mesh_force_n[0].mean() == pytest.approx(f_bt, rel=1e-6)  # F_y balances the torque
    assert r.mesh_force_n[1].mean() == pytest.approx(f_bt * math.tan(geom.base_helix_angle_rad), rel=1e-6)


def test_zero_friction_gives_zero_x_forces(stage1) -> None:
    pair, geom, op, spec, healthy, _ = stage1
    r = steady_response(healthy, replace(spec, friction_coefficient=0.0), geom, pair, op)
    assert np.all(r.mesh_force_n[2] == 0.0)
    for name in ("driver_x", "driven_x"):
        assert np.all(np.abs(r.displacement_m[COORDINATES.index(name)]) < 1e-18)
    with_friction = steady_response(healthy, spec, geom, pair, op)
    assert np.max(np.abs(with_friction.mesh_force_n[2])) > 10.0


def _sdof_case(gap_amplitude: float, k: float = 4e8, xi: float = 0.05):
    """One constant-stiffness spur contact, gear centres pinned (heavy on very stiff bearings:
    deflection F/k_b ~ 1e-13 m, modes at ~1e5 rad/s, well damped), no friction:
    m_e d'' + c d' + k d = F + k e(t) with e(t) = e0 (1 + sin 2 pi f t) / 2."""
    pair = GearPair(Gear(30), Gear(45), 2e-3, 0.0, 20e-3)
    geom = mesh_geometry(pair)
    op = OperatingPoint.from_rpm(800, 100)
    n = 2 * STEPS
    phase = np.arange(n) / n
    one = np.ones((n, 1))
    gap = gap_amplitude * (1 + np.sin(2 * np.pi * phase))[:, None] / 2
    exc = MeshExcitation(phase, k * one, gap, 0 * one, 0.03 * one, 0.03 * one)
    stiff = dict(driver_bearing_radial_n_per_m=1e16, driver_bearing_axial_n_per_m=1e16,
                 driven_bearing_radial_n_per_m=1e16, driven_bearing_axial_n_per_m=1e16)
    spec = DynamicsSpec(1e6, 1e-2, 1e6, 2e-3, mesh_damping_ratio=xi, friction_coefficient=0.0, **stiff)
    return pair, geom, op, exc, spec


def test_single_dof_limit_matches_closed_form() -> None:
    k, xi, e0 = 4e8, 0.05, 2e-6
    pair, geom, op, exc, spec = _sdof_case(e0, k, xi)
    r = steady_response(exc, spec, geom, pair, op)
    me = equivalent_mass(spec.driver_inertia_kg_m2, spec.driven_inertia_kg_m2, *geom.base_radius_m)
    w = 2 * np.pi * r.mesh_frequency_hz
    c = 2 * xi * math.sqrt(k * me)
    force_bt = op.torque_nm / geom.base_radius_m[0]
    closed_amp = (k * e0 / 2) / abs(k - me * w**2 + 1j * c * w)
    d = r.dte_m
    assert d.mean() == pytest.approx(force_bt / k + e0 / 2, rel=1e-4)
    assert r.harmonics(d, 1)[0] == pytest.approx(closed_amp, rel=1e-3)


def test_energy_decays_without_excitation() -> None:
    """Constant stiffness, no gap variation: a disturbance of the equilibrium loses energy every period."""
    pair, geom, op, exc, spec = _sdof_case(0.0)
    spec = DynamicsSpec(2.0, 1e-2, 1.0, 2e-3, friction_coefficient=0.0)
    eq = steady_response(exc, spec, geom, pair, op)
    x_eq = np.concatenate([eq.displacement_m[:, 0], eq.velocity_m_s[:, 0]])
    kick = np.zeros(14)
    kick[7 + 3] = 0.05  # driven_y velocity
    kick[7 + 6] = 0.02  # dte velocity
    run = transient(exc, spec, geom, pair, op, periods=6, initial=x_eq + kick)
    me = equivalent_mass(spec.driver_inertia_kg_m2, spec.driven_inertia_kg_m2, *geom.base_radius_m)
    mass = np.array([2.0] * 3 + [1.0] * 3 + [me])
    kb = np.array([spec.driver_bearing_radial_n_per_m, spec.driver_bearing_axial_n_per_m, spec.driver_bearing_radial_n_per_m,
                   spec.driven_bearing_radial_n_per_m, spec.driven_bearing_axial_n_per_m, spec.driven_bearing_radial_n_per_m, 0])
    g = np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0])
    dq = run.states[:, :7] - x_eq[:7]
    dv = run.states[:, 7:]
    energy = 0.5 * (dv**2 * mass).sum(1) + 0.5 * (dq**2 * kb).sum(1) + 0.5 * 4e8 * (dq @ g) ** 2
    per_period = energy[::STEPS]
    assert np.all(np.diff(per_period) < 0)
    assert per_period[-1] < 0.5 * per_period[0]


def test_natural_frequencies_reference() -> None:
    """physics-reference 5.5: pinion with its shaft, bearings 5e8 N/m, k_n = k_m / cos^2 beta_b, k_m = 5.16e8."""
    geom = mesh_geometry(preset("paper-gb2-stage1").stage(0).with_convention("paper"))
    spec = DynamicsSpec(2.98, 5.93e-3, 0.93, 7.43e-5)
    f = natural_frequencies_hz(spec, geom, 5.16e8) / 1e3
    assert f[0] < 1e-6
    assert f[1:] == pytest.approx([1.90, 2.06, 2.06, 3.08, 3.69, 3.69, 7.66], rel=0.05)


def test_default_parameters_come_from_the_bodies(stage1) -> None:
    pair, geom, op, spec, *_ = stage1
    params = spec.parameters()
    assert params["driven_mass_kg"]["value"] == pytest.approx(0.93, rel=0.01)  # pinion with its shaft
    assert params["driven_mass_kg"]["unit"] == "kg"
    assert set(params) == set(DynamicsSpec.UNITS)


def test_spec_and_sensor_errors(stage1) -> None:
    pair, geom, op, spec, healthy, _ = stage1
    with pytest.raises(SpecError, match="bearing_damping_ratio"):
        replace(spec, bearing_damping_ratio=1.5)
    with pytest.raises(SpecError, match="driver_mass_kg"):
        replace(spec, driver_mass_kg=-1.0)
    with pytest.raises(SpecError, match="unknown"):
        spec.with_values({"stiffness": 1.0})
    with pytest.raises(SpecError, match="sensor"):
        Sensor((("gearbox_top", 1.0),))
    with pytest.raises(SpecError, match="speed"):
        steady_response(healthy, spec, geom, pair, replace(op, speed_rpm=0.0))
    with pytest.raises(SpecError, match="wear_coupling"):
        MeshExcitation.from_stiffness(mesh_stiffness(geom, pair, op), geom, "partial")


def test_contact_loss_is_detected_and_iterated() -> None:
    """A gap that opens beyond the approach over part of the period: that contact is lost and found
    again every period; the active set is iterated to a fixed point and agrees with time marching."""
    pair, geom, op, exc, spec = _sdof_case(0.0)
    n = exc.phase.size
    k = np.full((n, 2), 2e8)
    gap = np.zeros((n, 2))
    gap[:, 1] = 20e-6 * (1 + np.cos(2 * np.pi * exc.phase))  # opens to 40 um, the approach is ~9 um
    z = np.zeros((n, 2))
    exc2 = MeshExcitation(exc.phase, k, gap, z, z + 0.03, z + 0.03)
    r = steady_response(exc2, spec, geom, pair, op)
    assert r.contact_loss
    assert r.solver.startswith("periodic")
    marched = time_march(exc2, spec, geom, pair, op, tolerance=1e-6)
    assert r.harmonics(r.dte_m) == pytest.approx(marched.harmonics(marched.dte_m), rel=0.01)


def test_one_interface_and_spectrum(stage1) -> None:
    pair, geom, op, spec, healthy, _ = stage1
    periodic = solve_response(healthy, spec, geom, pair, op, method="periodic")
    marched = solve_response(healthy, spec, geom, pair, op, method="time-marching")
    assert periodic.harmonics() == pytest.approx(marched.harmonics(), rel=0.01)
    f, amp = periodic.spectrum()
    assert f[1] == pytest.approx(periodic.mesh_frequency_hz)
    assert amp[1:5] == pytest.approx(periodic.harmonics())
    with pytest.raises(SpecError, match="method"):
        solve_response(healthy, spec, geom, pair, op, method="euler")
