"""What pages plot of an analysis, computed once with the analysis and stored with it (in the
analysis document beside the raw file: ``db.documents``), so that no page, report or plot request reads or re-analyses a raw file:

- the TSA order spectrum up to ``5 x teeth + 3`` orders, at full resolution (one line per order:
  the TSA spans one revolution), which the report marks the mesh harmonics and the twin's
  expectation on;
- the record's Hann amplitude spectrum in Hz as ``SPECTRUM_BINS`` peak-hold bins (each the largest
  line of its bin, so peaks survive the decimation);
- the TSA waveform decimated for plotting: the smallest and largest sample of each of
  ``TSA_BUCKETS`` buckets, at their own angles (a plot of them draws the same envelope as the full
  waveform), kept whole when it is short;
- the envelope spectrum up to ``ENVELOPE_ORDERS`` shaft orders, as at most ``ENVELOPE_BINS``
  peak-hold bins.

Stored as compressed NPZ (float32 amplitudes): about 30 kB per analysis, whatever the record's
length (docs/model.md, "Stored view data"; the size is checked in tests/service/test_stored_views.py).
"""

from __future__ import annotations

import io
import math
import re
import struct
import zlib
from collections.abc import Sequence
from datetime import datetime
from typing import Any, Literal, cast, get_args

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session, load_only

from db.models import Analysis, Record
from dsp.analysis import Measurement
from dsp.tsa import tsa_signals

from service.errors import InvalidInput, NotFound
from service.params import parse_float

ORDER_HARMONICS = 5
EXTRA_ORDERS = 3
SPECTRUM_BINS = 4096
TSA_BUCKETS = 1024
ENVELOPE_ORDERS = 20
ENVELOPE_BINS = 2048
#: The mesh harmonics marked on the order spectrum.
MARKED_HARMONICS = 5
#: Buckets of each shaft's TSA residual (its smallest and largest sample per bucket): a few per
#: tooth pitch of the paper's 59-tooth gear, enough to see one tooth's burst.
RESIDUAL_BUCKETS = 512
#: A machine without gears: its order spectrum's orders (the shaft's harmonics: unbalance,
#: misalignment, looseness show within the first few).
GEARLESS_ORDERS = 20


def _peak_hold(amp: NDArray[np.float64], bins: int) -> tuple[NDArray[np.float32], int]:
    """``amp`` in at most ``bins`` bins of ``step`` lines, each the largest of its lines; (bins, step)."""
    step = max(1, math.ceil(amp.size / bins))
    n = math.ceil(amp.size / step)
    padded = np.zeros(n * step)
    padded[: amp.size] = amp
    return padded.reshape(n, step).max(axis=1).astype(np.float32), step


def _min_max(x: NDArray[np.float64], buckets: int) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
    """The indices and values of the smallest and largest sample of each bucket, in index order."""
    if x.size <= 2 * buckets:
        return np.arange(x.size, dtype=np.int32), x.astype(np.float32)
    step = math.ceil(x.size / buckets)
    n = math.ceil(x.size / step)
    padded = np.full(n * step, x[-1])  # the padding repeats the last sample: never a new extreme
    padded[: x.size] = x
    rows = padded.reshape(n, step)
    base = np.arange(n)[:, None] * step
    pair = np.sort(np.stack([rows.argmin(axis=1), rows.argmax(axis=1)], axis=1) + base, axis=1)
    index = np.minimum(pair.ravel(), x.size - 1).astype(np.int32)
    return index, x[index].astype(np.float32)


def view_bytes(m: Measurement, teeth: int | None) -> bytes:
    """The view data of a measurement of a gear with ``teeth`` teeth (None: a machine without
    gears, stored as 0), as compressed NPZ bytes."""
    top = ORDER_HARMONICS * teeth + EXTRA_ORDERS if teeth else GEARLESS_ORDERS
    orders = min(m.order_amplitude.size, top + 1)
    spectrum, spectrum_step = _peak_hold(m.spectrum_amplitude, SPECTRUM_BINS)
    tsa_index, tsa_amp = _min_max(m.tsa, TSA_BUCKETS)
    shaft = m.speed.shaft_hz
    env = m.envelope
    within = env.freqs_hz <= ENVELOPE_ORDERS * shaft
    envelope, envelope_step = _peak_hold(env.amplitude[within], ENVELOPE_BINS)
    # the residual of each shaft's average (the TSA without its shaft orders and mesh harmonics):
    # where a damaged tooth of that shaft's gear shows, at its angle
    residual: dict[str, Any] = {}
    for sh in m.shafts:
        r = tsa_signals(sh.tsa, sh.teeth).residual
        step = math.ceil(r.size / RESIDUAL_BUCKETS)
        rows = np.concatenate([r, np.full(-r.size % step, r[-1])]).reshape(-1, step)  # padding: no new extreme
        residual[f"residual_{sh.name}_min"] = rows.min(axis=1).astype(np.float32)
        residual[f"residual_{sh.name}_max"] = rows.max(axis=1).astype(np.float32)
        residual[f"residual_{sh.name}_teeth"] = sh.teeth
    buf = io.BytesIO()
    np.savez_compressed(
        buf, **residual, order_amplitude=m.order_amplitude[:orders].astype(np.float32),
        spectrum_amplitude=spectrum, spectrum_step=spectrum_step, spectrum_df_hz=m.fs_hz / m.samples,
        tsa_index=tsa_index, tsa_amplitude=tsa_amp, tsa_points=m.tsa.size,
        envelope_amplitude=envelope, envelope_step=envelope_step,
        envelope_df_hz=float(env.freqs_hz[1] - env.freqs_hz[0]) if env.freqs_hz.size > 1 else 0.0,
        envelope_band_hz=np.array([env.band_lo_hz, env.band_hi_hz]),
        shaft_hz=shaft, teeth=teeth or 0, revolutions=m.angular.revolutions)
    return buf.getvalue()


def plot_from_bytes(record_id: int, data: bytes) -> dict[str, Any]:
    """The plot object of the API (``GET /records/{id}/plot``) from stored view data."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        teeth, shaft = int(z["teeth"]) or None, float(z["shaft_hz"])
        orders = z["order_amplitude"].astype(float)
        spectrum, step, df = z["spectrum_amplitude"].astype(float), int(z["spectrum_step"]), float(z["spectrum_df_hz"])
        points = int(z["tsa_points"])
        envelope, env_step, env_df = z["envelope_amplitude"].astype(float), int(z["envelope_step"]), float(z["envelope_df_hz"])
        residual = [{"shaft": k[len("residual_"):-len("_teeth")], "teeth": int(z[k]),
                     "min": z[k.replace("_teeth", "_min")].astype(float).tolist(),
                     "max": z[k.replace("_teeth", "_max")].astype(float).tolist(), "units": "m/s^2"}
                    for k in sorted(z.files) if k.startswith("residual_") and k.endswith("_teeth")]
        return {
            "record_id": record_id,
            "shaft_hz": shaft,
            "teeth": teeth,
            "tsa": {"angle_rad": (z["tsa_index"] * (2 * np.pi / points)).tolist(),
                    "amplitude": z["tsa_amplitude"].astype(float).tolist(), "revolutions": int(z["revolutions"]),
                    "points": points, "units": "m/s^2"},
            "order_spectrum": _order_spectrum(orders, teeth),
            "spectrum": {"frequency_hz": (np.arange(spectrum.size) * step * df).tolist(), "amplitude": spectrum.tolist(),
                         "decimation": step, "units": "m/s^2"},
            "envelope": {"order": (np.arange(envelope.size) * env_step * env_df / shaft).tolist(),
                         "amplitude": envelope.tolist(), "decimation": env_step,
                         "band_hz": z["envelope_band_hz"].astype(float).tolist(), "units": "m/s^2"},
            # per shaft: its residual's smallest and largest sample per equal share of a revolution
            # (views stored before they were kept have none)
            "residual": residual,
        }


def _order_spectrum(orders: NDArray[np.float64], teeth: int | None) -> dict[str, Any]:
    return {"order": list(range(orders.size)), "amplitude": orders.tolist(),
            "mesh_orders": [k * teeth for k in range(1, MARKED_HARMONICS + 1) if k * teeth < orders.size] if teeth else []}


def _no_view(record_id: int) -> NotFound:
    return NotFound(f"record {record_id} has no stored plot data; run `gearwatch reanalyze` to compute it "
                    "from the raw file")


def _views(s: Session, record_id: int) -> bytes:
    """The record's stored view data, from its analysis document; :class:`NotFound` without (no
    analysis, or its document removed by GEARWATCH_ANALYSIS_DOC_RETENTION_DAYS)."""
    row = s.scalar(select(Analysis).options(load_only(Analysis.id, Analysis.doc)).where(Analysis.record_id == record_id))
    data = None if row is None else row.views
    if data is None:
        raise _no_view(record_id)
    return data


def order_spectrum_of(s: Session, record_id: int) -> dict[str, Any]:
    """The part of a record's plot data (:func:`plot_of`) that the asset page draws: ``teeth``,
    ``shaft_hz`` and ``order_spectrum``, read without decoding the other arrays (the page's budget is under
    upload load); :class:`NotFound` as :func:`plot_of`."""
    data = _views(s, record_id)
    with np.load(io.BytesIO(data), allow_pickle=False) as z:  # members are inflated when read
        teeth = int(z["teeth"]) or None  # 0: a machine without gears
        return {"record_id": record_id, "teeth": teeth, "shaft_hz": float(z["shaft_hz"]),
                "order_spectrum": _order_spectrum(z["order_amplitude"].astype(float), teeth)}


def plot_of(s: Session, record: Record) -> dict[str, Any]:
    """The stored plot data of a record; :class:`NotFound` when it has none (a record stored before
    view data were: ``gearwatch reanalyze`` fills them)."""
    return plot_from_bytes(record.id, _views(s, record.id))


SpectrumKind = Literal["order", "hz", "envelope"]
#: The most records one spectra request (a waterfall) reads.
MAX_SPECTRA = 500


#: a ZIP member's local header: signature, flags, method, compressed and inflated sizes, name and
#: extra field lengths (APPNOTE.TXT 4.3.7)
_LOCAL_HEADER = struct.Struct("<4s2xHH8xIIHH")


#: the header of a 0-d or 1-d C-order NPY array (what view data hold); others are left to numpy
_NPY_HEADER = re.compile(rb"\{'descr': '([<>|][a-z]\d+)', 'fortran_order': False, 'shape': \((\d*),?\), \}")


def _npy(npy: bytes) -> NDArray[Any]:
    """An array from NPY bytes; the header of a plain one matched directly (numpy's reader
    evaluates it as a Python literal, a third of the time of reading a small member)."""
    if npy[:6] == b"\x93NUMPY" and npy[6] == 1:
        (length,) = struct.unpack_from("<H", npy, 8)
        found = _NPY_HEADER.match(npy, 10, 10 + length)
        if found is not None:
            shape = (int(found[2]),) if found[2] else ()
            return np.frombuffer(npy, np.dtype(found[1].decode()), count=int(np.prod(shape)), offset=10 + length).reshape(shape)
    return np.lib.format.read_array(io.BytesIO(npy), allow_pickle=False)


def _members(data: bytes, names: Sequence[str]) -> dict[str, NDArray[Any]] | None:
    """The named arrays of stored view data (an NPZ file) read by walking its local headers, or
    None where the file is not as ``np.savez_compressed`` writes it (the caller reads it with
    ``np.load``). A waterfall reads a few members of hundreds of records: ``np.load`` parses the
    whole central directory of each first, which was half the waterfall's time."""
    wanted, out, at = {f"{n}.npy" for n in names}, {}, 0
    while len(out) < len(wanted) and at + _LOCAL_HEADER.size <= len(data):
        sig, flags, method, packed, size, name_len, extra_len = _LOCAL_HEADER.unpack_from(data, at)
        if sig != b"PK\x03\x04" or flags & 0x08 or method not in (0, 8):
            return None  # not a member, or no sizes in its header (a data descriptor)
        start = at + _LOCAL_HEADER.size + name_len + extra_len
        if packed == 0xFFFFFFFF:  # ZIP64 (numpy writes it): the sizes are in the extra field 0x0001
            extra = data[start - extra_len: start]
            if len(extra) < 20 or extra[:2] != b"\x01\x00":
                return None
            size, packed = struct.unpack_from("<QQ", extra, 4)
        name = data[at + _LOCAL_HEADER.size: at + _LOCAL_HEADER.size + name_len].decode("utf-8", "replace")
        if name in wanted:
            raw = data[start: start + packed]
            npy = zlib.decompress(raw, -15, size) if method == 8 else raw
            out[name[:-4]] = _npy(npy)
        at = start + packed
    return out if len(out) == len(wanted) else None


_SPECTRUM_MEMBERS: dict[str, tuple[str, ...]] = {
    "order": ("order_amplitude",), "hz": ("spectrum_amplitude", "spectrum_step", "spectrum_df_hz"),
    "envelope": ("envelope_amplitude", "envelope_step", "envelope_df_hz", "shaft_hz")}


def spectrum_from_bytes(data: bytes, kind: SpectrumKind) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(x, amplitude) of one stored spectrum: ``order`` the TSA order spectrum (x in orders of the
    TSA's shaft), ``hz`` the Hz spectrum's peak-hold bins (x in Hz), ``envelope`` the envelope
    spectrum's bins (x in shaft orders); only the arrays of that spectrum are inflated."""
    z = _members(data, _SPECTRUM_MEMBERS[kind])
    if z is None:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            z = {name: npz[name] for name in _SPECTRUM_MEMBERS[kind]}
    if kind == "order":
        amp = z["order_amplitude"].astype(float)
        return np.arange(amp.size, dtype=float), amp
    if kind == "hz":
        amp = z["spectrum_amplitude"].astype(float)
        return np.arange(amp.size) * int(z["spectrum_step"]) * float(z["spectrum_df_hz"]), amp
    amp = z["envelope_amplitude"].astype(float)
    return np.arange(amp.size) * int(z["envelope_step"]) * float(z["envelope_df_hz"]) / float(z["shaft_hz"]), amp


def _latest_views(s: Session, asset_id: int, limit: int) -> list[tuple[int, datetime, bytes]]:
    """(record id, recorded at, view data) of the asset's latest ``limit`` records that have view
    data, oldest first."""
    # the rows' document names alone: a waterfall's 40 rows decoding their compact columns for
    # nothing cost the asset page some 7 ms of CPU
    rows = s.execute(select(Record.id, Record.recorded_at, Analysis)
                     .options(load_only(Analysis.id, Analysis.doc))
                     .join(Analysis, Analysis.record_id == Record.id)
                     .where(Record.asset_id == asset_id, Analysis.doc.is_not(None))
                     .order_by(Record.recorded_at.desc(), Record.id.desc()).limit(limit)).all()
    out = [(record_id, at, a.views) for record_id, at, a in rows]
    return [r for r in reversed(out) if r[2] is not None]


def spectra_of(s: Session, asset_id: int, kind: SpectrumKind, limit: int) -> list[dict[str, Any]]:
    """The stored ``kind`` spectra of the asset's latest ``limit`` records that have view data,
    oldest first (the order a waterfall draws them): ``record_id``, ``recorded_at``, ``x``,
    ``amplitude``. No raw file is read."""
    out = []
    for record_id, recorded_at, data in _latest_views(s, asset_id, limit):
        x, amp = spectrum_from_bytes(data, kind)
        out.append({"record_id": record_id, "recorded_at": recorded_at, "x": x.tolist(), "amplitude": amp.tolist()})
    return out


def record_spectrum(s: Session, record: Record, kind: SpectrumKind) -> dict[str, Any]:
    """One record's stored ``kind`` spectrum as :func:`spectra_of` gives each; :class:`NotFound`
    as :func:`plot_of` when it has none."""
    x, amp = spectrum_from_bytes(_views(s, record.id), kind)
    return {"record_id": record.id, "recorded_at": record.recorded_at, "x": x.tolist(), "amplitude": amp.tolist()}


def spectrum_kind(kind: str) -> SpectrumKind:
    """``kind`` checked against :data:`SpectrumKind`, :class:`InvalidInput` quoting it otherwise."""
    if kind not in get_args(SpectrumKind):
        raise InvalidInput(f"kind={kind!r} is not a stored spectrum: give one of {', '.join(get_args(SpectrumKind))}")
    return cast(SpectrumKind, kind)


def line_query(kind: str, x: str | None, width: str | None) -> tuple[SpectrumKind, float, float | None]:
    """A line trend's query as text (the API's and the pages'), checked: its kind, ``x`` and
    ``width`` (None: the nearest line); :class:`InvalidInput` quoting a bad one."""
    at = parse_float("x", x)
    if at is None:
        raise InvalidInput("x= is empty: give the line's order (or its Hz for kind=hz)")
    return spectrum_kind(kind), at, parse_float("width", width)


def line_trend(s: Session, asset_id: int, kind: SpectrumKind, x: float, width: float | None = None,
               limit: int = MAX_SPECTRA) -> list[dict[str, Any]]:
    """One line of the ``kind`` spectrum over the asset's latest ``limit`` records, oldest first,
    from their stored spectra (no raw file is read): per record the largest line within ``width``
    of ``x`` (the nearest line without ``width``, or when none lies that close), as
    ``record_id``, ``recorded_at``, ``x`` (where that line is) and ``amplitude``. A record whose
    spectrum ends more than a line short of ``x`` (another sampling rate) is left out.
    :class:`InvalidInput`, quoting the value, for an ``x`` or ``width`` that is not a finite number
    >= 0, or an ``x`` outside every stored spectrum of the asset."""
    if not (math.isfinite(x) and x >= 0):
        raise InvalidInput(f"x={x!r} is not a finite number >= 0")
    if width is not None and not (math.isfinite(width) and width >= 0):
        raise InvalidInput(f"width={width!r} is not a finite number >= 0")
    out, top = [], 0.0
    for record_id, recorded_at, data in _latest_views(s, asset_id, limit):
        xs, amp = spectrum_from_bytes(data, kind)
        if xs.size < 2:
            continue
        step = float(xs[1] - xs[0])
        top = max(top, float(xs[-1]))
        if x > xs[-1] + step:
            continue
        i = int(np.abs(xs - x).argmin())
        if width is not None:
            near = np.flatnonzero(np.abs(xs - x) <= width)
            if near.size:
                i = int(near[amp[near].argmax()])
        out.append({"record_id": record_id, "recorded_at": recorded_at, "x": float(xs[i]), "amplitude": float(amp[i])})
    if top and not out:
        unit = "Hz" if kind == "hz" else "orders"
        raise InvalidInput(f"x={x!r} is outside the stored {kind} spectra of asset {asset_id}: 0 to {top:.6g} {unit}")
    return out
