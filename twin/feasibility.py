"""Can the twin model this gear pair over this operating range? Checks made before any curve is
built, each naming the parameter to change and the bound it breaks.

* Geometry (physics-reference section 1, :mod:`twin.geometry`): the transverse contact ratio of the
  feasible path (>= 1, else the mesh is interrupted: :func:`~twin.geometry.mesh_geometry` refuses
  it), the total contact ratio (reported), undercut (profile shift x >= x_min = ha* - z sin^2(alpha_t)
  / (2 cos beta), physics-reference 1.2: the twin's involute flanks reach the base circle only on
  an uncut tooth), involute interference (a tip passing the mate's interference point N1 or N2
  would cut into the mate's non-involute root, which the twin's involute contact does not
  model), and the tip thickness. The tip rule: the normal tooth thickness on the tip circle
  s_an >= 0.2 m_n for through-hardened teeth and about 0.4 m_n for case-hardened ones (Niemann &
  Winter, *Maschinenelemente* Band II, 2nd ed., Springer 1989, on the choice of profile shift;
  the same 0.2-0.4 m_n band is the usual design rule of gear handbooks). Below 0.2 m_n the pair is
  refused (a tip that thin chips and is not the flank the twin's stiffness assumes); below 0.4 m_n
  it is a warning.
  Under the ``paper`` convention (unshifted teeth at the standard centre distance, kept only to
  reproduce the paper's Table 2) undercut and interference are warnings: that convention clips the
  path of contact at N1/N2 by definition.
* Lubrication (:mod:`twin.lubrication`): the pitch-point film-thickness ratio lambda at the
  reference operating point, where the curve's wear states are made. Above ``FULL_LAMBDA`` (3) the
  film carries the load (full EHL), the asperity load share of the wear law (physics-reference
  3.2-3.4) is nil and the wear model has no flank shape to scale the curve's depths from; the
  range's corners are reported.
* Dynamics (:mod:`twin.dynamics`, :mod:`twin.shooting`): the healthy mesh's steady response solved at the operating
  range's four corners (lowest and highest speed x lowest and highest torque) with the twin's own
  solver; a corner that does not solve (the active set and the marching do not settle) or gives a
  non-finite amplitude is refused. This module has no clock: the caller bounds the solves' time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from twin.curves import CurveSettings, WearState, excitations
from twin.dynamics import default_dynamics_spec
from twin.errors import GeometryError, TwinError
from twin.geometry import MeshGeometry, mesh_geometry, transverse_pressure_angle, undercut_free_min_shift
from twin.lubrication import FULL_LAMBDA, lubrication_along_path
from twin.shooting import solve_response
from twin.spec import GearPair, Lubricant, OperatingPoint

Level = Literal["ok", "warn", "refuse"]

#: Normal tip thickness below which a pair is refused, and below which it is a warning, in m_n
#: (Niemann & Winter: 0.2 m_n through-hardened, 0.4 m_n case-hardened; module docstring).
TIP_THICKNESS_MIN_MODULES = 0.2
TIP_THICKNESS_WARN_MODULES = 0.4
#: Margin on the undercut-free minimum shift (rounding of given shifts)
UNDERCUT_TOLERANCE = 1e-6
#: Mesh harmonics whose amplitudes a corner's solve must give as finite numbers
CORNER_HARMONICS = 4


@dataclass(frozen=True, slots=True)
class Check:
    """One check: ``name`` what was checked, ``parameter`` the input to change (gear-file names,
    e.g. ``stages[1].driver.profile_shift``), ``value`` the checked quantity, ``bound`` the bound
    it must meet, ``level`` ok / warn / refuse and ``message`` the sentence for the user."""

    name: str
    parameter: str
    value: float
    bound: str
    level: Level
    message: str


@dataclass(frozen=True, slots=True)
class CornerSolve:
    """The healthy steady response at one corner of the operating range: its solver, whether a
    slice lost contact, and the sensor's mesh-harmonic amplitudes 1..4 (m/s^2)."""

    speed_rpm: float
    torque_nm: float
    solver: str
    contact_loss: bool
    amplitudes_m_s2: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class Feasibility:
    """Every check of one pair over one operating range (and the corner solves, when made)."""

    checks: tuple[Check, ...]
    corners: tuple[CornerSolve, ...] = ()

    @property
    def refusals(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if c.level == "refuse")

    @property
    def warnings(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if c.level == "warn")

    @property
    def ok(self) -> bool:
        return not self.refusals


def _level(ok: bool, strict: bool) -> Level:
    return "ok" if ok else "refuse" if strict else "warn"


def geometry_checks(pair: GearPair, where: str = "stage") -> tuple[tuple[Check, ...], MeshGeometry | None]:
    """The geometry checks of ``pair`` (``where``: its place in the gear file, e.g. ``stages[1]``)
    and its geometry (None when :func:`~twin.geometry.mesh_geometry` refuses the pair: then that
    refusal is the one check)."""
    try:
        geom = mesh_geometry(pair)
    except GeometryError as exc:
        parameter = f"{where}.{exc.quantity}" if exc.quantity else where
        value = math.nan if exc.value is None else float(exc.value)
        return (Check(exc.quantity or "geometry", parameter, value, exc.bound, "refuse", f"{where}: {exc}"),), None
    strict = pair.convention == "iso"
    checks = [
        Check("transverse_contact_ratio", f"{where}", geom.transverse_contact_ratio_feasible, ">= 1", "ok",
              f"{where}: transverse contact ratio {geom.transverse_contact_ratio_feasible:.3f} (feasible path)"),
        Check("total_contact_ratio", f"{where}", geom.total_contact_ratio, ">= 1", "ok",
              f"{where}: total contact ratio {geom.total_contact_ratio:.3f} (overlap {geom.overlap_ratio:.3f})"),
    ]
    at = transverse_pressure_angle(pair.normal_pressure_angle_rad, pair.helix_angle_rad)
    beta = pair.helix_angle_rad
    for i, member in enumerate(("driver", "driven")):
        z, x = geom.teeth[i], geom.profile_shift[i]
        x_min = undercut_free_min_shift(z, beta, at, pair.addendum_coefficient)
        z_min = 2 * pair.addendum_coefficient * math.cos(beta) / math.sin(at) ** 2
        ok = x >= x_min - UNDERCUT_TOLERANCE
        checks.append(Check(
            "undercut", f"{where}.{member}.profile_shift", x, f">= {x_min:.3f}", _level(ok, strict),
            f"{where}: the {member} ({z} teeth) is {'not ' if ok else ''}undercut: profile shift {x:.3f}, the "
            f"undercut-free minimum is {x_min:.3f} (x >= ha* - z sin^2(alpha_t) / (2 cos beta); unshifted it needs "
            f"z >= {z_min:.1f} teeth)" + ("" if ok else f": give {where}.{member}.profile_shift >= {x_min:.3f} or "
                                         f"more teeth")))
    n1n2 = geom.line_of_action_m
    for member, mate, point, ok, reach in (
            ("driver", "driven", "N2", geom.end_of_contact_m <= n1n2 * (1 + 1e-9), geom.end_of_contact_m),
            ("driven", "driver", "N1", geom.start_of_contact_m >= -n1n2 * 1e-9, n1n2 - geom.start_of_contact_m)):
        checks.append(Check(
            "interference", f"{where}.{member}.profile_shift", reach * 1e3, f"<= {n1n2 * 1e3:.3f} mm (N1N2)",
            _level(ok, strict),
            f"{where}: the {member}'s tip {'stays inside' if ok else 'passes'} the {mate}'s interference point "
            f"{point} (its reach along the line of action {reach * 1e3:.3f} mm, N1N2 = {n1n2 * 1e3:.3f} mm)"
            + ("" if ok else f": involute interference at the {mate}'s root; shorten the {member}'s addendum (a "
                             f"smaller {where}.{member}.profile_shift) or give the {mate} more teeth or a positive "
                             "profile shift")))
    mn = pair.normal_module_m
    for i, member in enumerate(("driver", "driven")):
        ra, r = geom.tip_radius_m[i], geom.reference_radius_m[i]
        beta_tip = math.atan(math.tan(beta) * ra / r)
        s_an = geom.tip_thickness_m[i] * math.cos(beta_tip)
        modules = s_an / mn
        level: Level = ("refuse" if modules < TIP_THICKNESS_MIN_MODULES
                        else "warn" if modules < TIP_THICKNESS_WARN_MODULES else "ok")
        checks.append(Check(
            "tip_thickness", f"{where}.{member}.profile_shift", s_an * 1e3,
            f">= {TIP_THICKNESS_MIN_MODULES * mn * 1e3:.3f} mm ({TIP_THICKNESS_MIN_MODULES:g} m_n)", level,
            f"{where}: the {member}'s normal tip thickness is {s_an * 1e3:.3f} mm = {modules:.2f} m_n"
            + {"ok": "",
               "warn": f", below the {TIP_THICKNESS_WARN_MODULES:g} m_n usual for case-hardened teeth",
               "refuse": f", below {TIP_THICKNESS_MIN_MODULES:g} m_n = {TIP_THICKNESS_MIN_MODULES * mn * 1e3:.3f} mm "
                         f"(the tooth is nearly pointed): reduce {where}.{member}.profile_shift or the addendum"}[level]))
    return tuple(checks), geom


def range_corners(reference_op: OperatingPoint, speeds_rpm: tuple[float, float],
                  torques_nm: tuple[float, float]) -> tuple[OperatingPoint, ...]:
    """The operating range's corners (lowest and highest speed x lowest and highest torque) at the
    reference oil temperature; a range of zero width gives fewer distinct corners."""
    out: list[OperatingPoint] = []
    for n in sorted(set(speeds_rpm)):
        for t in sorted(set(torques_nm)):
            out.append(replace(reference_op, speed_rpm=n, torque_nm=t))
    return tuple(out)


def lubrication_check(geom: MeshGeometry, pair: GearPair, lubricant: Lubricant, reference_op: OperatingPoint,
                      corners: tuple[OperatingPoint, ...] = (), where: str = "stage") -> Check:
    """The film-thickness ratio at the pitch point at the reference operating point (where the
    wear states are made) against ``FULL_LAMBDA``; the corners' lambdas are quoted."""
    lam = lubrication_along_path(geom, pair, reference_op, lubricant, points=5).lambda_pitch
    loaded = [op for op in corners if op.torque_nm > 0 and op.speed_rad_s > 0]
    span = [lubrication_along_path(geom, pair, op, lubricant, points=5).lambda_pitch for op in loaded]
    at_corners = f" (from {min(span):.2f} to {max(span):.2f} at the operating range's corners)" if span else ""
    ok = lam <= FULL_LAMBDA
    return Check(
        "film_thickness_ratio", "operating_point", lam, f"<= {FULL_LAMBDA:g}", "ok" if ok else "refuse",
        f"{where}: film-thickness ratio lambda = {lam:.2f} at the pitch point at the nominal operating point"
        + at_corners + ("" if ok else
                        f": above {FULL_LAMBDA:g} the oil film carries the load (full EHL) and the wear model has no "
                        "asperity contact to wear the flank, so the twin has no wear states; a lower viscosity "
                        "(lubricant.viscosity_pa_s), a rougher flank (composite_roughness_um) or a lower "
                        "operating_point.speed_rpm brings lambda into the mixed regime"))


def corner_dynamics(pair: GearPair, reference_op: OperatingPoint, corners: tuple[OperatingPoint, ...],
                    where: str = "stage") -> tuple[tuple[Check, ...], tuple[CornerSolve, ...]]:
    """The healthy mesh's steady response (:func:`~twin.shooting.solve_response`) at each corner:
    a check per corner (refused when the solve fails or an amplitude is not finite) and the solves."""
    geom = mesh_geometry(pair)
    exc = excitations(geom, pair, reference_op, [WearState(0.0, None)], CurveSettings(harmonics=CORNER_HARMONICS))[0]
    spec = default_dynamics_spec(geom, pair)
    checks: list[Check] = []
    solves: list[CornerSolve] = []
    for op in corners:
        at = f"speed_rpm={op.speed_rpm:.6g}, torque_nm={op.torque_nm:.6g}"
        try:
            resp = solve_response(exc, spec, geom, pair, op)
        except TwinError as exc_:
            checks.append(Check("dynamics", "operating_range", op.torque_nm, "a steady response", "refuse",
                                f"{where}: the twin's dynamics at the operating range's corner {at} does not solve "
                                f"({exc_}): narrow operating_range (a light load loses tooth contact)"))
            continue
        amps = resp.harmonics(count=CORNER_HARMONICS)
        finite = bool(np.all(np.isfinite(amps)))
        solves.append(CornerSolve(op.speed_rpm, op.torque_nm, resp.solver, resp.contact_loss,
                                  tuple(float(a) for a in amps)))
        checks.append(Check("dynamics", "operating_range", op.torque_nm, "a steady response",
                            "ok" if finite else "refuse",
                            f"{where}: dynamics at {at}: {resp.solver}"
                            + (", contact lost" if resp.contact_loss else "")
                            + ("" if finite else ": non-finite amplitudes; narrow operating_range")))
    return tuple(checks), tuple(solves)


def check_pair(pair: GearPair, lubricant: Lubricant, reference_op: OperatingPoint, speeds_rpm: tuple[float, float],
               torques_nm: tuple[float, float], *, where: str = "stage", dynamics: bool = True) -> Feasibility:
    """Every check of ``pair`` over the operating range (``speeds_rpm``, ``torques_nm`` of its
    driver): geometry, lubrication, and (``dynamics``, only when the others pass) the corner solves."""
    checks, geom = geometry_checks(pair, where)
    if geom is None:
        return Feasibility(checks)
    corners = range_corners(reference_op, speeds_rpm, torques_nm)
    checks += (lubrication_check(geom, pair, lubricant, reference_op, corners, where),)
    if not dynamics or any(c.level == "refuse" for c in checks):
        return Feasibility(checks)
    more, solves = corner_dynamics(pair, reference_op, corners, where)
    return Feasibility(checks + more, solves)


#: CPU seconds of the parts of a curve build (benchmarks/bench_solver.py, x86_64, a core to itself; the
#: estimate's check against the built curves is in its RESULTS.md section): one load-sharing solve of
#: the wear grid per contact element of its layout; one worn mesh stiffness; one periodic solve where
#: every slice stays in contact (the linear orbit, shared among the torques of a wear state); one where
#: the worn gap opens contacts (Newton shooting, bounded time marching when it is not period-1, both
#: compiled: twin/rk4_kernels.py). The wear and stiffness prices keep 1.4-1.8x over what the paper's
#: pair and the rig cost on the path-only wear layout and the shared worn-stiffness model (0.44 s of
#: wear and 0.1 s a state). A contact-losing spur solve cost 0.03-0.09 s over the 24 generated
#: gearboxes and the rig (the most, 0.09 s, where most worn states are irregular and march their 24
#: periods): priced at 0.12 s, above that worst case; a curve of 17 states then costs about 40 s even
#: if every solve opens contacts, so the bound refuses only a longer or a costlier design (or a
#: lower GEARWATCH_CURVE_BUILD_BOUND_S). CPU seconds of a shared, loaded core run up to 1.7x these.
WEAR_UPDATE_S_PER_ELEMENT = 2.5e-8
WORN_STIFFNESS_S = 0.15
LINEAR_SOLVE_S = 0.01
CONTACT_LOSS_SOLVE_S = 0.12
#: the time marching of a wear state where some solve loses contact (its points march together,
#: at most 24 mesh periods)
MARCH_STATE_S = 0.3
#: A helical mesh's contact lines cross the worn band obliquely: a slice that opens is a small
#: share of the line in contact, the active set changes little and Newton converges in a few
#: iterations; its contact-losing solves cost this share of a spur mesh's (the built helical cases
#: of bench_solver.py).
HELICAL_CONTACT_LOSS_FACTOR = 0.3
#: A worn state opens contacts (its solve is non-linear) where its deepest wear exceeds this many
#: static approaches of the healthy mesh at the torque (the rig's Newton-against-marching table:
#: contact lost from 2-3 um at 0.65-1.3 um of approach).
CONTACT_LOSS_DEPTH_PER_APPROACH = 2.0
#: The wear runs' longest horizon and the increment cap per update (twin.curves.wear_states, twin.wear)
LONGEST_HORIZON_H = 720.0 * 256


@dataclass(frozen=True, slots=True)
class BuildEstimate:
    """The predicted CPU cost of a curve build and what it is made of: ``states`` wear states (of the
    asked depths, those the wear model reaches, ``reach_um``), ``solves`` periodic solves of which
    ``contact_loss_solves`` open contacts, ``wear_updates`` load-sharing solves of the wear model,
    and ``first_linear_torque_nm``: the lightest torque of the curve at which no state opens
    contacts (None: none)."""

    cpu_s: float
    wear_cpu_s: float
    stiffness_cpu_s: float
    dynamics_cpu_s: float
    states: int
    reach_um: float
    solves: int
    contact_loss_solves: int
    wear_updates: int
    first_linear_torque_nm: float | None


def static_approach_m(geom: MeshGeometry, pair: GearPair, op: OperatingPoint) -> float:
    """The healthy mesh's mean static approach along the transverse line of action, F_bt / k_mean
    (the coarse mesh stiffness; physics-reference 4.4)."""
    from twin.stiffness import StiffnessSettings, mesh_stiffness

    k = mesh_stiffness(geom, pair, op, StiffnessSettings(slices=24, points_per_mesh=128))
    return op.torque_nm / geom.base_radius_m[0] / k.mean_n_per_m


def estimate_build(geom: MeshGeometry, pair: GearPair, lubricant: Lubricant, reference_op: OperatingPoint,
                   torques_nm: tuple[float, ...], nominal_torque_nm: float, depths_um: tuple[float, ...],
                   alternatives: int) -> BuildEstimate:
    """The predicted CPU seconds of the analysis curve (wear states at ``depths_um`` made at
    ``reference_op``; a curve at each of ``torques_nm`` and ``alternatives`` more at the nominal):
    a coarse wear run to the longest horizon gives the reach and the hours the depths need, the
    healthy static approach at each torque which states open contacts (the depth against
    :data:`CONTACT_LOSS_DEPTH_PER_APPROACH` approaches; a state losing contact at any torque
    marches once for all its points); the parts are counted and priced at the constants above. A
    fraction of a second."""
    from twin.curves import horizon_settings
    from twin.wear import WearSettings, simulate_wear

    target_m = max(depths_um) * 1e-6
    coarse = WearSettings(profile_cells=10, width_cells=6)
    hours = np.geomspace(36.0, LONGEST_HORIZON_H, 40)
    run = simulate_wear(geom, pair, reference_op, lubricant, hours, horizon_settings(coarse, LONGEST_HORIZON_H),
                        stop_depth_m=target_m)
    reach_m = float(run.max_depth_m[-1])
    reached = [d for d in depths_um if d * 1e-6 <= reach_m * (1 + 1e-9)]
    needed_h = float(np.interp(min(target_m, reach_m), run.max_depth_m, run.hours))
    base = WearSettings()
    # the 720 h run, and beyond it (about) two longer horizons of 80 updates or one per increment
    updates = 20 + (0 if needed_h <= 720.0 else 2 * 80) + int(min(target_m, reach_m) / base.max_increment_m)
    tb = math.tan(geom.base_helix_angle_rad)
    offsets = 2 * math.ceil((geom.path_length_m + geom.face_width_m * tb) / geom.base_pitch_transverse_m) + 1
    elements = base.profile_cells * base.width_cells * offsets * base.width_cells
    wear_s = updates * elements * WEAR_UPDATE_S_PER_ELEMENT
    worn = [d for d in reached if d > 0]
    stiffness_s = len(worn) * WORN_STIFFNESS_S
    approach = {t: static_approach_m(geom, pair, replace(reference_op, torque_nm=t)) for t in set(torques_nm)}
    approach.setdefault(nominal_torque_nm, static_approach_m(geom, pair, replace(reference_op, torque_nm=nominal_torque_nm)))

    def opens(t: float) -> int:
        return sum(d * 1e-6 > CONTACT_LOSS_DEPTH_PER_APPROACH * approach[t] for d in worn)

    lossy = sum(opens(t) for t in torques_nm) + alternatives * opens(nominal_torque_nm)
    solves = len(reached) * (len(torques_nm) + alternatives)
    marching_states = max([opens(t) for t in torques_nm] + [opens(nominal_torque_nm) if alternatives else 0])
    per_loss = CONTACT_LOSS_SOLVE_S * (HELICAL_CONTACT_LOSS_FACTOR if geom.overlap_ratio > 0 else 1.0)
    dynamics_s = (lossy * per_loss + marching_states * MARCH_STATE_S
                  + (solves - lossy) * LINEAR_SOLVE_S)
    linear = [t for t in sorted(torques_nm) if opens(t) == 0]
    return BuildEstimate(wear_s + stiffness_s + dynamics_s, wear_s, stiffness_s, dynamics_s, len(reached),
                         reach_m * 1e6, solves, lossy, updates, linear[0] if linear else None)


def build_cost_check(estimate: BuildEstimate, bound_s: float, where: str = "stage") -> Check:
    """The build-time check: refused when the estimate passes ``bound_s`` CPU seconds, naming the
    torque range's lower end (a light load opens the worn contacts and the solves turn non-linear),
    or when the wear model reaches fewer than two of the curve's depths (no curve to fit a depth on)."""
    if estimate.states < 2:
        return Check("wear_reach_um", "operating_point.torque_nm", estimate.reach_um, "two wear states or more",
                     "refuse", f"{where}: the wear model reaches only {estimate.reach_um:.3g} um in "
                     f"{LONGEST_HORIZON_H:.0f} h at the nominal operating point, short of the twin curve's second "
                     "depth: the flanks barely wear at this load (a thick oil film, lambda near full EHL), so no depth "
                     "can be told from a record; a higher operating_point.torque_nm or a thinner film (lower "
                     "lubricant.viscosity_pa_s, rougher flanks) gives a curve")
    ok = estimate.cpu_s <= bound_s
    hint = ("" if ok else
            f": {estimate.contact_loss_solves} of its {estimate.solves} periodic solves lose tooth contact (a worn gap "
            "wider than the light load's static approach) and each marches the mesh; "
            + (f"raise operating_range.torque_nm's lower end towards {estimate.first_linear_torque_nm:.4g} N m"
               if estimate.first_linear_torque_nm is not None else "raise operating_range.torque_nm"))
    return Check("curve_build_cpu_s", "operating_range.torque_nm", estimate.cpu_s, f"<= {bound_s:g} s CPU",
                 "ok" if ok else "refuse",
                 f"{where}: the twin curve's build is estimated at {estimate.cpu_s:.1f} s CPU (wear {estimate.wear_cpu_s:.1f} s, "
                 f"stiffness {estimate.stiffness_cpu_s:.1f} s, dynamics {estimate.dynamics_cpu_s:.1f} s over "
                 f"{estimate.states} wear states to {estimate.reach_um:.3g} um){hint}")
