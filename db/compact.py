"""Compact binary columns of the analysis row: what queries and the estimators read back per record,
a few hundred bytes each instead of kilobytes of JSON text (the full analysis lives in its document
in the blob store: ``service.records.documents``).

Every encoding is a version byte and zlib (with the version's preset dictionary) over a small
layout (little-endian):

- metrics (:class:`CompactMetrics`): the names, newline-joined UTF-8, a 0 byte, then per metric a
  flag byte (0: ``lo == hi == value``, 1: an interval) and after all flags the float64 values
  (one per metric, three for an interval). Lossless: trends and alarm rules read these numbers.
- measurement (:class:`CompactMeasured`): a JSON object of the scalar fields with ``"_arrays"``
  naming the numeric lists, then those lists as float32 one after the other (the harmonic
  amplitudes and standard errors: their standard errors are far above float32's 6e-8 resolution).
- likelihood profile (:class:`CompactProfile`): its depth grid as (start, step, count) when it is
  regular (``dsp.wear.loglik_grid`` makes it so) else float64, and its values, which the analysis
  rounds to 0.001, as int32 thousandths, their second differences: lossless for those values, and a
  smooth, near-parabolic profile's second differences are small numbers that zlib packs.
"""

from __future__ import annotations

import json
import struct
import zlib
from typing import Any

import numpy as np
from sqlalchemy import LargeBinary, TypeDecorator

#: compression level: these are small, written once and read often
LEVEL = 6
#: zlib's preset dictionary (version 1, the first byte of every encoding): the metric names and
#: measurement keys each row repeats, so that they cost a few bytes instead of their text; never
#: changed once rows use it (a new dictionary is a new version byte)
ZDICT_V1 = ("\n".join((
    "unexplained", "local_fault_severity_db", "rms", "peak", "crest_factor", "kurtosis", "fm0", "fm4", "m6a", "m8a",
    "na4", "nb4", "energy_ratio", "sideband_level_factor", "raw_rms", "raw_peak", "raw_kurtosis", "h1", "h2", "h3", "h4",
    "velocity_rms_mm_s", "wear_depth_um", "p_over_limit", "wear_depth_tracked_um")) + "\0"
    + '{"mesh_found":true,"fm4":,"shaft_hz":,"speed_error":null,"warnings":[],"local_fault_found":false,'
    '"_arrays":[["amplitude",57],["stderr",57]]}').encode()
_V1 = b"\x01"


def _pack(raw: bytes) -> bytes:
    z = zlib.compressobj(LEVEL, zdict=ZDICT_V1)
    return _V1 + z.compress(raw) + z.flush()


def _unpack(data: bytes) -> bytes:
    if data[:1] != _V1:
        raise CompactError(f"compact column of an unknown version {data[:1]!r}")
    z = zlib.decompressobj(zdict=ZDICT_V1)
    return z.decompress(data[1:]) + z.flush()


class CompactError(ValueError):
    """Bytes that are not a compact column's encoding."""


def encode_metrics(metrics: dict[str, list[float]]) -> bytes:
    names = list(metrics)
    flags = bytearray()
    values: list[float] = []
    for name in names:
        v, lo, hi = (float(x) for x in metrics[name])
        if lo == v and hi == v:
            flags.append(0)
            values.append(v)
        else:
            flags.append(1)
            values.extend((v, lo, hi))
    head = "\n".join(names).encode()
    return _pack(head + b"\0" + bytes(flags) + np.asarray(values, "<f8").tobytes())


def decode_metrics(data: bytes) -> dict[str, list[float]]:
    raw = _unpack(data)
    cut = raw.index(b"\0")
    names = raw[:cut].decode().split("\n") if cut else []
    flags = raw[cut + 1:cut + 1 + len(names)]
    values = np.frombuffer(raw[cut + 1 + len(names):], "<f8").tolist()
    out: dict[str, list[float]] = {}
    i = 0
    for name, flag in zip(names, flags):
        if flag:
            out[name] = values[i:i + 3]
            i += 3
        else:
            out[name] = [values[i]] * 3
            i += 1
    if i != len(values):
        raise CompactError(f"compact metrics of {len(names)} names carry {len(values)} values, not {i}")
    return out


def _numeric_list(v: Any) -> bool:
    return (isinstance(v, list) and len(v) > 0
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))


def encode_measured(measured: dict[str, Any]) -> bytes:
    arrays = [k for k, v in measured.items() if _numeric_list(v)]
    rest = {k: v for k, v in measured.items() if k not in arrays}
    rest["_arrays"] = [[k, len(measured[k])] for k in arrays]
    head = json.dumps(rest, separators=(",", ":")).encode()
    body = b"".join(np.asarray(measured[k], "<f4").tobytes() for k in arrays)
    return _pack(struct.pack("<I", len(head)) + head + body)


def decode_measured(data: bytes) -> dict[str, Any]:
    raw = _unpack(data)
    (n,) = struct.unpack_from("<I", raw)
    out = json.loads(raw[4:4 + n])
    at = 4 + n
    for key, count in out.pop("_arrays"):
        out[key] = np.frombuffer(raw, "<f4", count, at).astype(float).tolist()
        at += 4 * count
    return out


def encode_profile(profile: dict[str, Any]) -> bytes:
    depth = np.asarray(profile["depth_um"], float)
    thousandths = np.rint(np.asarray(profile["value"], float) * 1000.0).astype("<i4")
    steps = np.diff(depth)
    regular = depth.size >= 2 and np.allclose(steps, steps[0], rtol=0, atol=1e-9) and \
        np.array_equal(np.round(depth[0] + np.arange(depth.size) * steps[0], 10), depth)
    grid = (struct.pack("<Bddi", 1, depth[0], steps[0], depth.size) if regular
            else struct.pack("<Bi", 0, depth.size) + depth.astype("<f8").tobytes())
    second = np.diff(np.diff(thousandths.astype(np.int64), prepend=0), prepend=0)
    return _pack(grid + second.astype("<i4").tobytes())


def decode_profile(data: bytes) -> dict[str, Any]:
    raw = _unpack(data)
    if raw[0] == 1:
        _, start, step, n = struct.unpack_from("<Bddi", raw)
        depth = np.round(start + np.arange(n) * step, 10)
        at = struct.calcsize("<Bddi")
    else:
        _, n = struct.unpack_from("<Bi", raw)
        at = struct.calcsize("<Bi")
        depth = np.frombuffer(raw, "<f8", n, at)
        at += 8 * n
    values = np.cumsum(np.cumsum(np.frombuffer(raw, "<i4", n, at), dtype=np.int64))
    return {"depth_um": depth.tolist(), "value": [int(v) / 1000 for v in values]}


class _Compact(TypeDecorator):
    """A dict stored as its compact bytes (module docstring)."""

    impl = LargeBinary
    cache_ok = True

    def encode(self, value: Any) -> bytes:
        raise NotImplementedError

    def decode(self, data: bytes) -> Any:
        raise NotImplementedError

    def process_bind_param(self, value: Any, dialect: Any) -> bytes | None:
        return None if value is None else self.encode(value)

    def process_result_value(self, value: bytes | None, dialect: Any) -> Any:
        return None if value is None else self.decode(bytes(value))


class CompactMetrics(_Compact):
    cache_ok = True

    def encode(self, value: dict[str, list[float]]) -> bytes:
        return encode_metrics(value)

    def decode(self, data: bytes) -> dict[str, list[float]]:
        return decode_metrics(data)


class CompactMeasured(_Compact):
    cache_ok = True

    def encode(self, value: dict[str, Any]) -> bytes:
        return encode_measured(value)

    def decode(self, data: bytes) -> dict[str, Any]:
        return decode_measured(data)


class CompactProfile(_Compact):
    cache_ok = True

    def encode(self, value: dict[str, Any]) -> bytes:
        return encode_profile(value)

    def decode(self, data: bytes) -> dict[str, Any]:
        return decode_profile(data)
