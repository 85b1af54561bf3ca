"""Compact binary columns of the analysis row: what queries and the estimators read back per record,
a few hundred bytes each instead of kilobytes of JSON text (the full analysis lives in its document
in the blob store: ``service.records.documents``).

Every encoding is zlib over a small layout (little-endian):

- metrics (:class:`CompactMetrics`): the names, newline-joined UTF-8, a 0 byte, then per metric a
  flag byte (0: ``lo == hi == value``, 1: an interval) and after all flags the float64 values
  (one per metric, three for an interval). Lossless: trends and alarm rules read these numbers.
- measurement (:class:`CompactMeasured`): a JSON object of the scalar fields with ``"_arrays"``
  naming the numeric lists, then those lists as float32 one after the other (the harmonic
  amplitudes and standard errors: their standard errors are far above float32's 6e-8 resolution).
- likelihood profile (:class:`CompactProfile`): its depth grid as (start, step, count) when it is
  regular (``dsp.wear.loglik_grid`` makes it so) else float64, and its values, which the analysis
  rounds to 0.001, as int32 thousandths, delta-encoded: lossless for those values, and the smooth
  profile's small differences are what zlib packs.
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
    return zlib.compress(head + b"\0" + bytes(flags) + np.asarray(values, "<f8").tobytes(), LEVEL)


def decode_metrics(data: bytes) -> dict[str, list[float]]:
    raw = zlib.decompress(data)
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
    return zlib.compress(struct.pack("<I", len(head)) + head + body, LEVEL)


def decode_measured(data: bytes) -> dict[str, Any]:
    raw = zlib.decompress(data)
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
    return zlib.compress(grid + np.diff(thousandths, prepend=np.int32(0)).astype("<i4").tobytes(), LEVEL)


def decode_profile(data: bytes) -> dict[str, Any]:
    raw = zlib.decompress(data)
    if raw[0] == 1:
        _, start, step, n = struct.unpack_from("<Bddi", raw)
        depth = np.round(start + np.arange(n) * step, 10)
        at = struct.calcsize("<Bddi")
    else:
        _, n = struct.unpack_from("<Bi", raw)
        at = struct.calcsize("<Bi")
        depth = np.frombuffer(raw, "<f8", n, at)
        at += 8 * n
    values = np.cumsum(np.frombuffer(raw, "<i4", n, at), dtype=np.int64)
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
