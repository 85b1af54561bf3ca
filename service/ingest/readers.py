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
"""

from __future__ import annotations

import gzip
import io
import math
import os
import re
import shutil
import struct
import tempfile
import warnings
import zipfile
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from itertools import chain
from pathlib import Path
from typing import IO, Any

import numpy as np

from dsp.errors import DSPError, UnknownChannel
from dsp.recording import Channel, Recording, build_recording, channel_index, is_pulse_train, to_m_s2

from service.errors import ServiceError

MAX_RECORD_BYTES = 512 * 1024 * 1024  # decompressed
#: Samples over the channels read (vibration and tacho; every channel when they all fit).
MAX_SAMPLES = 16_000_000
MIN_SAMPLES = 16
#: Frames of a WAV read at a time, characters of a text record parsed at a time, and the longest
#: line taken (a record's row is short).
WAV_BLOCK_FRAMES = 65_536
TEXT_PIECE_CHARS = 1 << 20
MAX_LINE_CHARS = 1 << 20
#: The sampling rates a record may have, Hz: outside them no gear mesh can be resolved or the
#: rate is not a sensor's (a bound of the upload field ``fs`` and of the rate a file carries).
FS_BOUNDS_HZ = (100.0, 1e6)
#: Filters an HDF5 dataset may use (HDF5's built-in ones and h5py's LZF); any other would load a
#: plugin from the server's library path.
HDF5_FILTERS = {1, 2, 3, 4, 5, 6, 32000}
HDF5_OUTSIDE = ("the HDF5 file refers to data outside itself (external raw storage, an external link or a "
                "virtual dataset), which gearwatch does not read: store the signals inside the file "
                "(e.g. h5repack or save them again)")


class IngestError(ServiceError):
    """A record that cannot be read."""

    status = 422


class UnsupportedFormat(IngestError):
    status = 415


class RecordTooLarge(IngestError):
    status = 413


class UnreadableRecord(IngestError):
    status = 422


class MissingParameter(IngestError):
    status = 422


class ChannelNotFound(IngestError):
    status = 422


class FsMismatch(IngestError):
    """A given fs that the file's own contradicts: with the wrong rate every frequency (the shaft's, the
    mesh's) is off by their ratio, and the analysis would look for the mesh where it is not."""

    status = 422


#: A given fs and the file's agree within this fraction (a header's rounding, not another rate).
FS_AGREE = 1e-3


@dataclass(frozen=True, slots=True)
class ReadOptions:
    """What the user tells the reader: ``fs_hz`` where the format lacks it (one the file contradicts
    is an error unless ``force_fs``), channel roles (index or name), the vibration unit and a
    sensitivity for volts, and metadata to attach. ``max_bytes``
    caps the (decompressed) file, ``max_samples`` the samples over the channels read."""

    fs_hz: float | None = None
    vibration: int | str | None = None
    tacho: int | str | None = None
    unit: str | None = None
    sensitivity_v_per_m_s2: float | None = None
    force_fs: bool = False
    max_bytes: int = MAX_RECORD_BYTES
    max_samples: int = MAX_SAMPLES


@dataclass(frozen=True, slots=True)
class _Column:
    """A channel of a file, read only when ``load`` is called. ``cost``: the samples loading it
    allocates (the whole variable where a format cannot read one column)."""

    name: str
    size: int
    load: Callable[[], np.ndarray]
    unit: str = "m/s^2"
    cost: int = -1

    @property
    def samples_allocated(self) -> int:
        return self.size if self.cost < 0 else self.cost


@dataclass(frozen=True, slots=True)
class _Raw:
    fs_hz: float | None
    channels: list[_Column]
    metadata: dict[str, Any]
    fmt: str
    close: Callable[[], None] | None = None  # of a file the channels are read from on demand


def _eager(name: str, data: np.ndarray, unit: str = "m/s^2") -> _Column:
    return _Column(name, int(data.size), lambda: data, unit)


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
            raw = _dispatch(stream, head, fmt_name, options)
        else:
            with tempfile.TemporaryFile(prefix="gearwatch-gunzip-") as tmp:
                shutil.copyfileobj(stream, tmp, 1 << 20)
                tmp.seek(0)
                raw = _dispatch(tmp, head, fmt_name, options)
                return _to_recording(raw, options)
        return _to_recording(raw, options)
    fh.seek(0)
    head = fh.read(512)
    fh.seek(0)
    return _to_recording(_dispatch(fh, head, fmt_name, options), options)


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


def _dispatch(fh: IO[bytes], head: bytes, name: str, options: ReadOptions) -> _Raw:
    if head[:4] == b"RIFF" and head[8:12] == b"WAVE":
        return _read_wav(fh, options)
    if head.startswith(b"\x93NUMPY"):
        return _read_npy(fh, options)
    if head[:4] == b"PK\x03\x04":
        return _read_npz(fh, options)
    if head.startswith(b"MATLAB 7.3 MAT-file") or head.startswith(b"\x89HDF\r\n\x1a\n"):
        return _read_hdf5(fh, options, matlab=head.startswith(b"MATLAB"))
    if head.startswith(b"MATLAB 5.0 MAT-file") or name.endswith(".mat"):
        return _read_mat5(fh, options)
    if head[:4] == b"TDSm":
        return _read_tdms(fh, options)
    text_like = _is_text(head)
    if text_like and re.match(rb"\s*-1\s*\n\s*58\b", head[:200]):
        return _read_uff(fh, options)
    if name.endswith((".wav", ".npy", ".npz", ".tdms", ".h5", ".hdf5", ".uff", ".unv")):
        raise UnreadableRecord(f"{name!r} does not hold what its name says (unrecognised content): the file is "
                               "damaged or mislabelled")
    if text_like:
        return _read_text(fh, options)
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


def _over_budget(samples: int, options: ReadOptions, what: str) -> RecordTooLarge:
    return RecordTooLarge(f"{what} holds {samples:,} samples over the channels read, over the budget of "
                          f"{options.max_samples:,} (GEARWATCH_MAX_SAMPLES): send a shorter record")


def _size(fh: IO[bytes]) -> int:
    here = fh.tell()
    end = fh.seek(0, io.SEEK_END)
    fh.seek(here)
    return end


def _read_wav(fh: IO[bytes], options: ReadOptions) -> _Raw:
    fh.seek(4)
    declared = int.from_bytes(fh.read(4), "little") + 8
    size = _size(fh)
    fh.seek(0)
    if declared > size + 1:  # a pad byte may be missing
        raise UnreadableRecord(f"the WAV file is truncated: its header declares {declared} bytes but the file has "
                               f"{size}; copy or export it again")
    try:
        import soundfile as sf
    except ImportError:  # pragma: no cover - soundfile is in the formats extra
        raise UnsupportedFormat("reading WAV needs the soundfile package: pip install 'gearwatch[formats]'") from None

    def opened() -> Any:
        fh.seek(0)
        try:
            return sf.SoundFile(fh)
        except (RuntimeError, sf.LibsndfileError) as exc:
            raise UnreadableRecord(f"the WAV file cannot be decoded ({exc}); it may be truncated: export it "
                                   "again") from None

    with opened() as f:
        fs, subtype, frames, nch = float(f.samplerate), f.subtype, int(f.frames), int(f.channels)
        info = f.extra_info if hasattr(f, "extra_info") else ""

    @cache
    def every() -> np.ndarray:  # float32 holds 24-bit PCM exactly
        with opened() as f:
            return f.read(dtype="float32", always_2d=True)

    def one(i: int) -> np.ndarray:  # a block at a time, so the other channels are never held
        out = np.empty(frames, dtype=np.float32)
        done = 0
        with opened() as f:
            for block in f.blocks(blocksize=WAV_BLOCK_FRAMES, dtype="float32", always_2d=True):
                out[done:done + block.shape[0]] = block[:, i]
                done += block.shape[0]
        return out[:done]

    fits = frames * nch <= options.max_samples
    # PCM is read as full-scale floats; float WAVs keep their physical values
    unit = "m/s^2" if subtype in ("FLOAT", "DOUBLE") else "full-scale"
    chans = [_Column(f"ch{i}", frames, (lambda i=i: np.ascontiguousarray(every()[:, i])) if fits else
                     (lambda i=i: one(i)), unit) for i in range(nch)]
    return _Raw(fs, chans, {"format": "wav", "wav_subtype": subtype, "wav_info": str(info)[:500]}, "wav")


def _check_numeric(dtype: np.dtype, where: str) -> None:
    if dtype.hasobject:
        raise UnreadableRecord(f"{where} holds Python objects (pickled), which gearwatch does not load: "
                               "save a numeric array")
    if dtype.kind not in "iufb":
        raise UnreadableRecord(f"{where} holds {dtype} data, not numbers: save the signals as a numeric array")


def _numeric_columns(arr: np.ndarray, where: str) -> list[tuple[str, np.ndarray, str]]:
    _check_numeric(arr.dtype, where)
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim == 1:
        return [("ch0", a, "m/s^2")]
    if a.ndim == 2:
        cols = a.T if a.shape[0] >= a.shape[1] else a
        return [(f"ch{i}", np.ascontiguousarray(c), "m/s^2") for i, c in enumerate(cols)]
    raise UnreadableRecord(f"{where} is {a.ndim}-dimensional: give one signal per column (samples x channels)")


@dataclass(frozen=True, slots=True)
class _NpyHeader:
    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype
    offset: int  # of the data, from the start of the file


def _npy_header(fh: IO[bytes], where: str) -> _NpyHeader:
    try:
        start = fh.tell()
        version = np.lib.format.read_magic(fh)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(fh)
    except (ValueError, OSError, EOFError, SyntaxError) as exc:
        raise UnreadableRecord(f"{where} cannot be read ({exc}); it may be truncated") from None
    return _NpyHeader(tuple(int(n) for n in shape), bool(fortran), dtype, fh.tell() - start)


def _npy_array(fh: IO[bytes], hdr: _NpyHeader, where: str) -> np.ndarray:
    """The whole array from a file positioned after its header (allocated as declared)."""
    count = math.prod(hdr.shape)
    out = np.empty(count, dtype=hdr.dtype)
    _read_into(fh, out, where)
    return out.reshape(hdr.shape, order="F" if hdr.fortran else "C")


def _read_into(fh: IO[bytes], out: np.ndarray, where: str) -> None:
    view = memoryview(out.reshape(-1).view(np.uint8))
    done = 0
    while done < view.nbytes:
        n = fh.readinto(view[done:done + (1 << 22)])
        if not n:
            raise UnreadableRecord(f"{where} is truncated: it declares {out.nbytes} bytes of data but holds {done}")
        done += n


def _npy_channel(fh: IO[bytes], hdr: _NpyHeader, i: int, where: str) -> np.ndarray:
    """Channel ``i`` of a 2-D array (a column when it has more rows than columns), reading the file
    a block at a time so the other channels are never held."""
    rows, cols = hdr.shape
    by_column = rows >= cols
    n, k = (rows, cols) if by_column else (cols, rows)  # samples, channels
    contiguous = by_column == hdr.fortran
    isz = hdr.dtype.itemsize
    out = np.empty(n, dtype=hdr.dtype)
    if contiguous:
        fh.seek(hdr.offset + i * n * isz)
        _read_into(fh, out, where)
        return out
    fh.seek(hdr.offset)
    step = max(1, (1 << 22) // (k * isz))
    for start in range(0, n, step):
        block = np.empty((min(step, n - start), k), dtype=hdr.dtype)
        _read_into(fh, block, where)
        out[start:start + block.shape[0]] = block[:, i]
    return out


def _npy_columns(fh: IO[bytes], hdr: _NpyHeader, key: str, options: ReadOptions,
                 where: str, whole: Callable[[], np.ndarray]) -> list[_Column]:
    """The channels of one array: read whole (``whole``, cached) when the file's channels fit the
    budget, else each channel on its own."""
    _check_numeric(hdr.dtype, where)
    if len(hdr.shape) == 1:
        return [_Column(key, hdr.shape[0], lambda: whole().astype(np.float64, copy=False))]
    if len(hdr.shape) != 2:
        raise UnreadableRecord(f"{where} is {len(hdr.shape)}-dimensional: give one signal per column "
                               "(samples x channels)")
    rows, cols = hdr.shape
    n, k = (rows, cols) if rows >= cols else (cols, rows)
    if n * k <= options.max_samples:
        arr = cache(lambda: _numeric_columns(whole(), where))
        return [_Column(f"{key}[{i}]" if key else f"ch{i}", n, lambda i=i: arr()[i][1]) for i in range(k)]
    return [_Column(f"{key}[{i}]" if key else f"ch{i}", n,
                    lambda i=i: _npy_channel(fh, hdr, i, where).astype(np.float64, copy=False))
            for i in range(k)]


def _read_npy(fh: IO[bytes], options: ReadOptions) -> _Raw:
    where = "the .npy file"
    hdr = _npy_header(fh, where)

    @cache
    def whole() -> np.ndarray:
        fh.seek(hdr.offset)
        return _npy_array(fh, hdr, where)

    cols = _npy_columns(fh, hdr, "", options, where, whole)
    if len(cols) == 1:
        cols = [_Column("ch0", cols[0].size, cols[0].load)]
    return _Raw(None, cols, {"format": "npy"}, "npy")


def _read_npz(fh: IO[bytes], options: ReadOptions) -> _Raw:
    try:
        z = zipfile.ZipFile(fh)
        members = z.infolist()
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise UnreadableRecord(f"the .npz file cannot be read ({exc}); it may be truncated") from None
    fs = None
    chans: list[_Column] = []
    for info in members:
        if info.is_dir() or not info.filename.endswith(".npy"):
            raise UnreadableRecord(f"the ZIP member {info.filename!r} is not a NumPy array (.npy): an .npz holds "
                                   "only arrays (numpy.savez); upload the record itself, not a ZIP of files")
        key, where = info.filename[:-4], f"array {info.filename[:-4]!r} in the .npz"

        def member(info: zipfile.ZipInfo = info) -> IO[bytes]:
            try:
                return z.open(info)
            except (zipfile.BadZipFile, NotImplementedError, RuntimeError) as exc:
                raise UnreadableRecord(f"the .npz member {info.filename!r} cannot be read ({exc})") from None

        with member() as m:
            hdr = _npy_header(m, where)
        if hdr.dtype.hasobject:
            raise UnreadableRecord(f"{where} holds Python objects (pickled): save numeric arrays")
        size = math.prod(hdr.shape)

        @cache
        def whole(member: Callable[[], IO[bytes]] = member, hdr: _NpyHeader = hdr, where: str = where) -> np.ndarray:
            with member() as m:
                m.seek(hdr.offset)
                return _npy_array(m, hdr, where)

        if key.lower() in ("fs", "fs_hz", "sample_rate", "samplerate") and size == 1:
            if hdr.dtype.kind in "iuf":
                fs = float(whole().reshape(-1)[0])
            continue
        if hdr.dtype.kind not in "iuf":
            continue
        if len(hdr.shape) == 1 and size >= MIN_SAMPLES:
            chans.append(_Column(key, size, lambda whole=whole: whole().astype(np.float64, copy=False)))
        elif len(hdr.shape) == 2 and min(hdr.shape) >= 1 and max(hdr.shape) >= MIN_SAMPLES:
            stream = _Seekable(member)
            chans += _npy_columns(stream, hdr, key, options, where, whole)
    if not chans:
        raise UnreadableRecord("the .npz file holds no numeric signal of >= 16 samples")
    return _Raw(fs, chans, {"format": "npz"}, "npz")


class _Seekable(io.RawIOBase):
    """A ZIP member opened afresh for each channel read from it (a member's stream only seeks
    forward cheaply)."""

    def __init__(self, member: Callable[[], IO[bytes]]) -> None:
        self._member, self._fh = member, None

    def seek(self, pos: int, whence: int = 0) -> int:
        if self._fh is not None:
            self._fh.close()
        self._fh = self._member()
        return self._fh.seek(pos, whence)

    def readinto(self, buffer: Any) -> int:
        assert self._fh is not None
        return self._fh.readinto(buffer)


@dataclass(frozen=True, slots=True)
class _Var:
    """A named numeric variable of a MAT or HDF5 file, read only on demand: ``load`` the whole,
    ``channel(i)`` one channel of a 2-D one (a column when it has more rows than columns)."""

    name: str
    shape: tuple[int, ...]
    load: Callable[[], np.ndarray]
    channel: Callable[[int], np.ndarray] | None = None


def _from_variables(items: list[_Var], fmt: str) -> _Raw:
    """Signals: numeric arrays of >= 1000 samples, in file order; scalars named like fs or rpm are metadata."""
    fs, meta, chans = None, {"format": fmt}, []
    for var in items:
        size = math.prod(var.shape)
        low = var.name.lower()
        if size == 1:
            v = float(np.asarray(var.load()).reshape(-1)[0])
            if re.search(r"(^|_)(fs|samplerate|sample_rate|sampling_rate)$", low):
                fs = v
            elif "rpm" in low:
                meta["speed_rpm"] = v
            continue
        if len(var.shape) == 2 and min(var.shape) > 1:
            n, k = max(var.shape), min(var.shape)
            if n < 1000:
                continue
            if var.channel is None:  # the format reads the variable whole
                whole = cache(lambda var=var: _numeric_columns(var.load(), f"variable {var.name!r}"))
                chans += [_Column(f"{var.name}[{i}]", n, lambda i=i, whole=whole: whole()[i][1], cost=size)
                          for i in range(k)]
            else:
                chans += [_Column(f"{var.name}[{i}]", n, lambda i=i, var=var: var.channel(i).astype(np.float64))
                          for i in range(k)]
        elif size >= 1000:
            chans.append(_Column(var.name, size, lambda var=var: var.load().reshape(-1).astype(np.float64)))
    if not chans:
        raise UnreadableRecord(f"the {fmt} file holds no numeric signal of >= 1000 samples")
    return _Raw(fs, chans, meta, fmt)


MAT_NUMERIC = {"double", "single", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64"}


def _read_mat5(fh: IO[bytes], options: ReadOptions) -> _Raw:
    from scipy.io import loadmat, whosmat

    def bad(exc: Exception) -> UnreadableRecord:
        return UnreadableRecord(f"the .mat file cannot be read ({exc}); save it as MATLAB v5 or v7.3")

    _check_mat5_inflation(fh, options)
    try:
        fh.seek(0)
        listing = whosmat(fh)
    except (ValueError, TypeError, OSError, EOFError, zlib.error) as exc:
        raise bad(exc) from None
    items = []
    for name, shape, cls in listing:
        if cls not in MAT_NUMERIC or name.startswith("__"):
            continue

        def load(name: str = name) -> np.ndarray:
            try:
                fh.seek(0)
                return np.asarray(loadmat(fh, squeeze_me=True, mat_dtype=False, variable_names=[name])[name])
            except (ValueError, TypeError, OSError, EOFError, zlib.error, KeyError) as exc:
                raise bad(exc) from None

        # squeeze_me drops the unit dimensions, as the variable is loaded
        items.append(_Var(name, tuple(int(n) for n in shape if n != 1) or (1,), cache(load)))
    return _from_variables(items, "mat")


def _check_mat5_inflation(fh: IO[bytes], options: ReadOptions) -> None:
    """Decompress every zlib element of a MAT v5 file without keeping it and refuse one that
    inflates beyond what the sample budget can hold (8 bytes a sample, and its headers): the
    reader would otherwise allocate what the element's inner tag claims."""
    cap = options.max_samples * 8 + (1 << 16)
    fh.seek(126)
    endian = "<" if fh.read(2) == b"IM" else ">"
    fh.seek(128)
    while len(tag := fh.read(8)) == 8:
        mdtype, nbytes = struct.unpack(endian + "II", tag)
        if mdtype >> 16:  # a small data element: data inside the tag
            continue
        if mdtype != 15:  # miCOMPRESSED
            fh.seek(nbytes + (-nbytes % 8), io.SEEK_CUR)
            continue
        inflate, out, left = zlib.decompressobj(), 0, nbytes
        while left > 0 and not inflate.eof:
            chunk = fh.read(min(left, 1 << 16))
            if not chunk:
                break
            left -= len(chunk)
            try:
                while chunk and not inflate.eof:
                    out += len(inflate.decompress(chunk, 1 << 20))
                    chunk = inflate.unconsumed_tail
                    if out > cap:
                        raise RecordTooLarge(f"a compressed variable of the .mat file inflates to more than {cap:,} "
                                             f"bytes, over the sample budget of {options.max_samples:,} "
                                             "(GEARWATCH_MAX_SAMPLES): save a shorter record")
            except zlib.error:
                return  # scipy reports the damage with its own words
        fh.seek(left, io.SEEK_CUR)


def _read_hdf5(fh: IO[bytes], options: ReadOptions, matlab: bool) -> _Raw:
    try:
        import h5py
    except ImportError:  # pragma: no cover
        raise UnsupportedFormat("reading HDF5 / MATLAB v7.3 needs h5py: pip install 'gearwatch[formats]'") from None
    fh.seek(0)
    try:
        f = h5py.File(fh, "r")  # the uploaded file through h5py's file-object driver, nothing else
    except OSError as exc:
        raise UnreadableRecord(f"the HDF5 file cannot be read ({exc}); it may be truncated") from None
    try:
        datasets = _hdf5_datasets(f)
        attrs: dict[str, float] = {}
        for k in f.attrs:
            a = f.attrs.get_id(k)
            if a.shape in ((), (1,)) and a.dtype.kind in "iuf":
                attrs[k] = float(np.asarray(f.attrs[k]).reshape(-1)[0])
    except BaseException as exc:
        f.close()
        if isinstance(exc, OSError):
            raise UnreadableRecord(f"the HDF5 file cannot be read ({exc}); it may be truncated") from None
        raise
    items = []
    for name, ds in datasets:
        def load(ds: Any = ds) -> np.ndarray:
            _check_hdf5_chunks(ds, options)
            try:
                return ds[()]
            except OSError as exc:
                raise UnreadableRecord(f"the HDF5 dataset {ds.name!r} cannot be read ({exc})") from None

        def channel(i: int, ds: Any = ds) -> np.ndarray:
            _check_hdf5_chunks(ds, options)
            try:
                return ds[:, i] if ds.shape[0] >= ds.shape[1] else ds[i, :]
            except OSError as exc:
                raise UnreadableRecord(f"the HDF5 dataset {ds.name!r} cannot be read ({exc})") from None

        items.append(_Var(name.split("/")[-1], tuple(int(n) for n in ds.shape), cache(load),
                          channel if len(ds.shape) == 2 else None))
    items += [_Var(k, (1,), lambda v=v: np.asarray(v)) for k, v in attrs.items()]
    try:
        raw = _from_variables(items, "mat73" if matlab else "hdf5")
    except BaseException:
        f.close()
        raise
    # the file stays open while the channels are read (closed once the record is built)
    return _Raw(raw.fs_hz, raw.channels, raw.metadata, raw.fmt, f.close)


def _hdf5_datasets(f: Any) -> list[tuple[str, Any]]:
    """The numeric datasets of an open HDF5 file, in file order, after refusing (one message,
    whatever the target) every external link, external raw storage and virtual dataset, and any
    filter that is not built in; no data is read here."""
    import h5py

    links: list[str] = []
    f.visit_links(links.append)  # every link, followed through hard links only
    for name in links:
        if isinstance(f.get(name, getlink=True), h5py.ExternalLink):
            raise UnreadableRecord(HDF5_OUTSIDE)
    out: list[tuple[str, Any]] = []

    def visit(name: str, obj: Any) -> None:
        if not isinstance(obj, h5py.Dataset):
            return
        plist = obj.id.get_create_plist()
        if obj.is_virtual or plist.get_external_count() > 0:
            raise UnreadableRecord(HDF5_OUTSIDE)
        for i in range(plist.get_nfilters()):
            code = plist.get_filter(i)[0]
            if code not in HDF5_FILTERS:
                raise UnreadableRecord(f"the HDF5 dataset {obj.name!r} uses filter {code}, which gearwatch does not "
                                       "decode: save it uncompressed or with gzip")
        if obj.dtype.kind in "iuf":
            out.append((name, obj))

    f.visititems(visit)
    return out


def _check_hdf5_chunks(ds: Any, options: ReadOptions) -> None:
    """Refuse a deflate-compressed dataset with a chunk that inflates past its declared size:
    HDF5's deflate filter grows its buffer until the stream ends, so a declared shape alone does
    not bound it. Each stored chunk is inflated here into at most its size plus one byte."""
    import h5py

    plist = ds.id.get_create_plist()
    if plist.get_layout() != h5py.h5d.CHUNKED or not any(plist.get_filter(i)[0] == 1
                                                          for i in range(plist.get_nfilters())):
        return
    limit = math.prod(ds.chunks) * ds.dtype.itemsize
    for i in range(ds.id.get_num_chunks()):
        _, raw = ds.id.read_direct_chunk(ds.id.get_chunk_info(i).chunk_offset)
        try:
            inflated = len(zlib.decompressobj().decompress(raw, limit + 1))
        except zlib.error:
            continue  # not deflated (a filter skipped for this chunk) or damaged: HDF5 says which
        if inflated > limit:
            raise RecordTooLarge(f"a compressed chunk of the HDF5 dataset {ds.name!r} inflates past its declared "
                                 f"{limit:,} bytes: the file is crafted or damaged; save it again")


def _read_tdms(fh: IO[bytes], options: ReadOptions) -> _Raw:
    try:
        from nptdms import TdmsFile
    except ImportError:  # pragma: no cover
        raise UnsupportedFormat("reading TDMS needs npTDMS: pip install 'gearwatch[formats]'") from None
    try:
        tdms = TdmsFile.open(fh)  # the metadata only; each channel's data when it is read
        found = [(g, ch, len(ch)) for g in tdms.groups() for ch in g.channels()]
    except Exception as exc:  # npTDMS raises plain exceptions for damaged files
        raise UnreadableRecord(f"the TDMS file cannot be read ({type(exc).__name__}: {exc})") from None
    chans, fs, meta = [], None, {"format": "tdms"}

    def load(ch: Any) -> np.ndarray:
        try:
            return ch[:].astype(np.float64)
        except Exception as exc:
            raise UnreadableRecord(f"the TDMS channel {ch.path} cannot be read ({type(exc).__name__}: {exc})") from None

    for group, ch, n in found:
        if ch.dtype is None or np.dtype(ch.dtype).kind not in "iuf" or n < MIN_SAMPLES:
            continue
        props = ch.properties
        inc = props.get("wf_increment")
        if inc and fs is None:
            fs = 1.0 / float(inc)
        unit = str(props.get("unit_string", "m/s^2") or "m/s^2")
        chans.append(_Column(f"{group.name}/{ch.name}", n, lambda ch=ch: load(ch), unit))
    if not chans:
        raise UnreadableRecord("the TDMS file holds no numeric channel")
    return _Raw(fs, chans, meta, "tdms")


def _read_uff(fh: IO[bytes], options: ReadOptions) -> _Raw:
    try:
        import pyuff
    except ImportError:  # pragma: no cover
        raise UnsupportedFormat("reading UFF needs pyuff: pip install 'gearwatch[formats]'") from None
    fd, tmp = tempfile.mkstemp(suffix=".uff")
    try:
        with os.fdopen(fd, "wb") as out:
            if fh.seekable():
                fh.seek(0)
            shutil.copyfileobj(fh, out, 1 << 20)
        try:
            sets = pyuff.UFF(tmp).read_sets()
        except Exception as exc:  # pyuff raises plain exceptions
            raise UnreadableRecord(f"the UFF file cannot be read ({type(exc).__name__}: {exc})") from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    if isinstance(sets, dict):
        sets = [sets]
    chans, fs = [], None
    for i, s in enumerate(sets):
        if s.get("type") != 58:
            continue
        y = np.real(np.asarray(s.get("data"), dtype=complex)).astype(np.float64)
        x = np.asarray(s.get("x"), dtype=float)
        if y.size < MIN_SAMPLES:
            continue
        if fs is None and x.size > 1 and x[1] > x[0]:
            fs = 1.0 / float(x[1] - x[0])
        unit = {1: "m/s^2"}.get(s.get("ordinate_spec_data_type"), "m/s^2")
        chans.append(_eager(str(s.get("id1") or f"set{i}"), y, unit))
    if not chans:
        raise UnreadableRecord("the UFF file holds no dataset 58 (function at nodal DOF) with samples")
    return _Raw(fs, chans, {"format": "uff"}, "uff")


def _text_pieces(fh: IO[bytes]) -> Iterator[str]:
    """The text of a record in pieces of whole lines (about ``TEXT_PIECE_CHARS`` each), so a parse
    never holds more of the text than a piece, nor a line longer than ``MAX_LINE_CHARS``."""
    if fh.seekable():
        fh.seek(0)
    text = io.TextIOWrapper(fh, encoding="utf-8", errors="replace", newline=None)
    rest = ""
    try:
        while piece := text.read(TEXT_PIECE_CHARS):
            piece = rest + piece
            cut = piece.rfind("\n") + 1
            rest = piece[cut:]
            if len(rest) > MAX_LINE_CHARS:
                raise UnreadableRecord(f"the text file has a line of more than {MAX_LINE_CHARS} characters: a "
                                       "record holds one sample of each channel per line")
            if cut:
                yield piece[:cut]
        if rest:
            yield rest
    finally:
        text.detach()


def _data_lines(piece: str, n: int) -> tuple[list[str], int]:
    """The first ``n`` data lines of ``piece`` (no blank or ``#`` comment lines) and where the
    first one ends."""
    out: list[str] = []
    pos, first_end = 0, 0
    while pos < len(piece) and len(out) < n:
        nl = piece.find("\n", pos)
        end = len(piece) if nl < 0 else nl + 1
        line = piece[pos:end].strip()
        if line and not line.startswith("#"):
            out.append(line)
            first_end = first_end or end
        pos = end
    return out, first_end


def _read_text(fh: IO[bytes], options: ReadOptions) -> _Raw:
    pieces = _text_pieces(fh)
    try:
        return _parse_text(pieces, options)
    finally:  # while the file is open: the pieces' text wrapper detaches from it
        pieces.close()


def _parse_text(pieces: Iterator[str], options: ReadOptions) -> _Raw:
    """Rows parsed a piece at a time, so memory follows the samples kept, not the text. When the
    columns together pass the budget, only the vibration and tacho columns (and a time column)
    are kept from then on."""
    piece = next(pieces, "")
    lines, first_end = _data_lines(piece, 21)
    if not lines:
        raise UnreadableRecord("the text file has no data lines")
    delim = _delimiter(lines[1:] or lines[:1])
    cells = lines[0].split(delim) if delim else lines[0].split()
    has_header = any(_not_number(c) for c in cells)
    names = [c.strip().strip('"') or f"ch{i}" for i, c in enumerate(cells)] if has_header else None
    decimal_comma = delim == ";" and any(re.search(r"\d,\d", ln) for ln in lines[1:] or lines)
    body: Iterator[str] = chain([piece[first_end:] if has_header else piece], pieces)
    blocks: list[np.ndarray] = []
    keep: list[int] | None = None  # the data columns kept, once the budget forces a choice
    rows = 0
    ncol: int | None = None
    time_idx: int | None = None
    for text in body:
        block = _parse_rows(text.replace(",", ".") if decimal_comma else text, delim, ncol)
        if block.shape[0] == 0:
            continue
        if ncol is None:
            ncol = block.shape[1]
            names = names if names and len(names) == ncol else [f"ch{i}" for i in range(ncol)]
            time_idx = next((i for i, n in enumerate(names)
                             if re.match(r"^(t|time)(\b|_|\s|\[|\()", n.strip().lower())), None)
        rows += block.shape[0]
        data_cols = [i for i in range(ncol) if i != time_idx]
        if keep is None and rows * len(data_cols) > options.max_samples and len(data_cols) > 1:
            blocks.append(block)
            columns = [_Column(names[i], rows, lambda i=i: np.concatenate([b[:, i] for b in blocks]))
                       for i in data_cols]
            v, t = _roles(columns, options)
            keep = [data_cols[i] for i in (v, t) if i is not None]
            blocks = [b[:, keep + ([time_idx] if time_idx is not None else [])] for b in blocks]
            del columns
        elif keep is not None:
            blocks.append(block[:, keep + ([time_idx] if time_idx is not None else [])])
        else:
            blocks.append(block)
        read = len(data_cols) if keep is None else len(keep)
        if rows * read > options.max_samples:
            raise _over_budget(rows * read, options, "the text file")
    if ncol is None or names is None:
        raise UnreadableRecord("the text file has no data lines")
    kept = [i for i in range(ncol) if i != time_idx] if keep is None else keep
    order = list(range(ncol)) if keep is None else kept + ([time_idx] if time_idx is not None else [])
    fs = None
    meta: dict[str, Any] = {"format": "csv"}
    if keep is not None:
        meta["channels_not_read"] = [names[i] for i in range(ncol) if i not in keep and i != time_idx]
    arr = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
    blocks = []  # the pieces go as soon as they are joined
    pos = {c: j for j, c in enumerate(order)}
    if time_idx is not None and arr.shape[0] > 2:
        t = arr[:, pos[time_idx]]
        step = (t[-1] - t[0]) / (t.size - 1)
        # evenly spaced within a quarter sample (printed times are rounded, so steps jitter a little)
        if step > 0 and np.max(np.abs(t - (t[0] + step * np.arange(t.size)))) < 0.25 * step:
            fs = 1.0 / step
            if abs(fs - round(fs)) < 1e-6 * fs:
                fs = float(round(fs))  # the time column's rounding, not a fractional rate
            if "ms" in names[time_idx].lower():
                fs *= 1000.0
        else:
            raise UnreadableRecord(f"the time column {names[time_idx]!r} is not evenly spaced: resample the record "
                                   "or drop the column and give --fs")
    chans = [_eager(names[i], np.ascontiguousarray(arr[:, pos[i]])) for i in kept]
    return _Raw(fs, chans, meta, "csv")


def _parse_rows(text: str, delim: str | None, ncol: int | None) -> np.ndarray:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # a piece of comment lines only: no rows
            block = np.loadtxt(io.StringIO(text), delimiter=delim, dtype=np.float64, ndmin=2, comments="#")
    except ValueError as exc:
        msg = str(exc)
        if "number of columns" in msg or "the number of columns changed" in msg.lower():
            raise UnreadableRecord(f"the text file is ragged ({msg}): every row needs the same number of columns") from None
        raise UnreadableRecord(f"the text file has a cell that is not a number ({msg}): keep only numbers below "
                               "one header row") from None
    if ncol is not None and block.shape[1] != ncol:
        raise UnreadableRecord(f"the text file is ragged (the number of columns changed from {ncol} to "
                               f"{block.shape[1]}): every row needs the same number of columns")
    return block


def _delimiter(lines: list[str]) -> str | None:
    """The separator found in every sample line, preferring ';', tab, ','; None for whitespace.
    (A ragged file is then caught by the parser's column count.)"""
    for d in (";", "\t", ","):
        if all(d in ln for ln in lines):
            return d
    return None


def _not_number(cell: str) -> bool:
    try:
        float(cell.strip().strip('"').replace(",", "."))
        return False
    except ValueError:
        return bool(cell.strip())


def _roles(columns: list[_Column], options: ReadOptions) -> tuple[int, int | None]:
    """(vibration, tacho) among ``columns`` as :func:`dsp.recording.build_recording` assigns them
    (named ones, else the first pulse train is the tacho and the first other column the vibration),
    loading one column at a time."""
    names = [c.name for c in columns]
    try:
        v = None if options.vibration is None else channel_index(names, options.vibration, "vibration")
        t = None if options.tacho is None else channel_index(names, options.tacho, "tacho")
    except UnknownChannel as exc:
        raise ChannelNotFound(str(exc)) from None
    if t is None:
        t = next((i for i, c in enumerate(columns) if i != v and is_pulse_train(c.load())), None)
    if v is None:
        v = next((i for i in range(len(columns)) if i != t), None)
        if v is None:
            raise UnreadableRecord("the only channel is a pulse train (a tacho): give a file with a vibration channel")
    return v, t


def _select(raw: _Raw, options: ReadOptions) -> tuple[list[_Column], dict[str, Any]]:
    """The channels to read: all of them when they fit the budget, else the vibration and the tacho
    alone (checked against the budget before either is read)."""
    cols = raw.channels
    if sum(c.samples_allocated for c in cols) <= options.max_samples:
        return cols, raw.metadata
    label = f"the {raw.fmt} record"
    smallest = sum(sorted(c.samples_allocated for c in cols)[:2])  # the least a vibration and a tacho take
    if smallest > options.max_samples:
        raise _over_budget(smallest, options, label)
    for c in cols:  # a column looked at while finding the roles is read too
        if c.samples_allocated > options.max_samples:
            raise _over_budget(c.samples_allocated, options, label)
    v, t = _roles(cols, options)
    chosen = [i for i in (v, t) if i is not None]
    need = sum(cols[i].samples_allocated for i in chosen)
    if need > options.max_samples:
        raise _over_budget(need, options, label)
    meta = dict(raw.metadata)
    meta["channels_not_read"] = [c.name for i, c in enumerate(cols) if i not in chosen]
    return [cols[i] for i in chosen], meta


def _to_recording(raw: _Raw, options: ReadOptions) -> Recording:
    try:
        return _recording(raw, options)
    finally:
        if raw.close is not None:
            raw.close()


def _recording(raw: _Raw, options: ReadOptions) -> Recording:
    fs = raw.fs_hz
    if options.fs_hz is not None:
        if raw.fs_hz is not None and not options.force_fs and not math.isclose(raw.fs_hz, options.fs_hz, rel_tol=FS_AGREE):
            raise FsMismatch(f"fs={options.fs_hz:g} disagrees with the {raw.fmt} file's own {raw.fs_hz:g} Hz: drop fs "
                             "to use the file's, or force yours (--force-fs on the command line, force_fs=true in the API)")
        fs = options.fs_hz
    if fs is None:
        raise MissingParameter(f"the {raw.fmt} record does not carry its sampling rate: give fs "
                               "(--fs HZ on the command line, the form field fs in the API)")
    if not (math.isfinite(fs) and fs > 0):
        raise MissingParameter(f"fs={fs!r} must be a positive sampling rate in Hz")
    lo, hi = FS_BOUNDS_HZ
    if not lo <= fs <= hi:
        source = "given" if options.fs_hz is not None else f"carried by the {raw.fmt} file"
        raise UnreadableRecord(f"fs={fs!r} ({source}) is outside its bounds: fs must be from {lo:g} to {hi:g} Hz")
    if not raw.channels:
        raise UnreadableRecord(f"the {raw.fmt} record holds no channel")
    columns, metadata = _select(raw, options)
    # a reader or _select that left channels out kept the vibration first, then the tacho
    selected = "channels_not_read" in metadata
    channels = []
    for col in columns:
        unit = (options.unit or "m/s^2") if col.unit == "full-scale" else col.unit
        channels.append(Channel(col.name, col.load(), unit))
    try:
        rec = build_recording(fs, channels, vibration=0 if selected else options.vibration,
                              tacho=(1 if len(columns) > 1 else None) if selected else options.tacho,
                              metadata=metadata)
        unit = options.unit or rec.channels[rec.vibration].unit
        vib = rec.channels[rec.vibration]
        # the analysis works in float64; other channels (a tacho) may stay as read
        converted = to_m_s2(vib.data.astype(np.float64, copy=False), unit, options.sensitivity_v_per_m_s2)
        if converted is not vib.data:
            chans = list(rec.channels)
            chans[rec.vibration] = Channel(vib.name, converted, "m/s^2")
            rec = Recording(rec.fs_hz, tuple(chans), rec.vibration, rec.tacho, rec.candidates, rec.metadata)
    except UnknownChannel as exc:
        raise ChannelNotFound(str(exc)) from None
    except DSPError as exc:
        raise UnreadableRecord(str(exc)) from None
    return rec
