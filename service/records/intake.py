"""The record's way, from the upload request to the stored row; read in order, this module's
functions are its steps:

1. the staged upload (:meth:`Intake.upload`): the bytes hashed in the blob store's staging area,
   the form's bounds checked, bytes the asset already has answered as a duplicate;
2. the claim (:class:`UploadClaims`): the content hash claimed for the asset, so that of identical
   simultaneous uploads one analyses and the others wait for its record;
3. the read options (:func:`read_options`): how the reader takes the file;
4. the analysis job (:func:`analysis_job`): the analysis options, the twin curve at the record's
   operating point when it is built (never built here: while it is, the record is analysed without
   a depth, ``curve_building``, and the re-estimate after the build gives it one), run outside
   any transaction;
5. its calibration: the asset's baselines, each against the twin at its own speed, go with the job;
6. the row (:func:`record_row`): the record, its raw bytes committed (fsynced) as a
   content-addressed file first;
7. the store (:func:`store_analysis`): the record, its analysis, its stored view data, its baseline
   mark, its alarm steps, the metric rollups, the twin curve (if new) and the end of the claim,
   committed in one transaction.

A rejected upload leaves no row.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import datetime, timedelta, timezone
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, Baseline, Record, UploadClaim
from dsp.analysis import AnalysisOptions
from dsp.wear import TORQUE_UNCERTAINTY_PCT, CurveArrays

from service.alarms import store as alarm_store
from service.analysis.gearbox_description import train_options
from service.analysis.multi_sensor import channel_read_options, curve_of_sensors, first_channel_of, picked_channels
from service.analysis.pipeline import analysis_options
from service.analysis.tracking import RunPoint, loglik_of, tracked
from service.analysis.twin_views import TwinContext
from service.curves.keys import asset_context, asset_no_twin
from service.curves.builds import TwinBuilds
from service.curves.store import CurveStore
from service.errors import Conflict
from service.fleet.assets import asset_machine, asset_stage_index, nominal_operating_point, outside_operating_range
from service.ingest.blobs import BlobStore, Staged
from service.ingest.readers import ReadOptions
from service.records.analyse import AnalysisDone, AnalysisJob
from service.records.calibration import BaselineError, asset_baselines, baseline_curves, previous_run, reestimate
from service.records.derived import add_derived
from service.records.meta import UploadMeta, differs, stored_read_options
from service.records.rows import REPORTED_HARMONICS, analysis_of, analysis_row
from service.sensors import SensorChannel, sensor_channels
from service.settings import Settings
from service.storage import get_or_404

log = logging.getLogger("gearwatch.monitor")

#: An upload claim lasts this long unless its holder renews it (every third of it, while the
#: analysis runs): a killed process's claim is taken over by the next upload of the same bytes
#: within a minute.
CLAIM_LEASE_S = 60.0
#: How long an identical upload waits for the one analysing its bytes before it answers 409.
CLAIM_WAIT_S = 900.0


@dataclass(frozen=True, slots=True)
class Stored:
    """The answer to an upload: its record and analysis, and whether the asset had its bytes."""

    record: Record
    analysis: Analysis
    duplicate: bool
    #: of a duplicate, the fields given with it that differ from the stored record's (not applied:
    #: ``PATCH .../records/{id}`` changes them)
    differs: tuple[str, ...] = ()


class Intake:
    """The upload's way over one database and blob store, through the parts it is given: the
    curve store, the upload claims, the analysis runner (the monitor's process pool) and the alarm
    rules."""

    def __init__(self, settings: Settings, sessions: sessionmaker[Session], blobs: BlobStore, curves: CurveStore,
                 claims: UploadClaims, run_analysis: Callable[[AnalysisJob], AnalysisDone],
                 rules: alarm_store.RuleCache, builds: TwinBuilds) -> None:
        self.settings = settings
        self.sessions = sessions
        self.blobs = blobs
        self.curves = curves
        self.builds = builds
        self.claims = claims
        self.run_analysis = run_analysis
        self.rules = rules

    def upload(self, asset_id: int, upload: bytes | Staged, meta: UploadMeta) -> Stored:
        """Read, analyse and store one upload (bytes, or already staged by the route); see the
        module docstring for the order. A rejected upload leaves nothing behind."""
        staged = upload if isinstance(upload, Staged) else self.blobs.stage_bytes(upload, self.settings.max_upload_bytes)
        try:
            return self._upload(asset_id, staged, meta)
        finally:
            self.blobs.discard(staged)  # a no-op once committed (the file has moved)

    def _upload(self, asset_id: int, staged: Staged, meta: UploadMeta) -> Stored:
        """The form checked, a duplicate answered, else the claim taken and the upload analysed."""
        meta.check()
        digest = staged.digest
        with self.sessions() as s:
            asset = get_or_404(s, Asset, asset_id)
            if meta.torque_nm is not None:
                meta.check(nominal_operating_point(asset)[1])
            existing = s.scalar(select(Record).where(Record.asset_id == asset_id, Record.content_hash == digest))
            if existing is not None:
                return Stored(existing, analysis_of(s, existing.id), True, tuple(differs(existing, meta)))
        existing = self.claims.claim(asset_id, digest)
        if existing is not None:  # another upload of the same bytes stored them meanwhile
            with self.sessions() as s:
                return Stored(existing, analysis_of(s, existing.id), True, tuple(differs(existing, meta)))
        try:
            return self._analyse_and_store(asset_id, staged, meta)
        except BaseException:
            self.claims.release(asset_id, digest)
            raise

    def _analyse_and_store(self, asset_id: int, staged: Staged, meta: UploadMeta) -> Stored:
        """The analysis and the transaction of a claimed upload (which ends the claim)."""
        digest = staged.digest
        with self.sessions() as s:
            asset = get_or_404(s, Asset, asset_id)
            marks = asset_baselines(s, asset_id)
        # no twin, or outside the range: stored and measured without a curve (no depth); a curve
        # not built yet is built in the background, the record analysed without a depth meanwhile
        twin = record_curve(self.builds, asset, meta)
        job = analysis_job(str(staged.path), asset, meta, twin.ctx, self.settings, twin.curve, twin.key, marks,
                           no_curve_reason=twin.reason, no_curve_code=twin.code,
                           baseline_curves=baseline_curves(self.curves, asset, marks, twin.key, builds=self.builds))
        done = self.run_analysis(job)
        recorded_at = meta.recorded_at or datetime.now(timezone.utc)
        blob = self.blobs.commit(staged)
        with self.sessions() as s:
            record = record_row(asset_id, staged, blob, recorded_at, meta, done)
            s.add(record)
            try:
                s.flush()
            except IntegrityError:  # only when this claim expired and another upload took it over
                s.rollback()
                existing = s.scalar(select(Record).where(Record.asset_id == asset_id, Record.content_hash == digest))
                if existing is None:
                    raise
                self.claims.release(asset_id, digest)
                return Stored(existing, analysis_of(s, existing.id), True)
            row = store_analysis(s, record, done, twin.key, twin.curve, meta.baseline_depth_um, self.curves, self.rules)
            UploadClaims.end(s, asset_id, digest)
            s.commit()
            if twin.key is not None:
                self.curves.committed(twin.key)
            self.claims.forget(asset_id, digest)
            if meta.baseline_depth_um is not None and marks:
                # the new baseline recalibrates the others
                reestimate(self.sessions, self.curves, asset_id, skip_record=record.id, builds=self.builds)
            return Stored(record, row, False)


class UploadClaims:
    """The upload claims one process holds (``upload_claims`` rows, one per asset and content
    hash), their leases renewed by a thread of their own while the process runs."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions
        self._held: set[tuple[int, str]] = set()
        self._guard = threading.Lock()
        self._renewer: threading.Thread | None = None
        self._closed = threading.Event()

    def claim(self, asset_id: int, digest: str) -> Record | None:
        """Claim the analysis of ``digest`` for the asset: None once this upload holds the claim,
        else the record another upload of the same bytes stored while this one waited. A claim
        whose lease ran out (its holder was killed) is taken over."""
        deadline = time.monotonic() + CLAIM_WAIT_S
        poll = 0.02
        key = (UploadClaim.asset_id == asset_id, UploadClaim.content_hash == digest)
        while True:
            now = datetime.now(timezone.utc)
            until = now + timedelta(seconds=CLAIM_LEASE_S)
            with self.sessions() as s:
                s.add(UploadClaim(asset_id=asset_id, content_hash=digest, claimed_until=until))
                try:
                    s.commit()
                    claimed = True
                except IntegrityError:
                    s.rollback()
                    claimed = s.execute(update(UploadClaim).where(*key, UploadClaim.claimed_until < now)
                                        .values(claimed_until=until)).rowcount == 1
                    s.commit()
                    get_or_404(s, Asset, asset_id)  # (an asset deleted meanwhile fails the insert too)
                # the holder commits its record and ends its claim in one transaction: look after claiming
                existing = s.scalar(select(Record).where(Record.asset_id == asset_id, Record.content_hash == digest))
            if claimed and existing is not None:
                self.release(asset_id, digest, held=False)
            if existing is not None:
                return existing
            if claimed:
                with self._guard:
                    self._held.add((asset_id, digest))
                    if self._renewer is None:
                        self._renewer = threading.Thread(target=self._renew, name="gearwatch-claims", daemon=True)
                        self._renewer.start()
                return None
            if time.monotonic() > deadline:
                raise Conflict(f"the same bytes (SHA-256 {digest}) are being analysed for asset {asset_id} by another "
                               f"upload for over {CLAIM_WAIT_S:.0f} s; send the upload again later")
            time.sleep(poll)
            poll = min(2 * poll, 0.25)

    @staticmethod
    def end(s: Session, asset_id: int, digest: str) -> None:
        """End the claim in the transaction ``s`` (the one of its record, or a release)."""
        s.execute(delete(UploadClaim).where(UploadClaim.asset_id == asset_id, UploadClaim.content_hash == digest))

    def forget(self, asset_id: int, digest: str) -> None:
        """Stop renewing a claim that ended."""
        with self._guard:
            self._held.discard((asset_id, digest))

    def release(self, asset_id: int, digest: str, held: bool = True) -> None:
        """End a claim without a record (the upload was rejected or found its record)."""
        with self.sessions() as s:
            self.end(s, asset_id, digest)
            s.commit()
        if held:
            self.forget(asset_id, digest)

    def _renew(self) -> None:
        """Extend the lease of the claims this process holds, while it runs."""
        while not self._closed.wait(CLAIM_LEASE_S / 3):
            with self._guard:
                held = sorted(self._held)
            if not held:
                continue
            until = datetime.now(timezone.utc) + timedelta(seconds=CLAIM_LEASE_S)
            try:
                with self.sessions() as s:
                    for asset_id, digest in held:
                        s.execute(update(UploadClaim).where(UploadClaim.asset_id == asset_id,
                                                            UploadClaim.content_hash == digest)
                                  .values(claimed_until=until))
                    s.commit()
            except SQLAlchemyError as exc:  # the next round tries again; the lease has two more rounds
                log.warning("renewing %d upload claim(s) failed: %s", len(held), exc)

    def close(self) -> None:
        """Stop the renewals (the process stops: its claims' leases run out)."""
        self._closed.set()


def read_options(asset: Asset, meta: UploadMeta, settings: Settings) -> ReadOptions:
    """How the reader takes an upload's file: its form's rate and channels, the asset's sensor,
    the service's size and sample limits."""
    sensor = asset.sensor or {}
    return ReadOptions(fs_hz=meta.fs, vibration=_channel(meta.vibration_channel), force_fs=meta.force_fs,
                       tacho=_channel(meta.tacho_channel), unit=meta.unit, sensor_unit=sensor.get("unit"),
                       sensitivity_v_per_m_s2=sensor.get("sensitivity_v_per_m_s2"),
                       max_bytes=settings.max_upload_bytes, max_samples=settings.max_samples)


def _channel(value: str | None) -> int | str | None:
    """A channel of the form: its index when it is a number, else its name."""
    if value is None or value == "":
        return None
    return int(value) if value.strip().lstrip("-").isdigit() else value


def record_options(ctx: TwinContext | None, asset: Asset, meta: UploadMeta) -> AnalysisOptions:
    """The analysis options of an upload: the speed prior is the upload's speed_rpm (+- the default
    tolerance), else the asset's operating range where it sets one, else the asset's nominal
    operating point (+- the tolerance). ``ctx`` None: an asset without a twin, its train's orders."""
    rng = (asset.operating_range or {}).get("speed_rpm")
    if meta.speed_rpm is not None:
        nominal, window = meta.speed_rpm / 60, None
    else:  # the asset's nominal operating point (the context's, as `gearwatch analyze --preset` has it)
        nominal, window = None, None if not rng else (rng[0] / 60, rng[1] / 60)
    how = {"nominal_hz": nominal, "range_hz": window, "pulses_per_rev": meta.pulses_per_rev,
           "harmonics": REPORTED_HARMONICS, "thresholds_um": tuple(asset.thresholds_um)}
    if ctx is None:
        train = asset_machine(asset)  # a GearTrain: no twin context
        options = train_options(train, asset_stage_index(asset, train), **how)
    else:
        options = analysis_options(ctx, **how)
    return replace(options, torque_nm=meta.torque_nm,
                   torque_uncertainty_pct=meta.torque_uncertainty_pct or TORQUE_UNCERTAINTY_PCT)


@dataclass(frozen=True, slots=True)
class RecordCurve:
    """The twin side of a record's analysis: its context (None without a twin), the curve and its
    key when built, else why there is none and the reason code."""

    ctx: TwinContext | None
    curve: CurveArrays | None
    key: str | None
    reason: str | None
    code: str


def record_curve(builds: TwinBuilds, asset: Asset, meta: UploadMeta) -> RecordCurve:
    """The curve of a record at ``meta``'s operating point, the one way of uploads and queued jobs.
    Without a twin (the kinematics alone) or outside the asset's range there is no curve
    (``no_curve``, the reason saying why; the kinematics' reason first), and outside the range
    a baseline is refused (:class:`BaselineError`);
    else the curve when it is built, or none while it is (``curve_building``, its build
    requested) or after its build failed (``no_curve``, the failure quoted). A record never waits
    for a build."""
    outside = outside_operating_range(asset, meta.speed_rpm, meta.torque_nm)
    if outside is not None and meta.baseline_depth_um is not None:
        raise BaselineError(f"a calibration baseline needs a twin curve at its operating point: {outside}")
    no_twin = asset_no_twin(asset)
    if no_twin is not None:  # a baseline still serves the change and local-fault tests
        return RecordCurve(None, None, None, no_twin, "no_curve")
    ctx = asset_context(asset, meta.speed_rpm)
    if outside is not None:
        return RecordCurve(ctx, None, None, outside, "no_curve")
    got = builds.available(ctx)
    if got is not None:
        return RecordCurve(ctx, got[0], got[1], None, "no_curve")
    reason, code = builds.without_curve(asset, ctx, meta.speed_rpm)
    return RecordCurve(ctx, None, None, reason, code)


def analysis_job(path: str, asset: Asset, meta: UploadMeta, ctx: TwinContext | None, settings: Settings,
                 curve: CurveArrays | None, key: str | None, marks: list[tuple[float, dict[str, Any]]], *,
                 no_curve_reason: str | None, calibrate: bool = True,
                 baseline_curves: tuple[CurveArrays | None, ...] = (), no_curve_code: str = "no_curve") -> AnalysisJob:
    """The analysis job of the file at ``path`` (an upload's, or a stored record's raw file): read
    as :func:`read_options` says, analysed as :func:`record_options` says against ``curve`` (None
    outside the asset's range, ``no_curve_reason`` saying why) and calibrated from the baselines
    ``marks`` (each against its own ``baseline_curves``) unless ``calibrate`` is False; ``ctx`` None
    for an asset without a twin."""
    options = replace(record_options(ctx, asset, meta), state_min_probability=settings.state_min_probability)
    read = read_options(asset, meta, settings)
    sensors: tuple[SensorChannel, ...] = ()
    if (asset.sensor or {}).get("channels"):
        # the upload's vibration_channel picks one of the configured sensors; its curve is its position's
        sensors = tuple(picked_channels(sensor_channels(asset.sensor), _channel(meta.vibration_channel),
                                        "vibration_channel"))
        read = channel_read_options(read, sensors[0])
        if curve is not None:
            curve = curve_of_sensors(curve, sensors)
            baseline_curves = tuple(None if c is None else curve_of_sensors(c, sensors) for c in baseline_curves)
        marks = [(d, first_channel_of(m, sensors[0])) for d, m in marks]
    return AnalysisJob(path, meta, read, options, curve, key,
                       None if ctx is None else ctx.op.speed_rad_s / (2 * math.pi), marks, calibrate=calibrate,
                       no_curve_reason=no_curve_reason, baseline_curves=baseline_curves, no_curve_code=no_curve_code,
                       sensors=sensors)


def record_row(asset_id: int, staged: Staged, blob: str, recorded_at: datetime, meta: UploadMeta,
               done: AnalysisDone) -> Record:
    """The record of an analysed upload, its raw file committed at ``blob``: the form's fields, and
    how the file was read (to read it again)."""
    return Record(asset_id=asset_id, recorded_at=recorded_at, operating_hours=meta.operating_hours,
                  speed_rpm=meta.speed_rpm, torque_nm=meta.torque_nm,
                  torque_uncertainty_pct=meta.torque_uncertainty_pct, content_hash=staged.digest, blob=blob,
                  filename=meta.filename[:300], original_filename=meta.original_filename,
                  size_bytes=staged.size, fs_hz=done.fs_hz, samples=done.samples, channels=done.channels, context=meta.context,
                  read_options=stored_read_options(meta, done.vibration, done.tacho, done.reading))


def store_analysis(s: Session, record: Record, done: AnalysisDone, key: str | None, curve: CurveArrays | None,
                   baseline_depth_um: float | None, curves: CurveStore, rules: alarm_store.RuleCache) -> Analysis:
    """Add a stored record's analysis to the transaction ``s``: its row (the unique
    ``analyses.record_id`` fails the flush of a second one), its baseline mark, its alarm steps,
    its stored view data, the derived rollups and the twin curve if new (an upload's request,
    and a queue worker's job); the wear's tracked estimate over the asset's run of records."""
    payload = done.payload
    if curve is not None and (payload.get("wear") or {}).get("depth_um") is not None:
        run = previous_run(s, record) + [RunPoint(record.recorded_at, record.operating_hours, loglik_of(payload["wear"]))]
        payload = {**payload, "wear": {**payload["wear"], "tracked": tracked(run, curve)}}
    row = analysis_row(record, payload, done.measured, key, done.views)
    s.add(row)
    if baseline_depth_um is not None:
        s.add(Baseline(asset_id=record.asset_id, record_id=record.id, depth_um=baseline_depth_um))
    s.flush()
    alarm_store.on_analysis(s, record.asset_id, record, row, rules)  # before add_derived moves the latest pointer
    add_derived(s, row)
    if key is not None:
        curves.add(s, key, curve)
    return row
