"""Queued mode's work, apart from the queue itself (:mod:`service.jobs.queue`) and its actors
(:mod:`service.jobs.worker`): accepting an upload in the API, analysing a stored record in a worker (its
twin curve built in the background, :mod:`service.curves.builds`), failures, the sweeper and re-queueing
failed records.

An accepted upload is checked before anything is stored as far as its file's headers decide: the form
fields and their bounds, then the file's headers as the analysis reads them (format, a damaged
header, declared sizes against the sample budget, the rate, the named channels, the unit; any of
them a 4xx), no sample decoded. Then its blob is committed and its record with ``status =
"queued"``, and the id goes on the queue. What only the samples show (NaN or Inf, a flat
vibration, a pulse train alone) fails the record in its worker at once (``failed``, ``error`` the
reader's message, no retry), its raw file kept. A worker's job is idempotent: a
record no longer ``queued`` (analysed, failed, deleted) is a no-op, and two workers finishing the
same record store one analysis (the unique ``analyses.record_id``).
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, replace
from datetime import datetime, timedelta, timezone

from sqlalchemy import or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, Baseline, Record
from dsp.errors import DSPError
from twin.errors import TwinError

from service.fleet.assets import nominal_operating_point, outside_operating_range
from service.errors import ServiceError
from service.ingest.blobs import Staged
from service.ingest.readers import probe_file
from service.monitor import Monitor
from service.records.calibration import BaselineError, asset_baselines
from service.records.intake import analysis_job, record_curve
from service.records.meta import UploadMeta, differs, meta_of, stored_read_options
from service.jobs.queue import ANALYSE, Queue, QueueError
from service.storage import get_or_404
from service.uploads import UploadForm, upload_meta

log = logging.getLogger("gearwatch.jobs")

#: Records the sweeper puts on the queue per tick at most (the next tick goes on).
SWEEP_BATCH = 1000
MAX_ERROR_CHARS = 2000


@dataclass(frozen=True, slots=True)
class Accepted:
    """An upload accepted in queued mode: its record, and its analysis when the same bytes were
    stored (and maybe analysed) before (``duplicate``)."""

    record: Record
    analysis: Analysis | None
    duplicate: bool
    differs: tuple[str, ...] = ()  # as service.records.intake.Stored's
    #: of a duplicate, the depth it is a calibration baseline at (a new record is none yet)
    baseline_depth_um: float | None = None


def accept_upload(monitor: Monitor, queue: Queue, asset_id: int, form: UploadForm) -> Accepted:
    """Check, stage and store an upload as a ``queued`` record, and enqueue its analysis (blocking:
    run it off the event loop). A rejection stores nothing; the staged file is gone afterwards."""
    try:
        accepted = _accept(monitor, asset_id, form)
    finally:
        monitor.blobs.discard(form.staged)  # a no-op once committed (the file has moved)
    if not accepted.duplicate:
        try:
            queue.enqueue(ANALYSE, accepted.record.id)
        except QueueError as exc:  # the record is committed: the sweeper enqueues it again
            log.warning("record %d stays queued for the sweeper: %s", accepted.record.id, exc)
    return accepted


def _accept(monitor: Monitor, asset_id: int, form: UploadForm) -> Accepted:
    """The checks, the blob and the ``queued`` record in one database session (one connection
    and transaction per upload: the acknowledgement waits for storage, not for round trips)."""
    meta = upload_meta(form)
    meta.check()
    staged = form.staged
    # the staged bytes go to the disk while the database answers the checks (the commit below then
    # waits only for what is left, not for the whole file after the checks); a rejection discards
    # the file all the same, so nothing is stored
    flushing = threading.Thread(target=_flush, args=(monitor, staged), name="gearwatch-flush")
    flushing.start()
    try:
        return _checked_and_stored(monitor, asset_id, meta, staged, flushing)
    finally:
        flushing.join()  # before the caller discards the staged file


def _flush(monitor: Monitor, staged: Staged) -> None:
    try:
        monitor.blobs.flush(staged)
    except OSError as exc:  # the commit writes it through itself, and says why if it cannot
        log.info("the early write of %s did not run: %s", staged.path.name, exc)


def _checked_and_stored(monitor: Monitor, asset_id: int, meta: UploadMeta, staged: Staged,
                        flushing: threading.Thread) -> Accepted:
    with monitor.sessions() as s:
        asset = get_or_404(s, Asset, asset_id)
        if meta.torque_nm is not None:
            meta.check(nominal_operating_point(asset)[1])
        existing = s.scalar(select(Record).where(Record.asset_id == asset_id, Record.content_hash == staged.digest))
        if existing is not None:
            return _duplicate(s, existing, meta)
        outside = outside_operating_range(asset, meta.speed_rpm, meta.torque_nm)
        if outside is not None and meta.baseline_depth_um is not None:
            raise BaselineError(f"a calibration baseline needs a twin curve at its operating point: {outside}")
        # the reader's checks that the file's headers decide (a file that fails them is a 4xx); what
        # only its samples show fails the record in its analysis, with the reader's message
        with open(staged.path, "rb") as fh:
            header = probe_file(fh, meta.filename, monitor.read_options(asset, meta))
        flushing.join()
        rel = monitor.blobs.commit(staged)
        now = datetime.now(timezone.utc)
        record = Record(asset_id=asset_id, recorded_at=meta.recorded_at or now, operating_hours=meta.operating_hours,
                        speed_rpm=meta.speed_rpm, torque_nm=meta.torque_nm,
                        torque_uncertainty_pct=meta.torque_uncertainty_pct, content_hash=staged.digest, blob=rel,
                        filename=meta.filename[:300], original_filename=meta.original_filename,
                        size_bytes=staged.size, fs_hz=header.fs_hz, samples=header.samples,
                        channels=list(header.channels), context=meta.context,
                        read_options={**stored_read_options(meta, header.vibration, header.tacho, header.reading),
                                      "baseline_depth_um": meta.baseline_depth_um},
                        status="queued", queued_at=now)
        s.add(record)
        try:
            s.commit()
        except IntegrityError:  # the same bytes arrived together: the first insert's record answers
            s.rollback()
            existing = s.scalar(select(Record).where(Record.asset_id == asset_id,
                                                     Record.content_hash == staged.digest))
            if existing is None:
                raise
            return _duplicate(s, existing, meta)
    return Accepted(record, None, False)


def _duplicate(s: Session, existing: Record, meta: UploadMeta) -> Accepted:
    return Accepted(existing, _analysis(s, existing.id), True, tuple(differs(existing, meta)),
                    s.scalar(select(Baseline.depth_um).where(Baseline.record_id == existing.id)))


def _analysis(s: Session, record_id: int) -> Analysis | None:
    return s.scalar(select(Analysis).where(Analysis.record_id == record_id))


def queued_meta(record: Record) -> UploadMeta:
    """What the analysis of a queued record needs of its upload's form."""
    ro = record.read_options or {}
    return replace(meta_of(record), recorded_at=record.recorded_at, baseline_depth_um=ro.get("baseline_depth_um"))


def is_input_error(exc: BaseException) -> bool:
    """A failure the same bytes would meet again (the content, not the machine): no retry."""
    if isinstance(exc, ServiceError):
        return exc.status < 500
    return isinstance(exc, (DSPError, TwinError))


def analyse_record(monitor: Monitor, record_id: int) -> str:
    """The analysis job of a queued record; what it did: ``analysed``, or ``skipped`` (the record is
    gone, not queued, or another worker stored its analysis first)."""
    with monitor.sessions() as s:
        record = s.get(Record, record_id)
        if record is None or record.status != "queued":
            return "skipped"
        if _analysis(s, record_id) is not None:  # stored, and the status not yet: finish it
            s.execute(update(Record).where(Record.id == record_id).values(status="analysed", error=None))
            s.commit()
            return "skipped"
        asset = s.get(Asset, record.asset_id)
        baselines = asset_baselines(s, record.asset_id)
    meta = queued_meta(record)
    # a curve not yet built is built in the background, as in embedded mode: the record is analysed
    # without a depth meanwhile and re-estimated when its curve is ready
    twin = record_curve(monitor.builds, asset, meta)
    curve, key = twin.curve, twin.key
    # through the monitor's analysis processes, as in embedded mode: the memory ceiling
    # (GEARWATCH_ANALYSIS_MEMORY_BYTES) holds in a worker too, and a crash ends a pool process, not the worker
    with monitor.raw_file(record) as path:
        done = monitor.run_analysis(analysis_job(str(path), asset, meta, twin.ctx, monitor.settings, curve, key,
                                                 baselines, no_curve_reason=twin.reason, no_curve_code=twin.code))
    with monitor.sessions() as s:
        # the row lock orders two workers finishing the same record: the second sees it analysed
        record = s.scalar(select(Record).where(Record.id == record_id).with_for_update())
        if record is None or record.status != "queued":
            return "skipped"
        try:
            monitor.store_analysis(s, record, done, key, curve, meta.baseline_depth_um)
        except IntegrityError:  # another worker stored it (a redelivered or swept job)
            s.rollback()
            return "skipped"
        record.status, record.error = "analysed", None
        # as the analysis read the file: the channel roles the samples decided (the upload's check
        # read the headers alone)
        record.fs_hz, record.samples, record.channels = done.fs_hz, done.samples, done.channels
        record.read_options = {**(record.read_options or {}), "vibration": done.vibration, "tacho": done.tacho,
                               "reading": done.reading}
        s.commit()
    if meta.baseline_depth_um is not None and baselines:
        monitor.reestimate(record.asset_id, skip_record=record_id)  # the new baseline recalibrates the others
    return "analysed"


def note_failure(sessions: sessionmaker[Session], record_id: int, exc: BaseException, max_retries: int,
                 final: bool) -> bool:
    """Count a failed analysis of the record; True once it is ``failed`` (``final``, or its
    ``max_retries``-th failure), with ``error`` saying why."""
    error = str(exc) if is_input_error(exc) else f"{type(exc).__name__}: {exc}"
    with sessions() as s:
        record = s.scalar(select(Record).where(Record.id == record_id).with_for_update())
        if record is None or record.status != "queued":
            return True
        record.attempts += 1
        if final or record.attempts >= max_retries:
            record.status = "failed"
            record.error = (error if final else f"{record.attempts} attempts failed; the last: {error}")[:MAX_ERROR_CHARS]
        s.commit()
        return record.status == "failed"


# -- the sweeper and re-queueing -----------------------------------------------------------------------
def sweep(sessions: sessionmaker[Session], queue: Queue, older_than_s: float) -> int:
    """Put records ``queued`` for longer than ``older_than_s`` on the queue again (a broker that lost
    its queue loses no work); how many."""
    now = datetime.now(timezone.utc)
    cutoff = now - timedelta(seconds=older_than_s)
    with sessions() as s:
        ids = list(s.scalars(select(Record.id).where(Record.status == "queued",
                                                     or_(Record.queued_at < cutoff, Record.queued_at.is_(None)))
                             .order_by(Record.queued_at, Record.id).limit(SWEEP_BATCH)))
    sent = _enqueue_all(queue, ids)
    if sent:
        with sessions() as s:
            s.execute(update(Record).where(Record.id.in_(sent)).values(queued_at=now))
            s.commit()
        log.info("sweeper: %d queued record(s) put on the queue again", len(sent))
    return len(sent)


def requeue_failed(sessions: sessionmaker[Session], queue: Queue, asset_id: int | None = None) -> int:
    """Queue the ``failed`` records (of one asset) again with their attempts reset; how many."""
    now = datetime.now(timezone.utc)
    with sessions() as s:
        q = select(Record.id).where(Record.status == "failed")
        if asset_id is not None:
            get_or_404(s, Asset, asset_id)
            q = q.where(Record.asset_id == asset_id)
        ids = list(s.scalars(q.order_by(Record.id)))
        if ids:
            s.execute(update(Record).where(Record.id.in_(ids)).values(status="queued", error=None, attempts=0,
                                                                    queued_at=now))
            s.commit()
    _enqueue_all(queue, ids)  # those not sent stay queued for the sweeper
    return len(ids)


def _enqueue_all(queue: Queue, ids: list[int]) -> list[int]:
    sent: list[int] = []
    for record_id in ids:
        try:
            queue.enqueue(ANALYSE, record_id)
        except QueueError as exc:
            log.warning("%d record(s) not put on the queue: %s", len(ids) - len(sent), exc)
            break
        sent.append(record_id)
    return sent
