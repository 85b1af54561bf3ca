"""Records and their analyses: upload, calibration baselines, re-estimation and re-analysis.

A :class:`Monitor` holds what the service needs to turn an upload into a stored, analysed record:
the settings, the session factory, the blob store, and one lock per twin curve so a curve is built
once even when many uploads for a new asset arrive together. The order of an upload is: claim its
content hash for the asset (``upload_claims``: of identical simultaneous uploads one analyses, the
others wait for its record and answer it as a duplicate), read, validate and analyse the bytes
(outside any transaction), write the raw bytes as a content-addressed file (fsynced), then commit
the record, its analysis, its stored view data, its baseline mark, the metric rollups, the twin
curve (if new) and the end of the claim in one transaction. A rejected upload leaves no row.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from functools import lru_cache
from datetime import datetime, timedelta, timezone
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Sequence, TypeVar

import numpy as np
from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from db.models import Analysis, Asset, AssetLatest, Baseline, DailyRollup, MetricRollup, Record, TwinCurveRow, UploadClaim
from dsp.analysis import AnalysisOptions, estimate_from_harmonics, measure, wear_dict
from dsp.errors import DSPError
from twin.curves import CurveSettings
from twin.errors import TwinError
from dsp.wear import TORQUE_UNCERTAINTY_PCT, BaselineHarmonics, Calibration, CurveArrays, calibrate
from twin.presets import preset as load_preset
from twin.spec import gearbox_from_dict

from service.alarms import store as alarm_store
from service.fleet import sparklines
from service.analysis.tracking import TRACK_WINDOW, RunPoint, loglik_of, profile_values, tracked
from service.fleet.assets import nominal_operating_point, operating_range_of, outside_operating_range
from service.fleet.trends import hour_of
from service.ingest.blobs import BlobGone, BlobStore, Staged, open_blob_store
from service.slots import Slots
from service.storage import get_or_404
from service.errors import Conflict, Forbidden, InvalidInput, NotFound, ServiceError, Unavailable
from service.ingest.readers import FS_BOUNDS_HZ, ReadOptions, RecordTooLarge, read_file
from service.analysis.baseline_data import baseline_data, keep_shaft_averages, local_fault_of
from service.analysis.pipeline import (
    ANALYSIS_DEPTHS_UM,
    ANALYSIS_HARMONICS,
    analysis_curve,
    analysis_options,
    analysis_payload,
    curve_from_bytes,
    curve_key,
    curve_to_bytes,
)
from service.settings import Settings
from service.analysis.twin_views import TwinContext, context_for
from service.analysis.views import put_view, view_bytes

log = logging.getLogger("gearwatch.monitor")
T = TypeVar("T")

try:
    CODE_VERSION = version("gearwatch")
except PackageNotFoundError:  # running from a source tree that is not installed
    CODE_VERSION = "0.0.0+source"

#: Operating points of uploads are snapped to these relative steps of the asset's nominal one, so a
#: twin curve serves every record near it (the analysis warns beyond 2 % speed mismatch anyway).
SPEED_GRID = 0.01
#: The lowest torque of an asset's curve, as a factor on the nominal.
MIN_TORQUE_FACTOR = 0.25
REPORTED_HARMONICS = 4
#: Twin curves a monitor holds in memory (about 60 kB each); the database holds them all.
CURVES_HELD = 64
HARMONIC_METRICS = tuple(f"h{k}" for k in range(1, REPORTED_HARMONICS + 1))
OUT_OF_MEMORY = ("the analysis of this record needs more memory than an analysis process may use "
                 "(GEARWATCH_ANALYSIS_MEMORY_BYTES); nothing was stored: send a shorter record")
#: What a refused curve build tells the client to wait (a build takes ~12 s on one core).
CURVE_BUILD_RETRY_S = 15
#: How often a background job (re-estimate, re-analysis) looks for a free curve-build slot.
CURVE_BUILD_POLL_S = 0.5


def no_curve_wear(reason: str) -> dict[str, Any]:
    """The ``wear`` of an analysis at an operating point outside the asset's range: no twin curve
    was built for it, so there is no depth (the record is stored and measured all the same)."""
    return {"depth_um": None, "state": "no_model", "reason_code": "no_curve", "reason": reason}
#: An upload claim lasts this long unless its holder renews it (every third of it, while the
#: analysis runs): a killed process's claim is taken over by the next upload of the same bytes
#: within a minute.
CLAIM_LEASE_S = 60.0
#: Seconds a running analysis has to finish when the service stops, before its process is ended.
POOL_STOP_S = 10.0
#: How long an identical upload waits for the one analysing its bytes before it answers 409.
CLAIM_WAIT_S = 900.0


class BaselineError(InvalidInput):
    """A baseline that cannot calibrate the asset."""


#: Bounds of the upload's form fields, inclusive: (low, high, unit); outside them the value is not a
#: physical one for a gearbox record (the README's table of upload fields lists them).
FIELD_BOUNDS: dict[str, tuple[float, float, str]] = {
    "fs": (FS_BOUNDS_HZ[0], FS_BOUNDS_HZ[1], "Hz"),
    "speed_rpm": (1.0, 1e5, "rpm"),
    "torque_nm": (0.0, 1e7, "N m"),
    "torque_uncertainty_pct": (0.1, 99.0, "%"),
    "operating_hours": (0.0, 1e6, "h"),
    "baseline_depth_um": (0.0, 1e3, "um"),
    "pulses_per_rev": (1, 10_000, "pulses"),
}
#: A torque this many times above or below the asset's nominal one is not its load.
TORQUE_FACTOR = 10.0
#: Record times taken: the epoch (before it no digital record) to 2200 (times stay representable
#: in every time zone and bucket arithmetic).
RECORDED_AT_BOUNDS = (datetime(1970, 1, 1, tzinfo=timezone.utc), datetime(2200, 1, 1, tzinfo=timezone.utc))


def check_bounds(name: str, value: float | None) -> None:
    """422 naming ``name`` and its bound when ``value`` (given) is not finite or outside
    :data:`FIELD_BOUNDS`."""
    if value is None:
        return
    lo, hi, unit = FIELD_BOUNDS[name]
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InvalidInput(f"{name}={value!r} is outside its bounds: {name} must be a number from {lo:g} to {hi:g} "
                           f"{unit}")


@dataclass(frozen=True, slots=True)
class UploadMeta:
    """The form fields of an upload (``None``: not given)."""

    recorded_at: datetime | None = None
    operating_hours: float | None = None
    speed_rpm: float | None = None
    torque_nm: float | None = None
    torque_uncertainty_pct: float | None = None
    baseline_depth_um: float | None = None
    fs: float | None = None
    vibration_channel: str | None = None
    tacho_channel: str | None = None
    pulses_per_rev: int = 1
    unit: str | None = None
    force_fs: bool = False
    filename: str = "upload"
    original_filename: str | None = None

    def check(self, nominal_torque_nm: float | None = None) -> None:
        """The bounds of every field (:data:`FIELD_BOUNDS`; the torque also within
        :data:`TORQUE_FACTOR` of the asset's nominal one, when given)."""
        for name in ("operating_hours", "speed_rpm", "torque_nm", "torque_uncertainty_pct", "baseline_depth_um", "fs",
                     "pulses_per_rev"):
            check_bounds(name, getattr(self, name))
        if self.torque_nm is not None and nominal_torque_nm is not None and nominal_torque_nm > 0:
            lo, hi = nominal_torque_nm / TORQUE_FACTOR, nominal_torque_nm * TORQUE_FACTOR
            if not lo <= self.torque_nm <= hi:
                raise InvalidInput(f"torque_nm={self.torque_nm!r} is outside its bounds: within {TORQUE_FACTOR:g}x of "
                                   f"the asset's nominal {nominal_torque_nm:.6g} N m, from {lo:.6g} to {hi:.6g} N m")
        lo_t, hi_t = RECORDED_AT_BOUNDS
        if self.recorded_at is not None and not lo_t <= self.recorded_at < hi_t:
            raise InvalidInput(f"recorded_at={self.recorded_at.isoformat()!r} is outside its bounds: from "
                               f"{lo_t.isoformat()} to before {hi_t.isoformat()}")


def meta_of(record: Record) -> UploadMeta:
    """The reading options a stored record was uploaded with (to read its raw file again)."""
    ro = record.read_options or {}
    return UploadMeta(fs=ro.get("fs"), vibration_channel=ro.get("vibration_channel"),
                      tacho_channel=ro.get("tacho_channel"), pulses_per_rev=ro.get("pulses_per_rev") or 1,
                      speed_rpm=record.speed_rpm, torque_nm=record.torque_nm,
                      torque_uncertainty_pct=record.torque_uncertainty_pct, filename=record.filename)


@dataclass(frozen=True, slots=True)
class Stored:
    record: Record
    analysis: Analysis
    duplicate: bool


def _channel(value: str | None) -> int | str | None:
    if value is None or value == "":
        return None
    return int(value) if value.strip().lstrip("-").isdigit() else value


def metrics_of(payload: dict[str, Any]) -> dict[str, list[float]]:
    """Trend metrics of an analysis: name -> [value, lo, hi] (lo = hi = value without an interval)."""
    out: dict[str, list[float]] = {}
    wear = payload.get("wear")
    if wear and wear.get("depth_um") is not None:  # no depth, no point in the trends and rollups
        out["wear_depth_um"] = [wear["depth_um"], wear["ci95_um"][0], wear["ci95_um"][1]]
        t = wear.get("tracked")
        if t:
            out["wear_depth_tracked_um"] = [t["depth_um"], t["ci95_um"][0], t["ci95_um"][1]]
    for name, v in (payload.get("indicators") or {}).items():
        if v is not None and math.isfinite(v):
            out[name] = [v, v, v]
    for h in payload.get("harmonics") or []:
        if 1 <= h["k"] <= REPORTED_HARMONICS:
            out[f"h{h['k']}"] = [h["amplitude"]] * 3
    v = (payload.get("vibration_level") or {}).get("velocity_rms_mm_s")
    if v is not None:
        out["velocity_rms_mm_s"] = [v, v, v]
    return out


def asset_context(asset: Asset, speed_rpm: float | None = None) -> TwinContext:
    """The twin context of an asset, at its nominal speed or near the given one (snapped to the
    speed grid), over the torques of its operating range (the curve's torque axis: a record's torque
    is a prior of the fit, not a curve of its own)."""
    box = load_preset(asset.preset) if asset.preset else gearbox_from_dict(asset.gearbox or {})
    nominal = context_for(box, asset.preset or asset.name, asset.stage)
    speed = None
    if speed_rpm is not None:
        steps = round((speed_rpm / nominal.op.speed_rpm - 1) / SPEED_GRID)
        speed = None if steps == 0 else nominal.op.speed_rpm * (1 + SPEED_GRID * steps)
        if speed is not None and abs(speed / speed_rpm - 1) > SPEED_GRID:
            # far below the nominal the grid's steps are coarse against the speed (1 rpm snapped to 0)
            speed = float(f"{speed_rpm:.3g}")
    ctx = nominal if speed is None else context_for(box, asset.preset or asset.name, asset.stage, speed_rpm=speed)
    return replace(ctx, torque_range_nm=curve_torque_range(asset, ctx.op.torque_nm))


def curve_torque_range(asset: Asset, nominal_torque_nm: float) -> tuple[float, float]:
    """The torque axis of the asset's curves: its operating range's torques, at least
    ``MIN_TORQUE_FACTOR`` x the nominal (the twin has no meaning near zero load) and at least
    +-5 % wide around the nominal."""
    lo, hi = operating_range_of(asset)["torque_nm"]
    lo = max(lo, nominal_torque_nm * MIN_TORQUE_FACTOR)
    return min(lo, nominal_torque_nm / 1.05), max(hi, nominal_torque_nm * 1.05, lo * 1.1)


class Monitor:
    """The service's record and analysis logic over one database and data directory."""

    def __init__(self, settings: Settings, sessions: sessionmaker[Session]) -> None:
        self.settings = settings
        self.sessions = sessions
        self.blobs: BlobStore = open_blob_store(settings)
        self._curve_locks: defaultdict[str, threading.Lock] = defaultdict(threading.Lock)
        self._curves: dict[str, CurveArrays] = {}
        self._locks_guard = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._pool_guard = threading.Lock()
        locks = settings.data_dir / "locks"
        #: curve builds at once, shared with every process over this data directory
        self.curve_builds = Slots(locks / "curve-builds", settings.max_curve_builds)
        #: uploads at once per API key (the group), likewise shared
        self.upload_slots = Slots(locks / "uploads", settings.max_uploads_per_key)
        self._stored_curves: set[str] = set()  # keys known to be in the database
        self._held: set[tuple[int, str]] = set()  # upload claims this monitor holds
        self._background: set[str] = set()  # keys of the builds running in this monitor's threads
        self._claims_guard = threading.Lock()
        self._renewer: threading.Thread | None = None
        self._closed = threading.Event()
        #: the alarm rules between uploads (checked against the database's on each)
        self.rules = alarm_store.RuleCache()

    def run_analysis(self, job: AnalysisJob) -> AnalysisDone:
        """Run an analysis in the process pool (``analysis_workers`` > 0: the analysis is CPU-bound
        Python and numpy, so processes use every core where threads share one interpreter lock), or
        in the calling thread."""
        if self.settings.analysis_workers <= 0:
            try:
                return run_job(job)
            except MemoryError:
                raise RecordTooLarge(OUT_OF_MEMORY) from None
        with self._pool_guard:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(max_workers=self.settings.analysis_workers,
                                                 mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=init_analysis_process,
                                                 initargs=(self.settings.analysis_memory_bytes,))
            pool = self._pool
        try:
            out = pool.submit(run_job_in_worker, job).result()
        except BrokenProcessPool:
            # a process died (killed, or a library that aborts where it cannot allocate): the next
            # job gets a new pool; this one is refused, as a record too large for the ceiling
            with self._pool_guard:
                if self._pool is pool:
                    self._pool = None
            pool.shutdown(wait=False, cancel_futures=True)
            raise RecordTooLarge(f"the analysis process ended while analysing this record (most likely at its "
                                 f"memory ceiling, GEARWATCH_ANALYSIS_MEMORY_BYTES="
                                 f"{self.settings.analysis_memory_bytes}); nothing was stored") from None
        if isinstance(out, JobFailed):
            raise out.exception()
        return out

    def close(self) -> None:
        """Stop the analysis processes with the server (issue 20, item 13): queued jobs are
        cancelled, running ones get ``POOL_STOP_S`` to finish, then their processes are ended; and
        the multiprocessing resource tracker the spawned pool started is stopped too."""
        self._closed.set()
        with self._pool_guard:
            pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + POOL_STOP_S
        for p in processes:
            p.join(timeout=max(deadline - time.monotonic(), 0.0))
            if p.is_alive():
                p.terminate()
                p.join(timeout=5.0)
        # the executor's own thread releases its queues' semaphores (through the tracker) as it ends:
        # stopping the tracker before that would start a new one for the releases
        pool.shutdown(wait=True)
        if not multiprocessing.active_children():  # no other pool of this process still needs it
            from multiprocessing import resource_tracker

            resource_tracker._resource_tracker._stop()  # the stdlib's own exit hook, run now: no orphan

    # -- twin curves -------------------------------------------------------------------------------
    def curve(self, ctx: TwinContext, store: bool = True, *, may_build: bool = True,
              wait: bool = False) -> tuple[CurveArrays, str]:
        """The analysis curve of ``ctx``: held, from the database, else built once; a built one is
        stored in the database unless ``store`` is False (an upload stores it in the transaction
        of its record, so that a rejected upload leaves no row).

        ``may_build=False``: :class:`Forbidden` instead of a build (a read key's request). A build
        takes one of the ``GEARWATCH_MAX_CURVE_BUILDS`` slots: none free, :class:`Unavailable` (503
        with Retry-After), or with ``wait`` (background jobs) the call waits for one."""
        key = curve_key_of(ctx)
        curve = self._curves.get(key)  # the key hashes every input, so a held curve is never stale
        if curve is None:
            with self._locks_guard:
                lock = self._curve_locks[key]
            with lock:
                curve = self._curves.get(key) or self._load_or_build(ctx, key, may_build, wait)
                self._curves[key] = curve
                while len(self._curves) > CURVES_HELD:
                    self._curves.pop(next(iter(self._curves)))  # the oldest
        if store and key not in self._stored_curves:
            with self.sessions() as s:
                self._store_curve(s, key, curve)
                s.commit()
            self._stored_curves.add(key)
        return curve, key

    def keep_curve(self, key: str, curve: CurveArrays) -> tuple[CurveArrays, str]:
        """Hold and store a curve built elsewhere (a heavy request's process)."""
        self._curves[key] = curve
        while len(self._curves) > CURVES_HELD:
            self._curves.pop(next(iter(self._curves)))  # the oldest
        if key not in self._stored_curves:
            with self.sessions() as s:
                self._store_curve(s, key, curve)
                s.commit()
            self._stored_curves.add(key)
        return curve, key

    def _load_or_build(self, ctx: TwinContext, key: str, may_build: bool, wait: bool) -> CurveArrays:
        """From the database, else built (not stored: see :meth:`curve`)."""
        with self.sessions() as s:
            row = s.scalar(select(TwinCurveRow).where(TwinCurveRow.key == key))
            if row is not None:
                try:
                    curve = curve_from_bytes(row.arrays, key)
                except (ValueError, KeyError, OSError):
                    s.delete(row)  # damaged: rebuilt below
                    s.commit()
                else:
                    self._stored_curves.add(key)
                    return curve
        if not may_build:
            raise Forbidden(f"the twin curve at speed_rpm={ctx.op.speed_rpm:g}, torque_nm={ctx.op.torque_nm:g} is not "
                            "built yet, and building one needs scope 'write'")
        return self.in_build_slot(lambda: analysis_curve(ctx, self.settings.cache_dir)[0], wait=wait)

    def in_build_slot(self, build: Callable[[], T], *, wait: bool) -> T:
        """``build()`` holding one of the ``GEARWATCH_MAX_CURVE_BUILDS`` slots (twin curves, wear-rate
        tables: the same CPU); none free, :class:`Unavailable`, or with ``wait`` the call waits for one."""
        while True:
            with self.curve_builds.hold() as slot:
                if slot is not None:
                    return build()
            if not wait:
                raise Unavailable(f"{self.settings.max_curve_builds} twin curves are being built "
                                  "(GEARWATCH_MAX_CURVE_BUILDS); try again shortly", CURVE_BUILD_RETRY_S)
            time.sleep(CURVE_BUILD_POLL_S)

    def build_in_background(self, key: str, build: Callable[[], object]) -> None:
        """Run ``build`` in a thread of its own in a build slot (:meth:`in_build_slot`, waiting),
        unless this monitor builds ``key`` already. A failure is logged; the next call starts another.
        Two processes asked at once may both build: the store keeps one, nothing is wrong."""
        with self._locks_guard:
            if key in self._background:
                return
            self._background.add(key)

        def run() -> None:
            try:
                self.in_build_slot(build, wait=True)
            except Exception:
                log.exception("the background build %s failed", key)
            finally:
                with self._locks_guard:
                    self._background.discard(key)

        threading.Thread(target=run, name=f"gearwatch-build-{key[:12]}", daemon=True).start()

    @staticmethod
    def _store_curve(s: Session, key: str, curve: CurveArrays) -> None:
        """Add the curve's row unless it is there (another process may have stored it first: same
        inputs, same curve)."""
        s.execute(_upserts(s.get_bind().dialect.name)[TwinCurveRow], {"key": key, "arrays": curve_to_bytes(curve, key),
                                                                      "created_at": datetime.now(timezone.utc)})

    # -- calibration -------------------------------------------------------------------------------
    def _baselines(self, s: Session, asset_id: int) -> list[tuple[float, dict[str, Any]]]:
        """(depth, measurement) of the asset's baselines, each measurement with its record's given
        torque and speed (``torque_nm``, ``speed_rpm``, None when not given): a baseline is
        calibrated at its own operating point."""
        rows = s.execute(select(Baseline.depth_um, Analysis.measured, Record.torque_nm, Record.speed_rpm)
                         .join(Analysis, Analysis.record_id == Baseline.record_id)
                         .join(Record, Record.id == Baseline.record_id)
                         .where(Baseline.asset_id == asset_id).order_by(Baseline.id)).all()
        return [(d, {**m, "torque_nm": t, "speed_rpm": n}) for d, m, t, n in rows if m and m.get("amplitude")]

    def _baseline_curves(self, asset: Asset, baselines: list[tuple[float, dict[str, Any]]], key: str | None,
                         **how: bool) -> tuple[CurveArrays | None, ...]:
        """Each baseline's twin at its own given speed, None where that is the curve ``key`` (the
        record's); ``how``: :meth:`curve`'s ``store`` and ``wait``."""
        out: list[CurveArrays | None] = []
        for _, m in baselines:
            ctx = asset_context(asset, m.get("speed_rpm"))
            out.append(None if key is None or curve_key_of(ctx) == key else self.curve(ctx, **how)[0])
        return tuple(out)

    # -- upload ------------------------------------------------------------------------------------
    def read_options(self, asset: Asset, meta: UploadMeta) -> ReadOptions:
        sensor = asset.sensor or {}
        return ReadOptions(fs_hz=meta.fs, vibration=_channel(meta.vibration_channel), force_fs=meta.force_fs,
                           tacho=_channel(meta.tacho_channel), unit=meta.unit or sensor.get("unit"),
                           sensitivity_v_per_m_s2=sensor.get("sensitivity_v_per_m_s2"),
                           max_bytes=self.settings.max_upload_bytes, max_samples=self.settings.max_samples)

    def upload(self, asset_id: int, upload: bytes | Staged, meta: UploadMeta) -> Stored:
        """Read, analyse and store one upload (bytes, or already staged by the route); see the
        module docstring for the order. A rejected upload leaves nothing behind."""
        staged = upload if isinstance(upload, Staged) else self.blobs.stage_bytes(upload, self.settings.max_upload_bytes)
        try:
            return self._upload(asset_id, staged, meta)
        finally:
            self.blobs.discard(staged)  # a no-op once committed (the file has moved)

    def _upload(self, asset_id: int, staged: Staged, meta: UploadMeta) -> Stored:
        meta.check()
        digest = staged.digest
        with self.sessions() as s:
            asset = get_or_404(s, Asset, asset_id)
            if meta.torque_nm is not None:
                meta.check(nominal_operating_point(asset)[1])
            existing = s.scalar(select(Record).where(Record.asset_id == asset_id, Record.content_hash == digest))
            if existing is not None:
                return Stored(existing, self._analysis_of(s, existing.id), True)
        existing = self._claim(asset_id, digest)
        if existing is not None:  # another upload of the same bytes stored them meanwhile
            with self.sessions() as s:
                return Stored(existing, self._analysis_of(s, existing.id), True)
        try:
            return self._analyse_and_store(asset_id, staged, meta)
        except BaseException:
            self._release(asset_id, digest)
            raise

    def _analyse_and_store(self, asset_id: int, staged: Staged, meta: UploadMeta) -> Stored:
        """The analysis and the transaction of a claimed upload (which ends the claim)."""
        digest = staged.digest
        with self.sessions() as s:
            asset = get_or_404(s, Asset, asset_id)
            baselines = self._baselines(s, asset_id)
        ctx = asset_context(asset, meta.speed_rpm)
        outside = outside_operating_range(asset, meta.speed_rpm, meta.torque_nm)
        if outside is not None and meta.baseline_depth_um is not None:
            raise BaselineError(f"a calibration baseline needs a twin curve at its operating point: {outside}")
        # outside the range: stored and measured without a curve build (no depth)
        curve, key = (None, None) if outside is not None else self.curve(ctx, store=False)
        job = AnalysisJob(str(staged.path), meta, self.read_options(asset, meta),
                          record_options(ctx, asset, meta), curve, key,
                          ctx.op.speed_rad_s / (2 * math.pi), baselines, no_curve_reason=outside,
                          baseline_curves=self._baseline_curves(asset, baselines, key, store=False))
        done = self.run_analysis(job)
        payload, measured = done.payload, done.measured
        recorded_at = meta.recorded_at or datetime.now(timezone.utc)
        rel = self.blobs.commit(staged)
        with self.sessions() as s:
            record = Record(asset_id=asset_id, recorded_at=recorded_at, operating_hours=meta.operating_hours,
                            speed_rpm=meta.speed_rpm, torque_nm=meta.torque_nm,
                            torque_uncertainty_pct=meta.torque_uncertainty_pct, content_hash=digest, blob=rel,
                            filename=meta.filename[:300], original_filename=meta.original_filename,
                            size_bytes=staged.size, fs_hz=done.fs_hz,
                            samples=done.samples, channels=done.channels,
                            read_options={"fs": meta.fs, "vibration_channel": meta.vibration_channel,
                                          "tacho_channel": meta.tacho_channel, "pulses_per_rev": meta.pulses_per_rev,
                                          "vibration": done.vibration, "tacho": done.tacho})
            s.add(record)
            try:
                s.flush()
            except IntegrityError:  # only when this claim expired and another upload took it over
                s.rollback()
                existing = s.scalar(select(Record).where(Record.asset_id == asset_id, Record.content_hash == digest))
                if existing is None:
                    raise
                self._release(asset_id, digest)
                return Stored(existing, self._analysis_of(s, existing.id), True)
            row = self.store_analysis(s, record, done, key, curve, meta.baseline_depth_um)
            s.execute(delete(UploadClaim).where(UploadClaim.asset_id == asset_id, UploadClaim.content_hash == digest))
            s.commit()
            if key is not None:
                self._stored_curves.add(key)
            with self._claims_guard:
                self._held.discard((asset_id, digest))
            if meta.baseline_depth_um is not None and baselines:
                self.reestimate(asset_id, skip_record=record.id)  # the new baseline recalibrates the others
            return Stored(record, row, False)

    def store_analysis(self, s: Session, record: Record, done: AnalysisDone, key: str | None,
                       curve: CurveArrays | None, baseline_depth_um: float | None) -> Analysis:
        """Add a stored record's analysis to the transaction ``s``: its row (the unique
        ``analyses.record_id`` fails the flush of a second one), its baseline mark, its alarm steps,
        its stored view data, the derived rollups and the twin curve if new (an upload's request,
        and a queue worker's job); the wear's tracked estimate over the asset's run of records."""
        payload = done.payload
        if curve is not None and (payload.get("wear") or {}).get("depth_um") is not None:
            run = previous_run(s, record) + [RunPoint(record.recorded_at, record.operating_hours, loglik_of(payload["wear"]))]
            payload = {**payload, "wear": {**payload["wear"], "tracked": tracked(run, curve)}}
        row = analysis_row(record, payload, done.measured, key)
        s.add(row)
        if baseline_depth_um is not None:
            s.add(Baseline(asset_id=record.asset_id, record_id=record.id, depth_um=baseline_depth_um))
        s.flush()
        alarm_store.on_analysis(s, record.asset_id, record, row, self.rules)  # before add_derived moves the latest pointer
        put_view(s, record.id, done.views, CODE_VERSION)
        add_derived(s, row)
        if key is not None and key not in self._stored_curves:
            self._store_curve(s, key, curve)
        return row

    # -- upload claims -----------------------------------------------------------------------------
    def _claim(self, asset_id: int, digest: str) -> Record | None:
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
                self._release(asset_id, digest, held=False)
            if existing is not None:
                return existing
            if claimed:
                with self._claims_guard:
                    self._held.add((asset_id, digest))
                    if self._renewer is None:
                        self._renewer = threading.Thread(target=self._renew_claims, name="gearwatch-claims",
                                                         daemon=True)
                        self._renewer.start()
                return None
            if time.monotonic() > deadline:
                raise Conflict(f"the same bytes (SHA-256 {digest}) are being analysed for asset {asset_id} by another "
                               f"upload for over {CLAIM_WAIT_S:.0f} s; send the upload again later")
            time.sleep(poll)
            poll = min(2 * poll, 0.25)

    def _release(self, asset_id: int, digest: str, held: bool = True) -> None:
        """End a claim without a record (the upload was rejected or found its record)."""
        with self.sessions() as s:
            s.execute(delete(UploadClaim).where(UploadClaim.asset_id == asset_id, UploadClaim.content_hash == digest))
            s.commit()
        if held:
            with self._claims_guard:
                self._held.discard((asset_id, digest))

    def _renew_claims(self) -> None:
        """Extend the lease of the claims this monitor holds, while it runs."""
        while not self._closed.wait(CLAIM_LEASE_S / 3):
            with self._claims_guard:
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

    @staticmethod
    def _analysis_of(s: Session, record_id: int) -> Analysis:
        row = s.scalar(select(Analysis).where(Analysis.record_id == record_id))
        if row is None:
            raise NotFound(f"record {record_id} has no analysis; run `gearwatch reanalyze`")
        return row

    # -- baselines and recalibration ---------------------------------------------------------------
    def set_baseline(self, asset_id: int, record_id: int, depth_um: float) -> int:
        """Mark a record as a baseline at ``depth_um`` and re-estimate the asset's wear."""
        if not (math.isfinite(depth_um) and depth_um >= 0):
            raise ServiceError(f"depth_um={depth_um!r} must be a number >= 0")
        with self.sessions() as s:
            record = s.get(Record, record_id)
            if record is None or record.asset_id != asset_id:
                raise NotFound(f"asset {asset_id} has no record {record_id}")
            analysis = self._analysis_of(s, record_id)
            if not (analysis.measured or {}).get("mesh_found"):
                raise BaselineError(f"record {record_id} shows no gear mesh, so it cannot be a calibration baseline")
            outside = outside_operating_range(s.get(Asset, asset_id), record.speed_rpm, record.torque_nm)
            if outside is not None:
                raise BaselineError(f"a calibration baseline needs a twin curve at its operating point: {outside}")
            others = {round(d, 9) for d, _ in self._baselines(s, asset_id)}
            if others and others != {round(depth_um, 9)}:
                raise BaselineError(f"the asset's baselines are at {sorted(others)} um, not {depth_um} um: an asset "
                                    "is calibrated at one known wear state; clear the baselines first")
            row = s.scalar(select(Baseline).where(Baseline.record_id == record_id))
            if row is None:
                s.add(Baseline(asset_id=asset_id, record_id=record_id, depth_um=depth_um))
            else:
                row.depth_um = depth_um
            s.commit()
        return self.reestimate(asset_id)

    def clear_baselines(self, asset_id: int) -> int:
        with self.sessions() as s:
            get_or_404(s, Asset, asset_id)
            s.execute(delete(Baseline).where(Baseline.asset_id == asset_id))
            s.commit()
        return self.reestimate(asset_id)

    def reestimate(self, asset_id: int, skip_record: int | None = None, cause: str = "recalibration") -> int:
        """Re-estimate the wear of every analysis of the asset from its stored harmonics (after a
        change of the baselines) and re-evaluate its alarms (``cause`` on what that changes);
        returns how many analyses changed."""
        with self.sessions() as s:
            asset = s.get(Asset, asset_id)
            baselines = self._baselines(s, asset_id)
            rows = s.scalars(select(Analysis).where(Analysis.asset_id == asset_id)).all()
            changed = 0
            curves: dict[float | None, tuple[CurveArrays, str, Calibration | None]] = {}
            records = {r.id: r for r in s.scalars(select(Record).where(Record.asset_id == asset_id))}
            for row in rows:
                if row.record_id == skip_record or not row.measured or not row.measured.get("amplitude"):
                    continue
                rec = records[row.record_id]
                outside = outside_operating_range(asset, rec.speed_rpm, rec.torque_nm)
                if outside is not None:  # the range may have changed since the analysis
                    _fill(row, {**row.payload, "wear": no_curve_wear(outside), "curve": None}, row.measured, None)
                    changed += 1
                    continue
                if rec.speed_rpm not in curves:
                    ctx = asset_context(asset, rec.speed_rpm)
                    curve, key = self.curve(ctx, wait=True)
                    curves[rec.speed_rpm] = (curve, key, calibration_of(
                        baselines, curve, ctx.pair.driver.teeth, self._baseline_curves(asset, baselines, key, wait=True)))
                curve, key, calibration = curves[rec.speed_rpm]
                payload = reestimated(row.payload, row.measured, curve, calibration, asset, rec.torque_nm,
                                      rec.torque_uncertainty_pct or TORQUE_UNCERTAINTY_PCT)
                payload["curve"] = {"input_hash": key}
                _fill(row, payload, row.measured, key)
                changed += 1
            retrack(rows, records, curves)
            s.flush()
            rebuild_derived(s, asset_id)
            alarm_store.reevaluate(s, asset_id, cause)
            s.commit()
        return changed

    # -- raw files ---------------------------------------------------------------------------------
    @contextmanager
    def raw_file(self, record: Record) -> Iterator[Path]:
        """The record's raw file as a local path while the block runs (:meth:`BlobStore.local`);
        :class:`RawExpired` once retention removed it, :class:`BlobGone` when it is missing."""
        check_raw(record)
        with self.blobs.local(record.blob) as path:
            yield path

    # -- re-analysis -------------------------------------------------------------------------------
    def reanalyze(self, asset_id: int | None = None, progress: Callable[[int, int], None] | None = None) -> Reanalysed:
        """Analyse stored records again from their raw files (after a code or curve change), their
        stored view data with them; a record whose raw file is gone keeps what it has."""
        with self.sessions() as s:
            q = select(Record.id, Record.asset_id).order_by(Record.asset_id, Record.recorded_at)
            if asset_id is not None:
                get_or_404(s, Asset, asset_id)
                q = q.where(Record.asset_id == asset_id)
            todo = s.execute(q).all()
        assets = sorted({a for _, a in todo})
        # baselines first, so the records after them are calibrated with the new measurement
        done = missing = 0
        for aid in assets:
            with self.sessions() as s:
                asset = s.get(Asset, aid)
                base_ids = set(s.scalars(select(Baseline.record_id).where(Baseline.asset_id == aid)))
                recs = s.scalars(select(Record).where(Record.asset_id == aid)).all()
                for record in sorted(recs, key=lambda r: (r.id not in base_ids, r.recorded_at)):
                    try:
                        self._reanalyze_one(s, asset, record)
                    except BlobGone as exc:
                        log.warning("record %d not re-analysed: %s", record.id, exc)
                        missing += 1
                    done += 1
                    if progress is not None:
                        progress(done, len(todo))
                s.commit()
            self.reestimate(aid, cause="reanalysis")
        return Reanalysed(done - missing, missing)

    def _reanalyze_one(self, s: Session, asset: Asset, record: Record) -> None:
        meta = meta_of(record)
        ctx = asset_context(asset, record.speed_rpm)
        outside = outside_operating_range(asset, record.speed_rpm, record.torque_nm)
        curve, key = (None, None) if outside is not None else self.curve(ctx, wait=True)
        # uncalibrated here; the asset's reestimate() after all its records applies the baselines
        with self.raw_file(record) as path:
            done = self.run_analysis(AnalysisJob(str(path), meta, self.read_options(asset, meta),
                                                 record_options(ctx, asset, meta), curve, key,
                                                 ctx.op.speed_rad_s / (2 * math.pi), [], calibrate=False,
                                                 no_curve_reason=outside))
        row = s.scalar(select(Analysis).where(Analysis.record_id == record.id))
        if row is None:
            row = Analysis(record_id=record.id, asset_id=asset.id, recorded_at=record.recorded_at)
            s.add(row)
        _fill(row, done.payload, done.measured, key)
        put_view(s, record.id, done.views, CODE_VERSION)
        s.flush()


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


@dataclass(frozen=True, slots=True)
class Reanalysed:
    """What :meth:`Monitor.reanalyze` did: records analysed again, records whose raw file is gone."""

    reanalyzed: int
    raw_missing: int


@dataclass(frozen=True, slots=True)
class AnalysisJob:
    """Everything one analysis needs, picklable for a worker process (the upload as a file path:
    a worker reads it from the page cache instead of through a pipe)."""

    path: str
    meta: UploadMeta
    read: ReadOptions
    options: AnalysisOptions
    curve: CurveArrays | None
    curve_key: str | None
    curve_shaft_hz: float
    baselines: list[tuple[float, dict[str, Any]]]
    calibrate: bool = True
    #: set when the operating point lies outside the asset's range (then ``curve`` is None)
    no_curve_reason: str | None = None
    #: each of ``baselines``' twin at its own speed (None: ``curve``)
    baseline_curves: tuple[CurveArrays | None, ...] = ()


@dataclass(frozen=True, slots=True)
class AnalysisDone:
    fs_hz: float
    samples: int
    channels: list[str]
    vibration: str
    tacho: str | None
    payload: dict[str, Any]
    measured: dict[str, Any]
    views: bytes  # service.analysis.views.view_bytes


@dataclass(frozen=True, slots=True)
class JobFailed:
    """A user error raised in a worker, carried back as (type, message): the errors' own
    constructors do not all survive pickling."""

    kind: type
    message: str

    def exception(self) -> Exception:
        if issubclass(self.kind, ServiceError):
            return self.kind(self.message)
        return InvalidInput(self.message)  # a DSP or twin input error: 422 as in the API's handler


def run_job(job: AnalysisJob) -> AnalysisDone:
    """Read, measure, calibrate (from the stored baselines plus this record, if it is one) and
    estimate: the pure part of an upload."""
    try:
        fh = open(job.path, "rb")
    except FileNotFoundError:
        raise BlobGone(f"the raw file {job.path!r} is no longer in the blob store") from None
    with fh:
        rec = read_file(fh, job.meta.filename, job.read)
    m = measure(rec, job.options)
    baselines = list(job.baselines)
    if job.meta.baseline_depth_um is not None:
        if not m.mesh_found:
            raise BaselineError("this record shows no gear mesh, so it cannot be a calibration baseline; "
                                "upload it without baseline_depth_um or check the sensor and tooth count")
        h = m.harmonics
        baselines.append((job.meta.baseline_depth_um, {"amplitude": h.amplitude.tolist(), "stderr": h.stderr.tolist(),
                                                       "shaft_hz": float(m.speed.shaft_hz),
                                                       "torque_nm": job.meta.torque_nm}))
    calibration = (calibration_of(baselines, job.curve, job.options.teeth, job.baseline_curves)
                   if job.calibrate and job.curve is not None else None)
    payload, measured, _ = analysis_payload(rec, job.options, curve=job.curve, curve_key=job.curve_key,
                                            calibration=calibration, curve_shaft_hz=job.curve_shaft_hz, measurement=m,
                                            baselines=baseline_data([b for _, b in job.baselines]))
    if job.meta.baseline_depth_um is not None:
        keep_shaft_averages(measured, m)
    payload.pop("calibration", None)  # the service reports its calibration on the asset
    if job.no_curve_reason is not None:
        payload["wear"] = no_curve_wear(job.no_curve_reason)
    return AnalysisDone(rec.fs_hz, rec.samples, [c.name for c in rec.channels], rec.channels[rec.vibration].name,
                        None if rec.tacho is None else rec.channels[rec.tacho].name, payload, measured,
                        view_bytes(m, job.options.teeth))


def run_job_in_worker(job: AnalysisJob) -> AnalysisDone | JobFailed:
    try:
        return run_job(job)
    except (ServiceError, DSPError, TwinError) as exc:
        return JobFailed(type(exc), str(exc))
    except MemoryError:  # the ceiling of limit_memory: this job fails, the process lives on
        return JobFailed(RecordTooLarge, OUT_OF_MEMORY)


#: Freed memory an analysis process keeps for its next records (glibc's trim threshold), and the
#: size from which an array gets its own mapping (its mmap threshold: glibc's ceiling of its own
#: dynamic one). An analysis allocates and frees some 45 MB of full-length temporaries per 30 s,
#: 25.6 kHz record; memory handed back to the system is faulted in again page by page next time:
#: 11,000 page faults, about 40 ms of a 155 ms analysis's CPU time.
ANALYSIS_HEAP_KEEP_BYTES = 256 * 1024**2
ANALYSIS_MMAP_THRESHOLD_BYTES = 32 * 1024**2
#: mallopt(3) parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3


def init_analysis_process(address_space_bytes: int) -> None:
    """Initializer of an analysis process: its memory ceiling (:func:`limit_memory`) and its freed
    memory kept for the next record (:func:`keep_freed_memory`)."""
    limit_memory(address_space_bytes)
    keep_freed_memory(ANALYSIS_HEAP_KEEP_BYTES, ANALYSIS_MMAP_THRESHOLD_BYTES)


def keep_freed_memory(keep_bytes: int, mmap_threshold_bytes: int) -> bool:
    """Let glibc's malloc keep up to ``keep_bytes`` of freed memory instead of returning it to the
    system, and serve allocations below ``mmap_threshold_bytes`` from that memory; whether it could
    (False where the C library is not glibc: nothing changes there)."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    mallopt = getattr(ctypes.CDLL(name), "mallopt", None) if name else None
    if mallopt is None:
        return False
    return bool(mallopt(_M_TRIM_THRESHOLD, keep_bytes)) and bool(mallopt(_M_MMAP_THRESHOLD, mmap_threshold_bytes))


def limit_memory(address_space_bytes: int) -> None:
    """The memory ceiling of an analysis process: its address space (RLIMIT_AS), so a record that
    needs more than the ceiling raises MemoryError in its own job instead of growing the machine's
    memory; 0 leaves the process unlimited."""
    if address_space_bytes <= 0:
        return
    import resource

    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    soft = address_space_bytes if hard == resource.RLIM_INFINITY else min(address_space_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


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


def curve_key_of(ctx: TwinContext) -> str:
    return curve_key(ctx, CurveSettings(harmonics=ANALYSIS_HARMONICS), ANALYSIS_DEPTHS_UM)


def record_options(ctx: TwinContext, asset: Asset, meta: UploadMeta) -> AnalysisOptions:
    """The analysis options of an upload: the speed prior is the upload's speed_rpm (+- the default
    tolerance), else the asset's operating range where it sets one, else the asset's nominal
    operating point (+- the tolerance)."""
    rng = (asset.operating_range or {}).get("speed_rpm")
    if meta.speed_rpm is not None:
        nominal, window = meta.speed_rpm / 60, None
    else:  # the asset's nominal operating point (the context's, as `gearwatch analyze --preset` has it)
        nominal, window = None, None if not rng else (rng[0] / 60, rng[1] / 60)
    return replace(analysis_options(ctx, nominal_hz=nominal, range_hz=window, pulses_per_rev=meta.pulses_per_rev,
                                    harmonics=REPORTED_HARMONICS, thresholds_um=tuple(asset.thresholds_um)),
                   torque_nm=meta.torque_nm,
                   torque_uncertainty_pct=meta.torque_uncertainty_pct or TORQUE_UNCERTAINTY_PCT)


def reestimated(payload: dict[str, Any], measured: dict[str, Any], curve: CurveArrays,
                calibration: Calibration | None, asset: Asset, torque_nm: float | None,
                torque_uncertainty_pct: float) -> dict[str, Any]:
    teeth = (payload.get("mesh") or {}).get("teeth")
    mesh_hz = measured["shaft_hz"] * teeth if teeth and measured.get("shaft_hz") else None
    wear, state, warnings = estimate_from_harmonics(measured["amplitude"], measured["stderr"], measured["mesh_found"],
                                                    local_fault_of(measured), curve, calibration, tuple(asset.thresholds_um),
                                                    speed_error=measured.get("speed_error"), torque_nm=torque_nm,
                                                    torque_uncertainty_pct=torque_uncertainty_pct, mesh_hz=mesh_hz)
    out = dict(payload)
    out["wear"] = wear_dict(wear, state)
    out["quality"] = {"warnings": list(measured.get("warnings", [])) + list(warnings),
                      "errors": list((payload.get("quality") or {}).get("errors", []))}
    return out


def previous_run(s: Session, record: Record) -> list[RunPoint]:
    """The asset's analyses with a depth before ``record`` (the last ``TRACK_WINDOW``), oldest first."""
    loglik = Analysis.payload["wear"]["loglik"].as_string()
    rows = s.execute(select(Analysis.recorded_at, Record.operating_hours, loglik)
                     .join(Record, Record.id == Analysis.record_id)
                     .where(Analysis.asset_id == record.asset_id, Analysis.record_id != record.id,
                            Analysis.wear_depth_um.is_not(None), Analysis.recorded_at <= record.recorded_at)
                     .order_by(Analysis.recorded_at.desc(), Analysis.id.desc()).limit(TRACK_WINDOW)).all()
    return [RunPoint(t, h, profile_values(ll)) for t, h, ll in reversed(rows)]


def retrack(rows: Sequence[Analysis], records: dict[int, Record],
            curves: dict[float | None, tuple[CurveArrays, str, Calibration | None]]) -> None:
    """The tracked estimate of every re-estimated analysis of an asset, in recording order."""
    if not curves:
        return
    curve = next(iter(curves.values()))[0]
    run: list[RunPoint] = []
    for row in sorted(rows, key=lambda r: (r.recorded_at, r.id)):
        wear = (row.payload or {}).get("wear")
        ll = loglik_of(wear)
        if ll is None:
            continue
        rec = records[row.record_id]
        run.append(RunPoint(rec.recorded_at, rec.operating_hours, ll))
        payload = {**row.payload, "wear": {**wear, "tracked": tracked(run[-TRACK_WINDOW:], curve)}}
        _fill(row, payload, row.measured, row.curve_hash)


def _fill(row: Analysis, payload: dict[str, Any], measured: dict[str, Any], key: str | None) -> None:
    wear = payload.get("wear")
    row.payload = payload
    row.metrics = metrics_of(payload)
    row.measured = measured
    depth = None if wear is None else wear["depth_um"]
    row.state = None if wear is None else wear["state"]
    row.wear_depth_um = depth
    row.wear_lo_um = None if depth is None else wear["ci95_um"][0]
    row.wear_hi_um = None if depth is None else wear["ci95_um"][1]
    row.calibrated = bool(depth is not None and wear.get("calibrated"))
    row.code_version = CODE_VERSION
    row.curve_hash = key
    row.created_at = datetime.now(timezone.utc)


def analysis_row(record: Record, payload: dict[str, Any], measured: dict[str, Any], key: str | None) -> Analysis:
    row = Analysis(record_id=record.id, asset_id=record.asset_id, recorded_at=record.recorded_at)
    _fill(row, payload, measured, key)
    return row


# -- derived data: rollups and the latest analysis --------------------------------------------------
@lru_cache(maxsize=None)
def _upserts(dialect: str) -> dict[type, Any]:
    """The statements that fold one analysis into the derived tables (and add a twin curve unless it
    is there), per dialect: built once, since every upload runs them (their parameters are the rows)."""
    if dialect == "sqlite":
        from sqlalchemy.dialects.sqlite import insert
    elif dialect == "postgresql":
        from sqlalchemy.dialects.postgresql import insert
    else:
        raise ServiceError(f"database dialect {dialect!r} is not supported (use SQLite or PostgreSQL)")
    least, greatest = (func.min, func.max) if dialect == "sqlite" else (func.least, func.greatest)
    out: dict[type, Any] = {}
    for table, key in ((MetricRollup, "hour"), (DailyRollup, "day")):
        stmt = insert(table)
        ex, t = stmt.excluded, table.__table__.c
        out[table] = stmt.on_conflict_do_update(index_elements=[t.asset_id, t.metric, t[key]], set_={
            "n": t.n + ex.n, "total": t.total + ex.total, "vmin": least(t.vmin, ex.vmin),
            "vmax": greatest(t.vmax, ex.vmax), "lo": least(t.lo, ex.lo), "hi": greatest(t.hi, ex.hi)})
    out[TwinCurveRow] = insert(TwinCurveRow).on_conflict_do_nothing(index_elements=[TwinCurveRow.__table__.c.key])
    stmt = insert(AssetLatest)
    t, ex = AssetLatest.__table__.c, stmt.excluded
    out[AssetLatest] = stmt.on_conflict_do_update(
        index_elements=[t.asset_id], set_={"analysis_id": ex.analysis_id, "recorded_at": ex.recorded_at, "hour": ex.hour},
        where=ex.recorded_at >= t.recorded_at)
    return out


def add_derived(s: Session, row: Analysis) -> None:
    """Fold a new analysis into the hourly and daily rollups and the asset's latest analysis."""
    upserts = _upserts(s.get_bind().dialect.name)
    hour = hour_of(row.recorded_at)
    base = [{"asset_id": row.asset_id, "metric": name, "n": 1, "total": v, "vmin": v, "vmax": v, "lo": lo, "hi": hi}
            for name, (v, lo, hi) in sorted(row.metrics.items())]
    if base:
        s.execute(upserts[MetricRollup], [r | {"hour": hour} for r in base])
        s.execute(upserts[DailyRollup], [r | {"day": hour // 24} for r in base])
    s.execute(upserts[AssetLatest], {"asset_id": row.asset_id, "analysis_id": row.id, "recorded_at": row.recorded_at,
                                     "hour": hour})
    sparklines.refresh(s, row.asset_id)


def rebuild_derived(s: Session, asset_id: int) -> None:
    """Recompute the asset's rollups and latest analysis from its analyses (after analyses were
    replaced or deleted)."""
    for table in (MetricRollup, DailyRollup, AssetLatest):
        s.execute(delete(table).where(table.asset_id == asset_id))
    hourly: dict[tuple[str, int], list[float]] = {}
    latest: tuple[datetime, int] | None = None
    for aid, t, metrics in s.execute(select(Analysis.id, Analysis.recorded_at, Analysis.metrics)
                                     .where(Analysis.asset_id == asset_id)):
        if latest is None or (t, aid) > latest:
            latest = (t, aid)
        hour = hour_of(t)
        for name, (v, lo, hi) in (metrics or {}).items():
            _fold(hourly, (name, hour), [1, v, v, v, lo, hi])
    daily: dict[tuple[str, int], list[float]] = {}
    for (name, hour), a in hourly.items():
        _fold(daily, (name, hour // 24), list(a))
    for table, key, acc in ((MetricRollup, "hour", hourly), (DailyRollup, "day", daily)):
        rows = [{"asset_id": asset_id, "metric": name, key: when, "n": a[0], "total": a[1], "vmin": a[2], "vmax": a[3],
                 "lo": a[4], "hi": a[5]} for (name, when), a in acc.items()]
        for i in range(0, len(rows), 5000):
            s.execute(table.__table__.insert(), rows[i:i + 5000])
    if latest is not None:
        s.add(AssetLatest(asset_id=asset_id, analysis_id=latest[1], recorded_at=latest[0], hour=hour_of(latest[0])))
        s.flush()
        sparklines.refresh(s, asset_id)


def _fold(acc: dict[tuple[str, int], list[float]], key: tuple[str, int], new: list[float]) -> None:
    a = acc.get(key)
    if a is None:
        acc[key] = new
        return
    a[0] += new[0]
    a[1] += new[1]
    a[2], a[3], a[4], a[5] = min(a[2], new[2]), max(a[3], new[3]), min(a[4], new[4]), max(a[5], new[5])
