"""Whether the twin can model an asset's monitored pair over its operating range, checked when the
asset is created and when its operating range changes (:mod:`twin.feasibility`): a gearbox the
twin cannot model is refused with a 422 naming the parameter and the bound, at once instead of
after a curve build of minutes.

The geometry and lubrication checks take well under a millisecond and run in the request, and so
does the curve build's cost estimate (a fraction of a second, kept on disk): a build estimated past
``GEARWATCH_CURVE_BUILD_BOUND_S`` CPU seconds is refused rather than run into the build timeout. The
dynamics check (the healthy mesh's steady response at the range's four corners) runs in a process
of its own under ``GEARWATCH_FEASIBILITY_BUDGET_S``: a response that does not settle can march for
minutes, and a process can always be stopped. Its answer is kept on disk by a hash of its inputs.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from db.models import Asset
from twin.curves import fingerprint
from twin.feasibility import (BuildEstimate, Check, CornerSolve, Feasibility, build_cost_check, check_pair,
                              corner_dynamics, range_corners)

from service.analysis.gearbox_description import require_twin
from service.analysis.pipeline import build_estimate
from service.curves.keys import asset_context, asset_no_twin, curve_key_of, curve_torque_range
from service.errors import InvalidInput
from service.fleet.assets import asset_machine, operating_range_of
from service.heavy import OverBudget, run_in_process
from service.settings import Settings

log = logging.getLogger("gearwatch.monitor")


class Infeasible(InvalidInput):
    """A gearbox the twin cannot model over its operating range (422, naming the parameter and the bound)."""


def _cached(path: Path) -> tuple[tuple[Check, ...], tuple[CornerSolve, ...]] | None:
    try:
        data = json.loads(path.read_text())
        return (tuple(Check(**c) for c in data["checks"]),
                tuple(CornerSolve(**{**c, "amplitudes_m_s2": tuple(c["amplitudes_m_s2"])}) for c in data["corners"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _keep(path: Path, checks: tuple[Check, ...], corners: tuple[CornerSolve, ...]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".json")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump({"checks": [asdict(c) for c in checks], "corners": [asdict(c) for c in corners]}, fh)
        os.replace(tmp, path)
    except OSError:
        Path(tmp).unlink(missing_ok=True)


def check_asset(asset: Asset, settings: Settings) -> Feasibility:
    """Every check of the asset's monitored pair over its effective operating range (the curve's
    torque axis: :func:`~service.curves.keys.curve_torque_range`); :class:`Infeasible` naming the
    first refusal's parameter and bound (and the others after it). An asset described by its
    kinematics alone has no twin to check (and claims no depth)."""
    if asset_no_twin(asset) is not None:
        return Feasibility((), ())
    box = require_twin(asset_machine(asset))
    index = box.monitored_stage if asset.stage is None else asset.stage - 1
    pair, op = box.stage(index), box.stage_operating_point(index)
    speeds = tuple(operating_range_of(asset)["speed_rpm"])
    torques = curve_torque_range(asset, op.torque_nm)
    where = f"stages[{index + 1}]" if asset.gearbox is not None else f"preset {asset.preset!r} stage {index + 1}"
    found = check_pair(pair, box.lubricant, op, speeds, torques, where=where, dynamics=False)
    _refuse(found)
    corners = range_corners(op, speeds, torques)
    path = Path(settings.cache_dir) / f"feasibility-{fingerprint(pair, op, corners, 'corner-dynamics-1')[:32]}.json"
    solved = _cached(path)
    if solved is None:
        t0 = time.perf_counter()
        try:
            solved = run_in_process(corner_dynamics, pair, op, corners, where, budget_s=settings.feasibility_budget_s)
        except OverBudget:
            raise Infeasible(
                f"{where}: the twin's dynamics at the operating range's corners (speed_rpm {speeds[0]:.6g} to "
                f"{speeds[1]:.6g}, torque_nm {torques[0]:.6g} to {torques[1]:.6g}) did not solve within "
                f"{settings.feasibility_budget_s:g} s (GEARWATCH_FEASIBILITY_BUDGET_S): the response does not settle, "
                "most often at the light end of the load where teeth lose contact; raise operating_range.torque_nm's "
                "lower end") from None
        log.info("dynamics check of %s: %d corners in %.2f s", where, len(corners), time.perf_counter() - t0)
        _keep(path, *solved)
    found = Feasibility(found.checks + solved[0], solved[1])
    _refuse(found)
    found = Feasibility(found.checks + (_build_check(asset, settings, where),), found.corners)
    _refuse(found)
    return found


def _build_check(asset: Asset, settings: Settings, where: str) -> Check:
    """The curve build's cost estimate at the asset's nominal speed against
    ``GEARWATCH_CURVE_BUILD_BOUND_S`` (a fraction of a second; kept on disk by its inputs' hash)."""
    ctx = asset_context(asset)
    path = Path(settings.cache_dir) / f"build-estimate-{curve_key_of(ctx)[:32]}.json"
    try:
        estimate = BuildEstimate(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError):
        estimate = build_estimate(ctx)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".json")
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(asdict(estimate), fh)
            os.replace(tmp, path)
        except OSError:
            Path(tmp).unlink(missing_ok=True)
    return build_cost_check(estimate, settings.curve_build_bound_s, where)


def _refuse(found: Feasibility) -> None:
    if found.refusals:
        first, *more = found.refusals
        also = "".join(f"; also {c.parameter} ({c.bound}): {c.message}" for c in more)
        raise Infeasible(f"the twin cannot model this gearbox: {first.parameter} must be {first.bound}: "
                         f"{first.message}{also}")
