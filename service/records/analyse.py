"""The analysis of one record as a job: everything it needs in one picklable object, run in an
analysis process (or the calling thread) under a memory ceiling, its user errors carried back.

The job is the pure part of an upload: read the bytes, measure, calibrate (from the stored
baselines plus this record, if it is one) and estimate the wear against the twin curve; nothing
here touches the database.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from dsp.analysis import AnalysisOptions, measure
from dsp.errors import DSPError
from dsp.wear import CurveArrays
from twin.errors import TwinError

from service.analysis.baseline_data import baseline_data, keep_shaft_averages
from service.child_process import as_child_of_the_server
from service.analysis.multi_sensor import (channel_calibrations, joint_wear, read_channels, reading_from,
                                           sensors_measured, stored_readings)
from service.analysis.pipeline import analysis_payload
from service.analysis.views import view_bytes
from service.analysis.gearbox_description import no_curve_wear
from service.errors import InvalidInput, ServiceError
from service.ingest.blobs import BlobGone
from service.ingest.readers import ReadOptions, RecordTooLarge, read_file, reading_of
from service.records.calibration import BaselineError, calibration_of
from service.records.meta import UploadMeta
from service.sensors import SensorChannel

OUT_OF_MEMORY = ("the analysis of this record needs more memory than an analysis process may use "
                 "(GEARWATCH_ANALYSIS_MEMORY_BYTES); nothing was stored: send a shorter record")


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
    curve_shaft_hz: float | None  # None: no twin context (an asset described by its kinematics alone)
    baselines: list[tuple[float, dict[str, Any]]]
    calibrate: bool = True
    #: set when the operating point lies outside the asset's range (then ``curve`` is None)
    no_curve_reason: str | None = None
    #: each of ``baselines``' twin at its own speed (None: ``curve``)
    baseline_curves: tuple[CurveArrays | None, ...] = ()
    #: the reason code of ``no_curve_reason``: ``no_curve``, or ``curve_building`` while it is built
    no_curve_code: str = "no_curve"
    #: the asset's configured sensors (``sensor.channels``, or the one an upload's vibration_channel
    #: picks); empty: the one sensor of the record's vibration channel
    sensors: tuple[SensorChannel, ...] = ()


@dataclass(frozen=True, slots=True)
class AnalysisDone:
    """What an analysis found: the record's reading (rate, length, channels), its payload, its
    measurement (stored for re-estimation) and its stored view data."""

    fs_hz: float
    samples: int
    channels: list[str]
    vibration: str
    tacho: str | None
    payload: dict[str, Any]
    measured: dict[str, Any]
    views: bytes  # service.analysis.views.view_bytes
    #: how the file was read (service.ingest.readers.reading_of: where the rate and unit came from)
    reading: dict[str, Any] = field(default_factory=dict)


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
    if len(job.sensors) > 1:
        sensors_wear(job, payload, rec, m)
    if job.meta.baseline_depth_um is not None:
        keep_shaft_averages(measured, m)
    payload.pop("calibration", None)  # the service reports its calibration on the asset
    if job.no_curve_reason is not None:
        payload["wear"] = no_curve_wear(job.no_curve_reason, job.no_curve_code)
    return AnalysisDone(rec.fs_hz, rec.samples, [c.name for c in rec.channels], rec.channels[rec.vibration].name,
                        None if rec.tacho is None else rec.channels[rec.tacho].name, payload, measured,
                        view_bytes(m, job.options.teeth), reading_of(rec))


def sensors_wear(job: AnalysisJob, payload: dict[str, Any], rec: Any, m: Any) -> None:
    """A record of several sensors: every channel measured into ``payload["sensors"]`` and, with a
    curve, the wear from all of them, each channel calibrated on the same channel of the baselines."""
    readings = [reading_from(m, rec, job.sensors[0]), *read_channels(job.path, job.read, job.sensors[1:], job.options)]
    payload["sensors"] = sensors_measured(readings)
    if job.curve is None:
        return
    marks = [(d, stored_readings(b.get("sensors"), job.sensors), b.get("torque_nm")) for d, b in job.baselines]
    if job.meta.baseline_depth_um is not None:
        marks.append((job.meta.baseline_depth_um, readings, job.meta.torque_nm))
    marks = [x for x in marks if x[1]]
    cals = channel_calibrations(marks, job.curve, job.options.teeth) if job.calibrate else [None] * len(readings)
    payload["wear"], left = joint_wear(payload["wear"], readings, job.curve, cals, job.options)
    payload["quality"]["warnings"] += left


def run_job_in_worker(job: AnalysisJob) -> AnalysisDone | JobFailed:
    """:func:`run_job` in an analysis process: a user error comes back as a :class:`JobFailed`."""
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
    """Initializer of an analysis process: a child of the server (:mod:`service.child_process`), its
    memory ceiling (:func:`limit_memory`) and its freed memory kept for the next record
    (:func:`keep_freed_memory`)."""
    as_child_of_the_server()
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
