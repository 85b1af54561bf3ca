"""An asset's calibration: its baselines (records at one known wear depth), the calibration they
give against the twin, and the re-estimation of every analysis of the asset when they change (the
wear is estimated again from each analysis's stored harmonics, no raw file read), with the tracked
estimate over the asset's run of records."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import delete, select
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, Baseline, Record
from dsp.analysis import AnalysisOptions, estimate_from_harmonics, wear_dict
from dsp.errors import DSPError
from dsp.wear import TORQUE_UNCERTAINTY_PCT, BaselineHarmonics, Calibration, CurveArrays, calibrate

from service.alarms import store as alarm_store
from service.analysis.baseline_data import local_fault_of
from service.analysis.tracking import TRACK_WINDOW, RunPoint, profile_of, tracked
from service.analysis.gearbox_description import no_curve_wear
from service.analysis.multi_sensor import channel_calibrations, curve_of_sensors, joint_wear, stored_readings
from service.curves.builds import TwinBuilds
from service.curves.keys import asset_context, asset_no_twin, curve_key_of
from service.curves.store import CurveStore
from service.errors import InvalidInput, NotFound, ServiceError
from service.fleet.assets import outside_operating_range
from service.records.derived import rebuild_derived
from service.records.rows import analysis_of, refill_row
from service.sensors import sensor_channels
from service.storage import get_or_404


class BaselineError(InvalidInput):
    """A baseline that cannot calibrate the asset."""


def asset_baselines(s: Session, asset_id: int) -> list[tuple[float, dict[str, Any]]]:
    """(depth, measurement) of the asset's baselines, each measurement with its record's given
    torque and speed (``torque_nm``, ``speed_rpm``, None when not given): a baseline is
    calibrated at its own operating point."""
    rows = s.execute(select(Baseline.depth_um, Analysis, Record.torque_nm, Record.speed_rpm)
                     .join(Analysis, Analysis.record_id == Baseline.record_id)
                     .join(Record, Record.id == Baseline.record_id)
                     .where(Baseline.asset_id == asset_id).order_by(Baseline.id)).all()
    # the whole measurement (its change features and shaft averages serve the change and local-fault
    # tests); a record of several sensors keeps every channel's harmonics in its payload's sensors
    out = [(d, a.full_measured, t, n, (a.payload or {}).get("sensors")) for d, a, t, n in rows]
    return [(d, {**m, "torque_nm": t, "speed_rpm": n, "sensors": sensors}) for d, m, t, n, sensors in out
            if m and m.get("amplitude")]


def baseline_curves(curves: CurveStore, asset: Asset, baselines: list[tuple[float, dict[str, Any]]], key: str | None,
                    *, builds: TwinBuilds | None = None, wait: bool = False) -> tuple[CurveArrays | None, ...]:
    """Each baseline's twin at its own given speed, None where that is the curve ``key`` (the
    record's). With ``builds`` a curve not yet built is requested in the background and None
    meanwhile (the record's curve stands in; the re-estimate after the build corrects it); without,
    it is built here (:meth:`CurveStore.curve`, ``wait``)."""
    out: list[CurveArrays | None] = []
    for _, m in baselines:
        if key is None:  # no curve for the record (none for an asset without a twin): no calibration
            out.append(None)
            continue
        ctx = asset_context(asset, m.get("speed_rpm"))
        if key is None or curve_key_of(ctx) == key:
            out.append(None)
        elif builds is None:
            out.append(curves.curve(ctx, wait=wait)[0])
        else:
            got = builds.available(ctx)
            if got is None:
                builds.request(asset, ctx, m.get("speed_rpm"))
            out.append(None if got is None else got[0])
    return tuple(out)


def calibration_of(baselines: list[tuple[float, dict[str, Any]]], curve: CurveArrays, teeth: int | None,
                   own_curves: tuple[CurveArrays | None, ...] = ()) -> Calibration | None:
    """The asset's calibration from its baselines' measurements, each at its own torque, with its
    harmonics at its own frequencies (its measured speed x ``teeth``) and against the twin at its
    own given speed (``own_curves``, aligned with ``baselines``; None or missing: ``curve``, the
    record's)."""
    if not baselines:
        return None
    depths = {round(d, 9) for d, _ in baselines}
    if len(depths) > 1:
        raise BaselineError(f"the asset's baselines have different wear depths {sorted(depths)} um: "
                            "an asset is calibrated at one known wear state; clear the baselines first")
    measured = [BaselineHarmonics(np.asarray(m["amplitude"], float), np.asarray(m["stderr"], float), m.get("torque_nm"),
                                  m["shaft_hz"] * teeth if teeth and m.get("shaft_hz") else None,
                                  own_curves[i] if i < len(own_curves) else None)
                for i, (_, m) in enumerate(baselines)]
    try:
        return calibrate(measured, curve, baselines[0][0])
    except DSPError as exc:
        raise BaselineError(f"calibration failed: {exc}") from None


def set_baseline(sessions: sessionmaker[Session], curves: CurveStore, asset_id: int, record_id: int,
                 depth_um: float, builds: TwinBuilds | None = None) -> int:
    """Mark a record as a baseline at ``depth_um`` and re-estimate the asset's wear."""
    if not (math.isfinite(depth_um) and depth_um >= 0):
        raise ServiceError(f"depth_um={depth_um!r} must be a number >= 0")
    with sessions() as s:
        record = s.get(Record, record_id)
        if record is None or record.asset_id != asset_id:
            raise NotFound(f"asset {asset_id} has no record {record_id}")
        analysis = analysis_of(s, record_id)
        if not (analysis.measured or {}).get("mesh_found"):
            raise BaselineError(f"record {record_id} shows no gear mesh, so it cannot be a calibration baseline")
        outside = outside_operating_range(s.get(Asset, asset_id), record.speed_rpm, record.torque_nm)
        if outside is not None:
            raise BaselineError(f"a calibration baseline needs a twin curve at its operating point: {outside}")
        others = {round(d, 9) for d, _ in asset_baselines(s, asset_id)}
        if others and others != {round(depth_um, 9)}:
            raise BaselineError(f"the asset's baselines are at {sorted(others)} um, not {depth_um} um: an asset "
                                "is calibrated at one known wear state; clear the baselines first")
        row = s.scalar(select(Baseline).where(Baseline.record_id == record_id))
        if row is None:
            s.add(Baseline(asset_id=asset_id, record_id=record_id, depth_um=depth_um))
        else:
            row.depth_um = depth_um
        s.commit()
    return reestimate(sessions, curves, asset_id, builds=builds)


def clear_baselines(sessions: sessionmaker[Session], curves: CurveStore, asset_id: int,
                    builds: TwinBuilds | None = None) -> int:
    """Remove the asset's baselines and re-estimate its wear (uncalibrated)."""
    with sessions() as s:
        get_or_404(s, Asset, asset_id)
        s.execute(delete(Baseline).where(Baseline.asset_id == asset_id))
        s.commit()
    return reestimate(sessions, curves, asset_id, builds=builds)


def reestimate(sessions: sessionmaker[Session], curves: CurveStore, asset_id: int, skip_record: int | None = None,
               cause: str = "recalibration", builds: TwinBuilds | None = None) -> int:
    """Re-estimate the wear of every analysis of the asset from its stored harmonics (after a
    change of the baselines, or a twin curve built) and re-evaluate its alarms (``cause`` on what
    that changes); returns how many analyses changed. With ``builds`` no curve is built here: an
    analysis whose curve is not built has none until the build's own re-estimate
    (``curve_building``, or ``no_curve`` after a failed build)."""
    with sessions() as s:
        asset = s.get(Asset, asset_id)
        if asset is not None and asset_no_twin(asset) is not None:
            return 0  # its kinematics alone: no curve, so no depth to re-estimate
        marks = asset_baselines(s, asset_id)
        rows = s.scalars(select(Analysis).where(Analysis.asset_id == asset_id)).all()
        changed = 0
        at_speed: dict[float | None, tuple[CurveArrays, str, Calibration | None]] = {}
        waiting: dict[float | None, tuple[str, str]] = {}  # speeds whose curve is not built: (reason, code)
        records = {r.id: r for r in s.scalars(select(Record).where(Record.asset_id == asset_id))}
        for row in rows:
            if row.record_id == skip_record or not row.measured or not row.measured.get("amplitude"):
                continue
            rec = records[row.record_id]
            outside = outside_operating_range(asset, rec.speed_rpm, rec.torque_nm)
            if outside is not None:  # the range may have changed since the analysis
                refill_row(row, {**row.payload, "wear": no_curve_wear(outside), "curve": None}, None)
                changed += 1
                continue
            if rec.speed_rpm not in at_speed and rec.speed_rpm not in waiting:
                ctx = asset_context(asset, rec.speed_rpm)
                got = curves.curve(ctx, wait=True) if builds is None else builds.available(ctx)
                if got is None:
                    waiting[rec.speed_rpm] = builds.without_curve(asset, ctx, rec.speed_rpm)
                else:
                    curve, key = got
                    at_speed[rec.speed_rpm] = (curve, key, calibration_of(
                        marks, curve, ctx.pair.driver.teeth,
                        baseline_curves(curves, asset, marks, key, builds=builds, wait=True)))
            if rec.speed_rpm in waiting:
                refill_row(row, {**row.payload, "wear": no_curve_wear(*waiting[rec.speed_rpm]), "curve": None}, None)
                changed += 1
                continue
            curve, key, calibration = at_speed[rec.speed_rpm]
            payload = reestimated(row.payload, row.full_measured, curve, calibration, asset, rec.torque_nm,
                                  rec.torque_uncertainty_pct or TORQUE_UNCERTAINTY_PCT,
                                  curves.settings.state_min_probability, marks=marks)
            payload["curve"] = {"input_hash": key}
            refill_row(row, payload, key)
            changed += 1
        retrack(rows, records, at_speed)
        s.flush()
        rebuild_derived(s, asset_id)
        alarm_store.reevaluate(s, asset_id, cause)
        s.commit()
    return changed


def asset_settings(asset: Asset) -> tuple[str | None, list[float], float]:
    """What an asset's analyses and alarms depend on among its settings: path, thresholds, wear limit."""
    return asset.path, list(asset.thresholds_um), float(asset.wear_limit_um)


def asset_changed(sessions: sessionmaker[Session], curves: CurveStore, s: Session, asset: Asset,
                  before: tuple[str | None, list[float], float], builds: TwinBuilds | None = None) -> None:
    """Follow a committed change of the asset's settings (``before``: :func:`asset_settings` of it
    before): new thresholds or a new wear limit re-estimate its wear (the bands and the probability
    of exceeding the limit move with them; a limit past the curve's reach needs a longer curve, built
    in the background with ``builds``, whose re-estimate then gives the depths) and re-evaluate its
    alarms; a new path only re-evaluates the alarms (the rules that apply)."""
    after = asset_settings(asset)
    if after[1:] != before[1:]:
        reestimate(sessions, curves, asset.id, cause="asset changed", builds=builds)
    elif after[0] != before[0]:
        alarm_store.reevaluate(s, asset.id, "asset changed")
        s.commit()


def reestimated(payload: dict[str, Any], measured: dict[str, Any], curve: CurveArrays,
                calibration: Calibration | None, asset: Asset, torque_nm: float | None,
                torque_uncertainty_pct: float, state_min_probability: float, *,
                marks: Sequence[tuple[float, dict[str, Any]]] = ()) -> dict[str, Any]:
    """An analysis's payload with its wear estimated again from its stored harmonics (against the
    asset's thresholds and wear limit); a record of several sensors from every channel's, each
    calibrated on the same channel of the baselines ``marks``."""
    teeth = (payload.get("mesh") or {}).get("teeth")
    mesh_hz = measured["shaft_hz"] * teeth if teeth and measured.get("shaft_hz") else None
    wear, state, warnings = estimate_from_harmonics(measured["amplitude"], measured["stderr"], measured["mesh_found"],
                                                    local_fault_of(measured), curve, calibration, tuple(asset.thresholds_um),
                                                    speed_error=measured.get("speed_error"), torque_nm=torque_nm,
                                                    torque_uncertainty_pct=torque_uncertainty_pct, mesh_hz=mesh_hz,
                                                    wear_limit_um=float(asset.wear_limit_um),
                                                    state_min_probability=state_min_probability)
    out = dict(payload)
    out["wear"] = wear_dict(wear, state)
    channels = sensor_channels(asset.sensor)
    readings = stored_readings(payload.get("sensors"), channels) if len(channels) > 1 else []
    if readings and set(curve.positions) >= {c.position for c in channels}:
        options = AnalysisOptions(teeth=teeth, thresholds_um=tuple(asset.thresholds_um), torque_nm=torque_nm,
                                  torque_uncertainty_pct=torque_uncertainty_pct, wear_limit_um=float(asset.wear_limit_um),
                                  state_min_probability=state_min_probability)
        per_channel = [(d, r, m.get("torque_nm")) for d, m in marks
                       for r in [stored_readings(m.get("sensors"), channels)] if r]
        cals = channel_calibrations(per_channel, curve_of_sensors(curve, channels), teeth) if per_channel else \
            [None] * len(channels)
        out["wear"], left = joint_wear(out["wear"], readings, curve_of_sensors(curve, channels), cals, options)
        warnings = (*warnings, *left)
    out["quality"] = {"warnings": list(measured.get("warnings", [])) + list(warnings),
                      "errors": list((payload.get("quality") or {}).get("errors", []))}
    return out


def previous_run(s: Session, record: Record) -> list[RunPoint]:
    """The asset's analyses with a depth before ``record`` (the last ``TRACK_WINDOW``), oldest first."""
    rows = s.execute(select(Analysis.recorded_at, Record.operating_hours, Analysis.loglik)
                     .join(Record, Record.id == Analysis.record_id)
                     .where(Analysis.asset_id == record.asset_id, Analysis.record_id != record.id,
                            Analysis.wear_depth_um.is_not(None), Analysis.recorded_at <= record.recorded_at)
                     .order_by(Analysis.recorded_at.desc(), Analysis.id.desc()).limit(TRACK_WINDOW)).all()
    return [RunPoint(t, h, profile_of(ll)) for t, h, ll in reversed(rows)]


def retrack(rows: Sequence[Analysis], records: dict[int, Record],
            curves: dict[float | None, tuple[CurveArrays, str, Calibration | None]]) -> None:
    """The tracked estimate of every re-estimated analysis of an asset, in recording order."""
    if not curves:
        return
    curve = next(iter(curves.values()))[0]
    run: list[RunPoint] = []
    for row in sorted(rows, key=lambda r: (r.recorded_at, r.id)):
        ll = profile_of(row.loglik)
        if ll is None:
            continue
        wear = row.payload["wear"]
        rec = records[row.record_id]
        run.append(RunPoint(rec.recorded_at, rec.operating_hours, ll))
        payload = {**row.payload, "wear": {**wear, "tracked": tracked(run[-TRACK_WINDOW:], curve)}}
        refill_row(row, payload, row.curve_hash)
