"""Stored records analysed again from their raw files (after a code or curve change), and the raw
files themselves: a local path while a block runs, or why it is gone."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, Baseline, Record

from service.curves.keys import asset_context, asset_no_twin
from service.curves.store import CurveStore
from service.errors import Conflict, InvalidInput, NotFound
from service.fleet.assets import nominal_operating_point, outside_operating_range
from service.ingest.blobs import BlobGone, BlobStore
from service.records.analyse import AnalysisDone, AnalysisJob
from service.records.calibration import reestimate
from service.records.intake import analysis_job
from service.records.meta import AMENDABLE, meta_of, stored_read_options
from service.records.rows import fill_row
from service.settings import Settings
from service.storage import get_or_404

log = logging.getLogger("gearwatch.monitor")


class RawExpired(BlobGone):
    """The record's raw file was removed by the retention (``GEARWATCH_RAW_RETENTION_DAYS`` or the
    asset's ``raw_retention_days``); its analysis and stored views are kept."""


def check_raw(record: Record) -> None:
    """:class:`RawExpired` saying when and why, if retention removed the record's raw file."""
    if record.raw_expired_at is not None:
        raise RawExpired(f"the raw file of record {record.id} expired on {record.raw_expired_at:%Y-%m-%d} under the "
                         f"raw-file retention (GEARWATCH_RAW_RETENTION_DAYS, or the asset's raw_retention_days): "
                         f"it was recorded {record.recorded_at:%Y-%m-%d}; its analysis, trends and stored plots "
                         "are kept")


@contextmanager
def raw_file(blobs: BlobStore, record: Record) -> Iterator[Path]:
    """The record's raw file as a local path while the block runs (:meth:`BlobStore.local`);
    :class:`RawExpired` once retention removed it, :class:`BlobGone` when it is missing."""
    check_raw(record)
    with blobs.local(record.blob) as path:
        yield path


@dataclass(frozen=True, slots=True)
class Reanalysed:
    """What a re-analysis did: records analysed again, records whose raw file is gone."""

    reanalyzed: int
    raw_missing: int


def reanalyze(settings: Settings, sessions: sessionmaker[Session], blobs: BlobStore, curves: CurveStore,
              run_analysis: Callable[[AnalysisJob], AnalysisDone], asset_id: int | None = None,
              progress: Callable[[int, int], None] | None = None) -> Reanalysed:
    """Analyse stored records again from their raw files (after a code or curve change), their
    stored view data with them; a record whose raw file is gone keeps what it has."""
    with sessions() as s:
        q = select(Record.id, Record.asset_id).order_by(Record.asset_id, Record.recorded_at)
        if asset_id is not None:
            get_or_404(s, Asset, asset_id)
            q = q.where(Record.asset_id == asset_id)
        todo = s.execute(q).all()
    assets = sorted({a for _, a in todo})
    # baselines first, so the records after them are calibrated with the new measurement
    done = missing = 0
    for aid in assets:
        with sessions() as s:
            asset = s.get(Asset, aid)
            base_ids = set(s.scalars(select(Baseline.record_id).where(Baseline.asset_id == aid)))
            recs = s.scalars(select(Record).where(Record.asset_id == aid)).all()
            for record in sorted(recs, key=lambda r: (r.id not in base_ids, r.recorded_at)):
                try:
                    _reanalyze_one(s, settings, blobs, curves, run_analysis, asset, record)
                except BlobGone as exc:
                    log.warning("record %d not re-analysed: %s", record.id, exc)
                    missing += 1
                done += 1
                if progress is not None:
                    progress(done, len(todo))
            s.commit()
        reestimate(sessions, curves, aid, cause="reanalysis")
    return Reanalysed(done - missing, missing)


def _reanalyze_one(s: Session, settings: Settings, blobs: BlobStore, curves: CurveStore,
                   run_analysis: Callable[[AnalysisJob], AnalysisDone], asset: Asset, record: Record) -> None:
    """One record analysed again into the transaction ``s``, uncalibrated."""
    meta = meta_of(record)
    no_twin = asset_no_twin(asset)  # the kinematics alone: measured on its orders, no curve
    ctx = None if no_twin is not None else asset_context(asset, record.speed_rpm)
    no_curve = no_twin or outside_operating_range(asset, record.speed_rpm, record.torque_nm)
    curve, key = (None, None) if no_curve is not None else curves.curve(ctx, wait=True)
    # uncalibrated here; the asset's reestimate() after all its records applies the baselines
    with raw_file(blobs, record) as path:
        done = run_analysis(analysis_job(str(path), asset, meta, ctx, settings, curve, key, [], calibrate=False,
                                         no_curve_reason=no_curve))
    row = s.scalar(select(Analysis).where(Analysis.record_id == record.id))
    if row is None:
        row = Analysis(record_id=record.id, asset_id=asset.id, recorded_at=record.recorded_at)
        s.add(row)
    fill_row(row, done.payload, done.measured, key, done.views)
    s.flush()


@dataclass(frozen=True, slots=True)
class Amended:
    """A record whose metadata were corrected, analysed again: the fields that changed."""

    record_id: int
    changed: tuple[str, ...]


def amend(settings: Settings, sessions: sessionmaker[Session], blobs: BlobStore, curves: CurveStore,
          run_analysis: Callable[[AnalysisJob], AnalysisDone], asset_id: int, record_id: int,
          changes: dict[str, Any]) -> Amended:
    """Correct a stored record's metadata (``changes``: fields of :data:`AMENDABLE`, None to clear
    one) and analyse it again from its raw file: the upload's checks (a bound, an fs the file
    contradicts), then the record, its analysis and views replaced in one transaction, then the
    asset's wear re-estimated (its calibration, the tracked estimate, the alarms), as after an
    upload. :class:`RawExpired` (410) once retention removed the raw file; nothing changes on any
    refusal."""
    unknown = sorted(set(changes) - set(AMENDABLE))
    if unknown:
        raise InvalidInput(f"{', '.join(unknown)}: not a record field that can be corrected; these can: "
                           f"{', '.join(AMENDABLE)}")
    with sessions() as s:
        record = get_or_404(s, Record, record_id)
        if record.asset_id != asset_id:
            raise NotFound(f"record {record_id} is not a record of asset {asset_id}")
        if record.status == "queued":
            raise Conflict(f"record {record_id} is queued for its analysis: correct it once it is analysed")
        check_raw(record)
        asset = get_or_404(s, Asset, asset_id)
        before = meta_of(record)
        meta = replace(before, **{k: (False if k == "force_fs" and v is None else v) for k, v in changes.items()})
        meta.check(nominal_operating_point(asset)[1] if meta.torque_nm is not None else None)
    changed = tuple(k for k in AMENDABLE if getattr(meta, k) != getattr(before, k))
    ctx = asset_context(asset, meta.speed_rpm)
    outside = outside_operating_range(asset, meta.speed_rpm, meta.torque_nm)
    curve, key = (None, None) if outside is not None else curves.curve(ctx, wait=True)
    # uncalibrated here, as a re-analysis: the re-estimate after it applies the asset's baselines
    with raw_file(blobs, record) as path:
        done = run_analysis(analysis_job(str(path), asset, meta, ctx, settings, curve, key, [], calibrate=False,
                                         no_curve_reason=outside))
    with sessions() as s:
        record = get_or_404(s, Record, record_id)
        for name in ("speed_rpm", "torque_nm", "torque_uncertainty_pct", "operating_hours"):
            setattr(record, name, getattr(meta, name))
        record.fs_hz, record.samples, record.channels = done.fs_hz, done.samples, done.channels
        record.read_options = {**(record.read_options or {}),
                               **stored_read_options(meta, done.vibration, done.tacho, done.reading)}
        row = s.scalar(select(Analysis).where(Analysis.record_id == record_id))
        if row is None:
            row = Analysis(record_id=record_id, asset_id=asset_id, recorded_at=record.recorded_at)
            s.add(row)
        fill_row(row, done.payload, done.measured, key, done.views)
        s.commit()
    log.info("record %d corrected (%s), analysed again", record_id, ", ".join(changed) or "nothing")
    reestimate(sessions, curves, asset_id, cause="record corrected")
    return Amended(record_id, changed)
