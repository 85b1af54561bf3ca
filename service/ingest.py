"""Read vibration records as users have them, into one :class:`dsp.recording.Recording`.

Formats, sniffed by content first and by name second: WAV (PCM 16/24/32 and float, soundfile),
CSV/TXT (comma, semicolon, tab or whitespace; with or without header; a time column gives fs),
NumPy .npy/.npz (``allow_pickle=False``), MATLAB .mat v5 (scipy.io) and v7.3 (h5py), NI TDMS
(npTDMS), UFF/UNV dataset 58 (pyuff), HDF5 (h5py); any of them gzip-compressed, with the
decompressed size capped. Every failure is an :class:`IngestError` subclass whose message says
what to do; the API maps them to 413, 415 and 422.
"""

from __future__ import annotations

import gzip
import io
import math
import os
import re
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dsp.errors import DSPError, UnknownChannel
from dsp.recording import Channel, Recording, build_recording, to_m_s2

from service.errors import ServiceError

MAX_RECORD_BYTES = 512 * 1024 * 1024  # decompressed
MIN_SAMPLES = 16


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


@dataclass(frozen=True, slots=True)
class ReadOptions:
    """What the user tells the reader: ``fs_hz`` where the format lacks it, channel roles (index or
    name), the vibration unit and a sensitivity for volts, and metadata to attach."""

    fs_hz: float | None = None
    vibration: int | str | None = None
    tacho: int | str | None = None
    unit: str | None = None
    sensitivity_v_per_m_s2: float | None = None
    max_bytes: int = MAX_RECORD_BYTES


@dataclass(frozen=True, slots=True)
class _Raw:
    fs_hz: float | None
    channels: list[tuple[str, np.ndarray, str]]  # name, data, unit
    metadata: dict[str, Any]
    fmt: str


def read_record(path: str | Path, options: ReadOptions | None = None) -> Recording:
    """Read ``path`` into a validated Recording (see the module docstring)."""
    p = Path(path)
    try:
        size = p.stat().st_size
    except FileNotFoundError:
        raise UnreadableRecord(f"{str(p)!r} does not exist") from None
    if p.is_dir():
        raise UnreadableRecord(f"{str(p)!r} is a directory; give a record file")
    options = options or ReadOptions()
    if size > options.max_bytes:
        raise RecordTooLarge(f"{str(p)!r} is {size} bytes, over the {options.max_bytes}-byte limit")
    with open(p, "rb") as fh:
        data = fh.read()
    return read_bytes(data, p.name, options)


def read_bytes(data: bytes, name: str = "", options: ReadOptions | None = None) -> Recording:
    options = options or ReadOptions()
    if not data:
        raise UnreadableRecord(f"{name or 'the upload'} is empty (0 bytes): give a record file")
    fmt_name = name.lower()
    if data[:2] == b"\x1f\x8b":
        data = _gunzip(data, options.max_bytes, name)
        fmt_name = re.sub(r"\.gz$", "", fmt_name)
    raw = _dispatch(data, fmt_name, options)
    return _to_recording(raw, options)


def _gunzip(data: bytes, limit: int, name: str) -> bytes:
    out = io.BytesIO()
    try:
        with gzip.GzipFile(fileobj=io.BytesIO(data)) as gz:
            while chunk := gz.read(1 << 20):
                out.write(chunk)
                if out.tell() > limit:
                    raise RecordTooLarge(f"{name or 'the upload'} decompresses to more than {limit} bytes; "
                                         "split the record or send it uncompressed")
    except (OSError, EOFError) as exc:
        raise UnreadableRecord(f"{name or 'the upload'} is a damaged gzip file ({exc}); compress it again") from None
    return out.getvalue()


def _dispatch(data: bytes, name: str, options: ReadOptions) -> _Raw:
    head = data[:512]
    if head[:4] == b"RIFF" and head[8:12] == b"WAVE":
        return _read_wav(data)
    if head.startswith(b"\x93NUMPY"):
        return _read_npy(data)
    if head[:4] == b"PK\x03\x04":
        return _read_npz(data)
    if head.startswith(b"MATLAB 7.3 MAT-file") or head.startswith(b"\x89HDF\r\n\x1a\n"):
        return _read_hdf5(data, matlab=head.startswith(b"MATLAB"))
    if head.startswith(b"MATLAB 5.0 MAT-file") or name.endswith(".mat"):
        return _read_mat5(data)
    if head[:4] == b"TDSm":
        return _read_tdms(data)
    text_like = _is_text(head)
    if text_like and re.match(rb"\s*-1\s*\n\s*58\b", data[:200]):
        return _read_uff(data)
    if name.endswith((".wav", ".npy", ".npz", ".tdms", ".h5", ".hdf5", ".uff", ".unv")):
        raise UnreadableRecord(f"{name!r} does not hold what its name says (unrecognised content): the file is "
                               "damaged or mislabelled")
    if text_like:
        return _read_text(data, options)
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


def _read_wav(data: bytes) -> _Raw:
    declared = int.from_bytes(data[4:8], "little") + 8
    if declared > len(data) + 1:  # a pad byte may be missing
        raise UnreadableRecord(f"the WAV file is truncated: its header declares {declared} bytes but the file has "
                               f"{len(data)}; copy or export it again")
    try:
        import soundfile as sf
    except ImportError:  # pragma: no cover - soundfile is in the formats extra
        raise UnsupportedFormat("reading WAV needs the soundfile package: pip install 'gearwatch[formats]'") from None
    try:
        with sf.SoundFile(io.BytesIO(data)) as f:
            frames = f.read(dtype="float32", always_2d=True)  # float32 holds 24-bit PCM exactly
            fs = float(f.samplerate)
            subtype = f.subtype
            info = f.extra_info if hasattr(f, "extra_info") else ""
    except (RuntimeError, sf.LibsndfileError) as exc:
        raise UnreadableRecord(f"the WAV file cannot be decoded ({exc}); it may be truncated: export it again") from None
    # PCM is read as full-scale floats; float WAVs keep their physical values
    unit = "m/s^2" if subtype in ("FLOAT", "DOUBLE") else "full-scale"
    chans = [(f"ch{i}", np.ascontiguousarray(frames[:, i]), unit) for i in range(frames.shape[1])]
    return _Raw(fs, chans, {"format": "wav", "wav_subtype": subtype, "wav_info": str(info)[:500]}, "wav")


def _numeric_columns(arr: np.ndarray, where: str) -> list[tuple[str, np.ndarray, str]]:
    if arr.dtype == object or arr.dtype.kind not in "iufb":
        raise UnreadableRecord(f"{where} holds {arr.dtype} data, not numbers: save the signals as a numeric array")
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim == 1:
        return [("ch0", a, "m/s^2")]
    if a.ndim == 2:
        cols = a.T if a.shape[0] >= a.shape[1] else a
        return [(f"ch{i}", np.ascontiguousarray(c), "m/s^2") for i, c in enumerate(cols)]
    raise UnreadableRecord(f"{where} is {a.ndim}-dimensional: give one signal per column (samples x channels)")


def _read_npy(data: bytes) -> _Raw:
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except ValueError as exc:
        if "pickle" in str(exc).lower():
            raise UnreadableRecord("the .npy file holds Python objects (pickled), which gearwatch does not load: "
                                   "save a numeric array") from None
        raise UnreadableRecord(f"the .npy file cannot be read ({exc}); it may be truncated") from None
    except (OSError, EOFError) as exc:
        raise UnreadableRecord(f"the .npy file cannot be read ({exc}); it may be truncated") from None
    return _Raw(None, _numeric_columns(arr, "the .npy file"), {"format": "npy"}, "npy")


def _read_npz(data: bytes) -> _Raw:
    try:
        z = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise UnreadableRecord(f"the .npz file cannot be read ({exc}); it may be truncated") from None
    fs = None
    chans: list[tuple[str, np.ndarray, str]] = []
    with z:
        for key in z.files:
            try:
                arr = z[key]
            except ValueError:
                raise UnreadableRecord(f"array {key!r} in the .npz holds Python objects (pickled): save numeric arrays") from None
            if key.lower() in ("fs", "fs_hz", "sample_rate", "samplerate") and arr.size == 1:
                fs = float(arr)
                continue
            if arr.dtype.kind in "iuf" and arr.ndim == 1 and arr.size >= MIN_SAMPLES:
                chans.append((key, arr.astype(np.float64), "m/s^2"))
            elif arr.dtype.kind in "iuf" and arr.ndim == 2 and min(arr.shape) >= 1 and max(arr.shape) >= MIN_SAMPLES:
                chans += [(f"{key}[{i}]", c, u) for i, (_, c, u) in enumerate(_numeric_columns(arr, f"array {key!r}"))]
    if not chans:
        raise UnreadableRecord("the .npz file holds no numeric signal of >= 16 samples")
    return _Raw(fs, chans, {"format": "npz"}, "npz")


def _read_mat5(data: bytes) -> _Raw:
    from scipy.io import loadmat

    try:
        mat = loadmat(io.BytesIO(data), squeeze_me=True, mat_dtype=False)
    except (ValueError, TypeError, OSError) as exc:
        raise UnreadableRecord(f"the .mat file cannot be read ({exc}); save it as MATLAB v5 or v7.3") from None
    return _from_named_arrays([(k, v) for k, v in mat.items() if not k.startswith("__")], "mat")


def _from_named_arrays(items: list[tuple[str, Any]], fmt: str) -> _Raw:
    """Signals: numeric arrays of >= 1000 samples, in file order; scalars named like fs or rpm are metadata."""
    fs, meta, chans = None, {"format": fmt}, []
    for key, value in items:
        arr = np.asarray(value) if not isinstance(value, np.ndarray) else value
        if arr.dtype.kind not in "iuf":
            continue
        low = key.lower()
        if arr.size == 1:
            v = float(arr.reshape(-1)[0])
            if re.search(r"(^|_)(fs|samplerate|sample_rate|sampling_rate)$", low):
                fs = v
            elif "rpm" in low:
                meta["speed_rpm"] = v
            continue
        if arr.ndim == 2 and min(arr.shape) > 1:
            for i, (_, c, u) in enumerate(_numeric_columns(arr, f"variable {key!r}")):
                if c.size >= 1000:
                    chans.append((f"{key}[{i}]", c, u))
        elif arr.size >= 1000:
            chans.append((key, arr.reshape(-1).astype(np.float64), "m/s^2"))
    if not chans:
        raise UnreadableRecord(f"the {fmt} file holds no numeric signal of >= 1000 samples")
    return _Raw(fs, chans, meta, fmt)


def _read_hdf5(data: bytes, matlab: bool) -> _Raw:
    try:
        import h5py
    except ImportError:  # pragma: no cover
        raise UnsupportedFormat("reading HDF5 / MATLAB v7.3 needs h5py: pip install 'gearwatch[formats]'") from None
    items: list[tuple[str, Any]] = []
    attrs: dict[str, Any] = {}
    try:
        with h5py.File(io.BytesIO(data), "r") as f:
            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset) and obj.dtype.kind in "iuf":
                    items.append((name.split("/")[-1], obj[()]))
            f.visititems(visit)
            for k, v in f.attrs.items():
                attrs[k] = v
    except OSError as exc:
        raise UnreadableRecord(f"the HDF5 file cannot be read ({exc}); it may be truncated") from None
    fmt = "mat73" if matlab else "hdf5"
    for k, v in attrs.items():
        arr = np.asarray(v)
        if arr.dtype.kind in "iuf" and arr.size == 1:
            items.append((k, arr))
    return _from_named_arrays(items, fmt)


def _read_tdms(data: bytes) -> _Raw:
    try:
        from nptdms import TdmsFile
    except ImportError:  # pragma: no cover
        raise UnsupportedFormat("reading TDMS needs npTDMS: pip install 'gearwatch[formats]'") from None
    try:
        tdms = TdmsFile.read(io.BytesIO(data))
    except Exception as exc:  # npTDMS raises plain exceptions for damaged files
        raise UnreadableRecord(f"the TDMS file cannot be read ({type(exc).__name__}: {exc})") from None
    chans, fs, meta = [], None, {"format": "tdms"}
    for group in tdms.groups():
        for ch in group.channels():
            arr = ch[:]
            if arr.dtype.kind not in "iuf" or arr.size < MIN_SAMPLES:
                continue
            props = ch.properties
            inc = props.get("wf_increment")
            if inc and fs is None:
                fs = 1.0 / float(inc)
            unit = str(props.get("unit_string", "m/s^2") or "m/s^2")
            chans.append((f"{group.name}/{ch.name}", arr.astype(np.float64), unit))
    if not chans:
        raise UnreadableRecord("the TDMS file holds no numeric channel")
    return _Raw(fs, chans, meta, "tdms")


def _read_uff(data: bytes) -> _Raw:
    try:
        import pyuff
    except ImportError:  # pragma: no cover
        raise UnsupportedFormat("reading UFF needs pyuff: pip install 'gearwatch[formats]'") from None
    fd, tmp = tempfile.mkstemp(suffix=".uff")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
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
        chans.append((str(s.get("id1") or f"set{i}"), y, unit))
    if not chans:
        raise UnreadableRecord("the UFF file holds no dataset 58 (function at nodal DOF) with samples")
    return _Raw(fs, chans, {"format": "uff"}, "uff")


def _read_text(data: bytes, options: ReadOptions) -> _Raw:
    text = data.decode("utf-8", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise UnreadableRecord("the text file has no data lines")
    delim = _delimiter(lines[1:21] or lines[:1])
    first = lines[0].split(delim) if delim else lines[0].split()
    has_header = any(_not_number(c) for c in first)
    names = [c.strip().strip('"') or f"ch{i}" for i, c in enumerate(first)] if has_header else None
    body = "\n".join(lines[1:] if has_header else lines)
    if delim == ";" and re.search(r"\d,\d", body):
        body = body.replace(",", ".")  # decimal commas with semicolon columns
    try:
        arr = np.loadtxt(io.StringIO(body), delimiter=delim, dtype=np.float64, ndmin=2)
    except ValueError as exc:
        msg = str(exc)
        if "number of columns" in msg or "the number of columns changed" in msg.lower():
            raise UnreadableRecord(f"the text file is ragged ({msg}): every row needs the same number of columns") from None
        raise UnreadableRecord(f"the text file has a cell that is not a number ({msg}): keep only numbers below "
                               "one header row") from None
    ncol = arr.shape[1]
    names = names if names and len(names) == ncol else [f"ch{i}" for i in range(ncol)]
    fs = None
    meta: dict[str, Any] = {"format": "csv"}
    time_idx = next((i for i, n in enumerate(names) if re.match(r"^(t|time)(\b|_|\s|\[|\()", n.strip().lower())), None)
    if time_idx is not None and arr.shape[0] > 2:
        t = arr[:, time_idx]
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
    chans = [(names[i], np.ascontiguousarray(arr[:, i]), "m/s^2") for i in range(ncol) if i != time_idx]
    return _Raw(fs, chans, meta, "csv")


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


def _to_recording(raw: _Raw, options: ReadOptions) -> Recording:
    fs = raw.fs_hz
    if options.fs_hz is not None:
        fs = options.fs_hz
    if fs is None:
        raise MissingParameter(f"the {raw.fmt} record does not carry its sampling rate: give fs "
                               "(--fs HZ on the command line, the form field fs in the API)")
    if not (math.isfinite(fs) and fs > 0):
        raise MissingParameter(f"fs={fs!r} must be a positive sampling rate in Hz")
    channels = []
    for name, data, unit in raw.channels:
        if unit == "full-scale":
            unit = options.unit or "m/s^2"
        channels.append(Channel(name, data, unit))
    if not raw.channels:
        raise UnreadableRecord(f"the {raw.fmt} record holds no channel")
    try:
        rec = build_recording(fs, channels, vibration=options.vibration, tacho=options.tacho, metadata=raw.metadata)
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
