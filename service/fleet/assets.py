"""Assets: create, list, get, update, delete. Functions a CLI command and a route can both call."""

from __future__ import annotations

import math
from collections.abc import Callable
from decimal import Decimal
from typing import Any

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from db.models import Asset
from dsp.wear import DEFAULT_THRESHOLDS_UM
from twin.errors import TwinError
from twin.spec import Gearbox

from service.analysis.gearbox_description import Machine, machine_of
from service.sensors import check_channels
from service.units import check_sensor
from service.errors import InvalidInput, ServiceError
from service.fleet.hierarchy import check_path, in_subtree
from service.storage import commit_unique, get_or_404

DEFAULT_WEAR_LIMIT_UM = 20.0
#: The default operating range: the nominal operating point times these factors.
DEFAULT_RANGE_FACTORS = (0.5, 1.5)
OPERATING_RANGE_KEYS = ("speed_rpm", "torque_nm")


def _check_spec(preset: str | None, gearbox: dict[str, Any] | None, stage: int | None) -> None:
    if (preset is None) == (gearbox is None):
        raise ServiceError("give either preset (e.g. 'paper-gb2-stage1') or gearbox (a gear-file object), not both")
    try:
        box = machine_of(preset, gearbox)  # a full gearbox, or its kinematics alone (no twin, no depth)
        if stage is not None:
            box.stage(stage - 1)
    except TwinError as exc:  # a value the description cannot have: unprocessable, naming it
        raise InvalidInput(f"gearbox specification: {exc}") from None


def _check_thresholds(thresholds: list[float], limit: float) -> None:
    if len(thresholds) != 3 or not all(isinstance(t, (int, float)) for t in thresholds) or \
            not 0 < thresholds[0] < thresholds[1] < thresholds[2]:
        raise ServiceError(f"thresholds_um={thresholds!r}: give three increasing depths > 0 (mild, moderate, severe)")
    if not limit > 0:
        raise ServiceError(f"wear_limit_um={limit!r} must be > 0")


def _check_range(rng: dict[str, Any]) -> dict[str, list[float]]:
    """An operating range as stored: both keys, each ``[lo, hi]`` finite with ``lo <= hi``, speed > 0,
    torque >= 0. A key left out takes the default when the range is read."""
    unknown = sorted(set(rng) - set(OPERATING_RANGE_KEYS))
    if unknown:
        raise InvalidInput(f"operating_range: unknown key {unknown[0]!r}; give {list(OPERATING_RANGE_KEYS)}")
    out: dict[str, list[float]] = {}
    for key, value in rng.items():
        ok = isinstance(value, (list, tuple)) and len(value) == 2 and \
            all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        if not ok or not value[0] <= value[1] or (value[0] <= 0 if key == "speed_rpm" else value[0] < 0):
            bound = "> 0" if key == "speed_rpm" else ">= 0"
            raise InvalidInput(f"operating_range.{key}={value!r}: give [lo, hi] with {bound} <= lo <= hi, finite")
        out[key] = [float(value[0]), float(value[1])]
    return out


def asset_machine(asset: Asset) -> Machine:
    """The asset's machine: its preset's or its description's gearbox, or its kinematics alone."""
    return machine_of(asset.preset, asset.gearbox)


def asset_stage_index(asset: Asset, machine: Machine) -> int:
    """The 0-based stage the asset monitors: its own ``stage``, else its machine's monitored one."""
    return machine.monitored_stage if asset.stage is None else asset.stage - 1


def nominal_operating_point(asset: Asset) -> tuple[float, float | None]:
    """(speed in rpm, torque in N m) of the monitored stage's driver at the asset's gearbox's own
    operating point; the torque None where a description of the kinematics alone does not give it."""
    box = asset_machine(asset)
    index = asset_stage_index(asset, box)
    if isinstance(box, Gearbox):
        op = box.stage_operating_point(index)
        return op.speed_rpm, op.torque_nm
    speed, torque = box.stage_point(index)
    assert speed is not None  # an asset's description gives its nominal speed (checked at creation)
    return speed, torque


def operating_range_of(asset: Asset) -> dict[str, list[float]]:
    """The asset's operating range, each key filled with the default (nominal x [0.5, 1.5]) where
    the asset does not set it (no torque key where neither the asset nor its description gives one)."""
    speed, torque = nominal_operating_point(asset)
    out = {"speed_rpm": [_scaled(speed, f) for f in DEFAULT_RANGE_FACTORS]}
    if torque is not None:
        out["torque_nm"] = [_scaled(torque, f) for f in DEFAULT_RANGE_FACTORS]
    out.update(asset.operating_range or {})
    return out


def _scaled(value: float, factor: float) -> float:
    """``value`` x ``factor`` as the decimal a person writes (1.5 x 10.1 N m = 15.15, not
    15.149999999999999): the default range derives from a typed input and carries its decimals."""
    return float(Decimal(repr(float(value))) * Decimal(repr(factor)))


def outside_operating_range(asset: Asset, speed_rpm: float | None, torque_nm: float | None) -> str | None:
    """Why the operating point (None: the nominal value) lies outside the asset's operating range,
    in words quoting the value and the range; None when it lies inside."""
    rng = operating_range_of(asset)
    nominal = dict(zip(OPERATING_RANGE_KEYS, nominal_operating_point(asset)))
    for key, value in (("speed_rpm", speed_rpm), ("torque_nm", torque_nm)):
        v = nominal[key] if value is None else value
        if v is None or key not in rng:  # a torque neither the record nor the description gives
            continue
        lo, hi = rng[key]
        if not lo <= v <= hi:
            return (f"{key}={v:g} is outside the asset's operating range [{lo:g}, {hi:g}] "
                    "(set operating_range on the asset to widen it)")
    return None


def create_asset(session: Session, *, name: str, preset: str | None = None, gearbox: dict[str, Any] | None = None,
                 stage: int | None = None, tags: list[str] | None = None, thresholds_um: list[float] | None = None,
                 wear_limit_um: float = DEFAULT_WEAR_LIMIT_UM, sensor: dict[str, Any] | None = None,
                 operating_range: dict[str, Any] | None = None, path: str = "",
                 raw_retention_days: float | None = None, check: Callable[[Asset], object] | None = None) -> Asset:
    """A new asset; ``check`` (the twin's feasibility, :mod:`service.curves.feasibility`) may
    refuse it before it is stored."""
    _check_spec(preset, gearbox, stage)
    check_sensor(sensor)
    if sensor and "channels" in sensor:
        check_channels(sensor["channels"])
    path = check_path(path)
    thresholds = list(thresholds_um or DEFAULT_THRESHOLDS_UM)
    _check_thresholds(thresholds, wear_limit_um)
    rng = None if operating_range is None else _check_range(operating_range)
    asset = Asset(name=name, preset=preset, gearbox=gearbox, stage=stage, tags=sorted(set(tags or [])),
                  thresholds_um=thresholds, wear_limit_um=float(wear_limit_um), sensor=sensor or {},
                  operating_range=rng, path=path, raw_retention_days=raw_retention_days)
    if check is not None:
        check(asset)
    session.add(asset)
    commit_unique(session, f"an asset named {name!r} exists already; choose another name")
    return asset


def get_asset(session: Session, asset_id: int) -> Asset:
    asset = get_or_404(session, Asset, asset_id)
    return asset


def list_assets(session: Session, *, limit: int = 50, offset: int = 0, tag: str | None = None,
                state: str | None = None, path: str | None = None,
                within: ColumnElement[bool] | None = None) -> tuple[list[Asset], int]:
    """Assets by id; ``tag`` keeps those with the tag, ``state`` those whose latest analysis has
    that state ('no data' for assets without records), ``path`` those in that subtree, ``within``
    those the caller may see (:meth:`service.access.principal.Principal.within`)."""
    from service.fleet.trends import latest_states, state_of

    q = select(Asset).order_by(Asset.id)
    if within is not None:
        q = q.where(within)
    if path is not None:
        q = q.where(in_subtree(Asset.path, check_path(path)))
    rows = session.scalars(q).all()
    if tag is not None:
        rows = [a for a in rows if tag in (a.tags or [])]
    if state is not None:
        latest = latest_states(session)
        rows = [a for a in rows if state_of(latest.get(a.id)) == state]
    return list(rows[offset:offset + limit]), len(rows)


def update_asset(session: Session, asset_id: int, changes: dict[str, Any],
                 check: Callable[[Asset], object] | None = None) -> Asset:
    """Apply ``changes``; a change of the operating range passes ``check`` first (the twin's
    feasibility over the new range), else nothing changes."""
    asset = get_asset(session, asset_id)
    allowed = {"name", "tags", "thresholds_um", "wear_limit_um", "sensor", "operating_range", "path",
               "raw_retention_days"}
    unknown = sorted(set(changes) - allowed)
    if unknown:
        raise ServiceError(f"cannot change {unknown[0]!r}; changeable: {sorted(allowed)} (create a new asset for "
                           "another gearbox)")
    nulls = [key for key in ("name", "tags", "thresholds_um", "wear_limit_um") if key in changes and changes[key] is None]
    if nulls:
        raise InvalidInput(f"{nulls[0]}=null: give a value, or leave {nulls[0]!r} out to keep it")
    if "sensor" in changes and changes["sensor"] is None:  # as on create: no sensor data is {}
        changes = {**changes, "sensor": {}}
    check_sensor(changes.get("sensor"))
    if changes.get("sensor") and "channels" in changes["sensor"]:
        check_channels(changes["sensor"]["channels"])
    thresholds = changes.get("thresholds_um", asset.thresholds_um)
    limit = changes.get("wear_limit_um", asset.wear_limit_um)
    _check_thresholds(list(thresholds), limit)
    if changes.get("operating_range") is not None:
        # A PATCH of the range replaces the keys it names and keeps the others.
        changes = {**changes, "operating_range": {**(asset.operating_range or {}), **_check_range(changes["operating_range"])}}
    if "path" in changes:
        changes = {**changes, "path": check_path(changes["path"])}
    for key, value in changes.items():
        setattr(asset, key, sorted(set(value)) if key == "tags" else value)
    if check is not None and "operating_range" in changes:
        try:
            check(asset)
        except BaseException:
            session.rollback()
            raise
    commit_unique(session, f"an asset named {changes.get('name')!r} exists already")
    return asset


def delete_asset(session: Session, asset_id: int) -> None:
    session.delete(get_asset(session, asset_id))
    session.commit()


def count_assets(session: Session) -> int:
    return int(session.scalar(select(func.count(Asset.id))) or 0)
