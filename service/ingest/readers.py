"""Read vibration records as users have them, into one :class:`dsp.recording.Recording`.

Formats, sniffed by content first and by name second: WAV (PCM 16/24/32 and float, soundfile),
CSV/TXT (comma, semicolon, tab or whitespace; with or without header; a time column gives fs),
NumPy .npy/.npz (``allow_pickle=False``), MATLAB .mat v5 (scipy.io) and v7.3 (h5py), NI TDMS
(npTDMS), UFF/UNV dataset 58 (pyuff), HDF5 (h5py); any of them gzip-compressed, with the
decompressed size capped. Every failure is an :class:`IngestError` subclass whose message says
what to do; the API maps them to 413, 415 and 422.

Memory is bounded by the sample budget (``ReadOptions.max_samples``, ``GEARWATCH_MAX_SAMPLES``),
not by what a file declares: every reader learns the shapes from the headers first (the .npy
header, the WAV header, the HDF5 and MAT variable headers, the TDMS metadata) and refuses a record
over the budget before anything is allocated. Only the channels that are read count: a file whose
channels together are over the budget is read for its vibration and tacho channels alone (named,
or found one column at a time), the others are listed in the metadata as ``channels_not_read``.
A CSV is parsed as a stream of rows that stops at the budget; decompression (gzip, npz members,
MAT zlib elements, HDF5 filters) never produces more than the declared, budgeted arrays. An HDF5
file (and so MAT v7.3) that refers to data outside itself is refused before any data is read.

What the headers decide is also checked on its own, without a sample read (:func:`probe_file`,
queued mode's acknowledgement of an upload): the same sniffing, readers, rate, budget and channel
checks as :func:`read_file`, one code path up to the samples.

This module is the front door (the names of ``__all__``): it sniffs the format, hands the file to
its reader (:mod:`service.ingest.structured_formats`, :mod:`service.ingest.delimited_text`),
picks the channels within the budget and builds the Recording; what the readers share, the errors
and :class:`ReadOptions` among them, is in :mod:`service.ingest.raw_record`.
"""

from __future__ import annotations

import gzip
import io
import math
import re
import shutil
import tempfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np

from dsp.errors import DSPError, UnknownChannel
from dsp.recording import Channel, Recording, build_recording, channel_index, to_m_s2

from service.ingest.delimited_text import read_text
from service.ingest.raw_record import (
    MIN_SAMPLES,
    ChannelNotFound,
    Column,
    FsMismatch,
    MissingParameter,
    RawRecord,
    ReadOptions,
    RecordTooLarge,
    UnreadableRecord,
    UnsupportedFormat,
    channel_roles,
    over_budget,
    vibration_unit,
)
from service.ingest.structured_formats import read_hdf5, read_mat5, read_npy, read_npz, read_tdms, read_uff, read_wav

__all__ = ["FS_BOUNDS_HZ", "READING_KEYS", "ChannelNotFound", "MissingParameter", "ReadOptions", "RecordHeader",
           "RecordTooLarge", "UnreadableRecord", "UnsupportedFormat", "probe_file", "read_bytes", "read_file",
           "read_record", "reading_of"]

T = TypeVar("T")

#: The sampling rates a record may have, Hz: outside them no gear mesh can be resolved or the
#: rate is not a sensor's (a bound of the upload field ``fs`` and of the rate a file carries).
FS_BOUNDS_HZ = (100.0, 1e6)
#: A given fs and the file's agree within this fraction (a header's rounding, not another rate).
FS_AGREE = 1e-3


#: How a record was read, as its metadata says and outputs report it: where the rate came from
#: (``fs_source``: ``file`` with ``fs_field`` the file's field, or ``given``), the vibration's unit
#: and where it came from (:func:`~service.ingest.raw_record.vibration_unit`).
READING_KEYS = ("fs_source", "fs_field", "unit", "unit_source", "unit_field")


def reading_of(rec: Recording) -> dict[str, Any]:
    """How ``rec`` was read (:data:`READING_KEYS`), the keys its reading set."""
    return {k: rec.metadata[k] for k in READING_KEYS if k in rec.metadata}


def read_record(path: str | Path, options: ReadOptions | None = None, name: str | None = None) -> Recording:
    """Read ``path`` into a validated Recording (see the module docstring); ``name``, the file's
    name as the user gave it, where the path's own name is not (a staged upload)."""
    p = Path(path)
    if p.is_dir():
        raise UnreadableRecord(f"{str(p)!r} is a directory; give a record file")
    try:
        fh = open(p, "rb")
    except FileNotFoundError:
        raise UnreadableRecord(f"{str(p)!r} does not exist") from None
    with fh:
        return read_file(fh, p.name if name is None else name, options)


def read_bytes(data: bytes, name: str = "", options: ReadOptions | None = None) -> Recording:
    return read_file(io.BytesIO(data), name, options)


def read_file(fh: IO[bytes], name: str = "", options: ReadOptions | None = None) -> Recording:
    """Read a seekable binary file into a validated Recording; nothing beyond the budgeted arrays
    is held in memory (a gzip-compressed binary format is decompressed into a temporary file)."""
    options = options or ReadOptions()
    return _with_raw(fh, name, options, lambda raw: _recording(raw, options))


@dataclass(frozen=True, slots=True)
class RecordHeader:
    """What a record's headers say, checked as :func:`read_file` checks them before it reads a
    sample: the rate, the samples per channel, the channels that would be read, the vibration and
    tacho channels where the headers and the options decide them (None: found from the samples,
    the first pulse train being the tacho) and how the file is read (:data:`READING_KEYS`; the unit
    keys absent while the vibration's channel, whose header may give the unit, is not known)."""

    fs_hz: float
    samples: int
    channels: tuple[str, ...]
    vibration: str | None
    tacho: str | None
    reading: dict[str, Any]


def probe_file(fh: IO[bytes], name: str = "", options: ReadOptions | None = None) -> RecordHeader:
    """:func:`read_file`'s checks that the headers decide, and none that needs the samples: the
    size limits, the format, a damaged or truncated header, the declared shapes against the sample
    budget, the rate (missing, out of bounds, contradicting the given fs), the named channels, the
    channels' lengths and the vibration's unit. What only the samples show (NaN or Inf, a flat
    vibration, a file whose only channel is a pulse train) is left to the reading of the analysis.
    A text format (CSV, UFF) has no header of its shapes: it is parsed whole, as by :func:`read_file`;
    so is a gzip-compressed file (its decompressed size is the limit's)."""
    options = options or ReadOptions()
    return _with_raw(fh, name, options, lambda raw: _header(raw, options))


def _with_raw(fh: IO[bytes], name: str, options: ReadOptions, then: Callable[[RawRecord], T]) -> T:
    """``then`` of the file's RawRecord (sniffed, dispatched to its reader), the RawRecord closed after."""
    label = name or "the upload"
    size = fh.seek(0, io.SEEK_END)
    fh.seek(0)
    if size == 0:
        raise UnreadableRecord(f"{label} is empty (0 bytes): give a record file")
    if size > options.max_bytes:
        raise RecordTooLarge(f"{label!r} is {size} bytes, over the {options.max_bytes}-byte limit")
    fmt_name = name.lower()
    if fh.read(2) == b"\x1f\x8b":
        fh.seek(0)
        fmt_name = re.sub(r"\.gz$", "", fmt_name)
        stream = io.BufferedReader(_Inflating(fh, options.max_bytes, label))
        head = stream.peek(512)[:512]
        if _is_text(head):
            return _closed_after(_dispatch(stream, head, fmt_name, options), then)
        with tempfile.TemporaryFile(prefix="gearwatch-gunzip-") as tmp:
            shutil.copyfileobj(stream, tmp, 1 << 20)
            tmp.seek(0)
            return _closed_after(_dispatch(tmp, head, fmt_name, options), then)
    fh.seek(0)
    head = fh.read(512)
    fh.seek(0)
    return _closed_after(_dispatch(fh, head, fmt_name, options), then)


class _Inflating(io.RawIOBase):
    """A gzip stream that stops with :class:`RecordTooLarge` past ``limit`` decompressed bytes and
    turns a damaged stream into :class:`UnreadableRecord`."""

    def __init__(self, fh: IO[bytes], limit: int, label: str) -> None:
        self._gz = gzip.GzipFile(fileobj=fh)
        self._limit, self._label, self._out = limit, label, 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        try:
            n = self._gz.readinto(buffer)
        except (OSError, EOFError, zlib.error) as exc:
            raise UnreadableRecord(f"{self._label} is a damaged gzip file ({exc}); compress it again") from None
        self._out += n
        if self._out > self._limit:
            raise RecordTooLarge(f"{self._label} decompresses to more than {self._limit} bytes; "
                                 "split the record or send it uncompressed")
        return n


def _dispatch(fh: IO[bytes], head: bytes, name: str, options: ReadOptions) -> RawRecord:
    if head[:4] == b"RIFF" and head[8:12] == b"WAVE":
        return read_wav(fh, options)
    if head.startswith(b"\x93NUMPY"):
        return read_npy(fh, options)
    if head[:4] == b"PK\x03\x04":
        return read_npz(fh, options)
    if head.startswith(b"MATLAB 7.3 MAT-file") or head.startswith(b"\x89HDF\r\n\x1a\n"):
        return read_hdf5(fh, options, matlab=head.startswith(b"MATLAB"))
    if head.startswith(b"MATLAB 5.0 MAT-file") or name.endswith(".mat"):
        return read_mat5(fh, options)
    if head[:4] == b"TDSm":
        return read_tdms(fh, options)
    text_like = _is_text(head)
    if text_like and re.match(rb"\s*-1\s*\n\s*58\b", head[:200]):
        return read_uff(fh, options)
    if name.endswith((".wav", ".npy", ".npz", ".tdms", ".h5", ".hdf5", ".uff", ".unv")):
        raise UnreadableRecord(f"{name!r} does not hold what its name says (unrecognised content): the file is "
                               "damaged or mislabelled")
    if text_like:
        return read_text(fh, options)
    raise UnsupportedFormat(f"{name or 'the upload'}: unsupported format (not WAV, CSV/TXT, NPY/NPZ, MAT, TDMS, "
                            "UFF or HDF5); convert it to one of those")


def _is_text(head: bytes) -> bool:
    if not head:
        return False
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        try:
            head[:-4].decode("utf-8")
        except UnicodeDecodeError:
            return False
    return b"\x00" not in head


def _select(raw: RawRecord, options: ReadOptions) -> tuple[list[Column], dict[str, Any]]:
    """The channels to read: all of them when they fit the budget, else the vibration and the tacho
    alone (checked against the budget before either is read)."""
    cols = raw.channels
    if sum(c.samples_allocated for c in cols) <= options.max_samples:
        return cols, raw.metadata
    label = f"the {raw.fmt} record"
    smallest = sum(sorted(c.samples_allocated for c in cols)[:2])  # the least a vibration and a tacho take
    if smallest > options.max_samples:
        raise over_budget(smallest, options, label)
    for c in cols:  # a column looked at while finding the roles is read too
        if c.samples_allocated > options.max_samples:
            raise over_budget(c.samples_allocated, options, label)
    v, t = channel_roles(cols, options)
    chosen = [i for i in (v, t) if i is not None]
    need = sum(cols[i].samples_allocated for i in chosen)
    if need > options.max_samples:
        raise over_budget(need, options, label)
    meta = dict(raw.metadata)
    meta["channels_not_read"] = [c.name for i, c in enumerate(cols) if i not in chosen]
    return [cols[i] for i in chosen], meta


def _closed_after(raw: RawRecord, then: Callable[[RawRecord], T]) -> T:
    try:
        return then(raw)
    finally:
        if raw.close is not None:
            raw.close()


def _rate(raw: RawRecord, options: ReadOptions) -> tuple[float, str]:
    """The record's sampling rate and where it came from (``file`` or ``given``), checked."""
    fs, fs_source = raw.fs_hz, "file"
    if options.fs_hz is not None:
        if raw.fs_hz is not None and not options.force_fs and not math.isclose(raw.fs_hz, options.fs_hz, rel_tol=FS_AGREE):
            where = f" ({raw.fs_field})" if raw.fs_field else ""
            raise FsMismatch(f"fs={options.fs_hz:g} disagrees with the {raw.fmt} file's own {raw.fs_hz:g} Hz{where}: drop "
                             "fs to use the file's, or force yours (--force-fs on the command line, force_fs=true in "
                             "the API)")
        fs, fs_source = options.fs_hz, "given"
    if fs is None:
        raise MissingParameter(f"the {raw.fmt} record does not carry its sampling rate: give fs "
                               "(--fs HZ on the command line, the form field fs in the API)")
    if not (math.isfinite(fs) and fs > 0):
        raise MissingParameter(f"fs={fs!r} must be a positive sampling rate in Hz")
    lo, hi = FS_BOUNDS_HZ
    if not lo <= fs <= hi:
        source = "given" if options.fs_hz is not None else f"carried by the {raw.fmt} file"
        field = f" (the file's {raw.fs_field})" if options.fs_hz is None and raw.fs_field else ""
        raise UnreadableRecord(f"fs={fs!r} ({source}) is outside its bounds: fs must be from {lo:g} to {hi:g} Hz{field}")
    if not raw.channels:
        raise UnreadableRecord(f"the {raw.fmt} record holds no channel")
    return fs, fs_source


def _in_m_s2(data: np.ndarray, options: ReadOptions, column: Column) -> tuple[np.ndarray, dict[str, str]]:
    """The vibration ``data`` of ``column`` in m/s^2 (float64), and the reading's unit keys."""
    unit, unit_source, unit_field = vibration_unit(options, column)
    try:
        converted = to_m_s2(data.astype(np.float64, copy=False), unit, options.sensitivity_v_per_m_s2)
    except DSPError as exc:
        if unit_source != "file":
            raise UnreadableRecord(str(exc)) from None
        raise UnreadableRecord(f"the file's header gives the vibration's unit in {unit_field}: {exc}; or give the "
                               "record's unit (--unit on the command line, the form field unit in the API)") from None
    return converted, {"unit": unit, "unit_source": unit_source, **({"unit_field": unit_field} if unit_field else {})}


def _header(raw: RawRecord, options: ReadOptions) -> RecordHeader:
    """:func:`probe_file` of a dispatched file: :func:`_recording`'s checks up to the samples."""
    fs, fs_source = _rate(raw, options)
    columns, metadata = _select(raw, options)
    names = [c.name for c in columns]
    if "channels_not_read" in metadata:  # _select kept the vibration first, then the tacho
        v, t = 0, 1 if len(columns) > 1 else None
    else:
        try:
            v = None if options.vibration is None else channel_index(names, options.vibration, "vibration")
            t = None if options.tacho is None else channel_index(names, options.tacho, "tacho")
        except UnknownChannel as exc:
            raise ChannelNotFound(str(exc)) from None
        if v is not None and v == t:
            raise UnreadableRecord(f"channel {names[v]!r} cannot be both the vibration and the tacho")
        if v is None and t is not None:  # the vibration is the first other channel
            v = next((i for i in range(len(columns)) if i != t), None)
            if v is None:
                raise UnreadableRecord("the only channel is a pulse train (a tacho): give a file with a vibration channel")
        elif v is None and len(columns) == 1:
            v = 0  # or a pulse train alone, which its samples show
    lengths = sorted({c.size for c in columns})
    if len(lengths) > 1:
        raise UnreadableRecord(f"channels have different lengths {lengths}: give equally long channels")
    if lengths[0] < MIN_SAMPLES:
        raise UnreadableRecord(f"the record's channels have {lengths[0]} sample(s): a record needs thousands")
    reading = {"fs_source": fs_source, **({"fs_field": raw.fs_field} if raw.fs_field else {})}
    # the unit: the vibration column's, or the one all the columns that may be the vibration share
    # (a WAV's, the user's or the sensor's); columns of other units wait for the samples to say which
    candidates = [columns[v]] if v is not None else [c for i, c in enumerate(columns) if i != t]
    if len({vibration_unit(options, c) for c in candidates}) == 1:
        reading.update(_in_m_s2(np.zeros(1), options, candidates[0])[1])
    return RecordHeader(fs, lengths[0], tuple(names), None if v is None else names[v], None if t is None else names[t],
                        reading)


def _recording(raw: RawRecord, options: ReadOptions) -> Recording:
    fs, fs_source = _rate(raw, options)
    columns, metadata = _select(raw, options)
    # a reader or _select that left channels out kept the vibration first, then the tacho
    selected = "channels_not_read" in metadata
    channels = []
    for col in columns:
        data = col.load()
        if raw.warnings and col.name in _duplicated(raw) and data.size and np.ptp(data) == 0:
            raise UnreadableRecord(_layout_message(raw, col.name, data))
        channels.append(Channel(col.name, data, col.unit if col.unit not in (None, "full-scale") else "m/s^2"))
    # where the rate came from: the file's field that gives it, or the user's fs (which agreed with it)
    metadata = {**metadata, "fs_source": fs_source, **({"fs_field": raw.fs_field} if raw.fs_field else {})}
    if raw.warnings:
        metadata["read_warnings"] = list(raw.warnings)
    try:
        rec = build_recording(fs, channels, vibration=0 if selected else options.vibration,
                              tacho=(1 if len(columns) > 1 else None) if selected else options.tacho,
                              metadata=metadata)
        vib = rec.channels[rec.vibration]
        # the analysis works in float64; other channels (a tacho) may stay as read
        converted, unit_keys = _in_m_s2(vib.data, options, columns[rec.vibration])
        chans = list(rec.channels)
        chans[rec.vibration] = Channel(vib.name, converted, "m/s^2")
        meta = {**rec.metadata, **unit_keys}
        rec = Recording(rec.fs_hz, tuple(chans), rec.vibration, rec.tacho, rec.candidates, meta)
    except UnknownChannel as exc:
        raise ChannelNotFound(str(exc)) from None
    except DSPError as exc:
        raise UnreadableRecord(str(exc)) from None
    return rec


def _duplicated(raw: RawRecord) -> set[str]:
    """The channels of a variable whose name the file holds more than once."""
    names = set(raw.metadata.get("duplicated_names") or ())
    return {c.name for c in raw.channels if c.name in names or c.name.split("[")[0] in names}


def _layout_message(raw: RawRecord, name: str, data: np.ndarray) -> str:
    """A flat channel of a name the file holds twice is a question of the file's layout, not of the sensor."""
    return (f"the {raw.fmt} file holds its variable {name.split('[')[0]!r} more than once, and the last copy, which "
            f"MATLAB's load and scipy.io.loadmat read, is flat (all samples {float(data.reshape(-1)[0]):g}): the "
            "file's layout, not the sensor; export the record again with one variable per name, or give the "
            "channel that holds the signal (vibration_channel)")
