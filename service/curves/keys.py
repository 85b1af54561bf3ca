"""Where a record's twin curve lies: the asset's twin context snapped to the speed grid, the torque
axis of its curves, and the key a curve is stored under."""

from __future__ import annotations

from dataclasses import replace

from db.models import Asset
from twin.curves import CurveSettings

from service.analysis.gearbox_description import no_twin_reason, require_twin
from service.analysis.pipeline import ANALYSIS_HARMONICS, curve_key
from service.analysis.twin_views import TwinContext, context_for
from service.fleet.assets import asset_machine, operating_range_of
from service.sensors import positions_of, sensor_channels

#: Operating points of uploads are snapped to these relative steps of the asset's nominal one, so a
#: twin curve serves every record near it (the analysis warns beyond 2 % speed mismatch anyway).
SPEED_GRID = 0.01
#: The lowest torque of an asset's curve, as a factor on the nominal.
MIN_TORQUE_FACTOR = 0.25


def asset_context(asset: Asset, speed_rpm: float | None = None) -> TwinContext:
    """The twin context of an asset, at its nominal speed or near the given one (snapped to the
    speed grid), over the torques of its operating range (the curve's torque axis: a record's torque
    is a prior of the fit, not a curve of its own), with its wear limit (the curve's depth span). An
    asset described by its kinematics alone has none: :class:`service.analysis.gearbox_description.NoTwin`
    (see :func:`asset_no_twin`)."""
    box = require_twin(asset_machine(asset))
    nominal = context_for(box, asset.preset or asset.name, asset.stage)
    speed = None
    if speed_rpm is not None:
        steps = round((speed_rpm / nominal.op.speed_rpm - 1) / SPEED_GRID)
        speed = None if steps == 0 else nominal.op.speed_rpm * (1 + SPEED_GRID * steps)
        if speed is not None and abs(speed / speed_rpm - 1) > SPEED_GRID:
            # far below the nominal the grid's steps are coarse against the speed (1 rpm snapped to 0)
            speed = float(f"{speed_rpm:.3g}")
    ctx = nominal if speed is None else context_for(box, asset.preset or asset.name, asset.stage, speed_rpm=speed)
    return replace(ctx, torque_range_nm=curve_torque_range(asset, ctx.op.torque_nm),
                   wear_limit_um=float(asset.wear_limit_um), positions=positions_of(sensor_channels(asset.sensor)))


def curve_torque_range(asset: Asset, nominal_torque_nm: float) -> tuple[float, float]:
    """The torque axis of the asset's curves: its operating range's torques, at least
    ``MIN_TORQUE_FACTOR`` x the nominal (the twin has no meaning near zero load) and at least
    +-5 % wide around the nominal."""
    lo, hi = operating_range_of(asset)["torque_nm"]
    lo = max(lo, nominal_torque_nm * MIN_TORQUE_FACTOR)
    return min(lo, nominal_torque_nm / 1.05), max(hi, nominal_torque_nm * 1.05, lo * 1.1)


def curve_key_of(ctx: TwinContext) -> str:
    """The key of the analysis curve of ``ctx``: a hash of every input of the curve."""
    return curve_key(ctx, CurveSettings(harmonics=ANALYSIS_HARMONICS))


def asset_no_twin(asset: Asset) -> str | None:
    """Why the asset has no twin curve at any operating point (its description lacks the geometry),
    None when it has one."""
    return no_twin_reason(asset_machine(asset))

