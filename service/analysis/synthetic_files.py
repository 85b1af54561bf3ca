"""Write synthetic records to WAV, NPZ or CSV (the file edge of ``twin.synthesis``).

WAV: float32, channel 0 vibration (m/s^2), channel 1 tacho (V). NPZ: arrays ``vibration``,
``tacho`` and scalar ``fs``. CSV: header ``time_s,vibration,tacho`` (fs follows from the time
column). A record of several sensors has one vibration channel per sensor, named by its position
(``names``), before the tacho: WAV channels 0..n-1 and the tacho n; NPZ arrays and CSV columns by name. Files are written to a temporary name and renamed, so a failure leaves no half file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.io import wavfile

from twin.synthesis import SynthesisSpec, SyntheticRecord

from service.analysis.twin_views import TwinContext, simulate_record
from service.errors import ServiceError

RECORD_FORMATS = (".wav", ".npz", ".csv")


def write_record(record: SyntheticRecord, path: str | Path, names: Sequence[str] = ()) -> Path:
    """Write ``record``; ``names``: its vibration channels' names when it has several."""
    out = Path(path)
    vibration = [record.vibration, *record.more_vibration]
    labels = ["vibration"] if len(vibration) == 1 else list(names)
    if len(labels) != len(vibration) or len(set(labels)) != len(labels) or "tacho" in labels:
        raise ServiceError(f"channel names {labels} must be {len(vibration)} distinct names other than 'tacho'")
    suffix = out.suffix.lower()
    if suffix not in RECORD_FORMATS:
        raise ServiceError(f"--out {str(out)!r}: unsupported extension; use one of {', '.join(RECORD_FORMATS)}")
    if not out.parent.exists():
        raise ServiceError(f"--out {str(out)!r}: the folder {str(out.parent)!r} does not exist")
    if suffix == ".wav" and abs(record.fs_hz - round(record.fs_hz)) > 1e-9:
        raise ServiceError(f"--fs {record.fs_hz}: a WAV file needs an integer sampling rate; use .npz or .csv")
    fd, tmp = tempfile.mkstemp(prefix=".gearwatch-", suffix=suffix, dir=out.parent)
    os.close(fd)
    try:
        if suffix == ".wav":
            wavfile.write(tmp, int(round(record.fs_hz)), np.stack([*vibration, record.tacho], axis=1))
        elif suffix == ".npz":
            with open(tmp, "wb") as fh:
                np.savez(fh, **dict(zip(labels, vibration)), tacho=record.tacho, fs=np.float64(record.fs_hz))
        else:
            t = np.arange(record.vibration.size) / record.fs_hz
            np.savetxt(tmp, np.column_stack([t, *vibration, record.tacho]), delimiter=",",
                       header=",".join(["time_s", *labels, "tacho"]), comments="",
                       fmt=("%.10f", *["%.7g"] * len(vibration), "%.4g"))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


@dataclass(frozen=True, slots=True)
class SyntheticFile:
    """A synthetic record as the bytes of its file, with its truth."""

    data: bytes
    wear_depth_um: float
    hours: float
    mesh_frequency_hz: float


def synthetic_file(ctx: TwinContext, hours: float | None, depth_um: float | None, synthesis: SynthesisSpec,
                   fmt: str) -> SyntheticFile:
    """One synthetic record of ``ctx`` at a wear state, written as ``fmt`` (wav, npz or csv)."""
    sim = simulate_record(ctx, hours=hours, depth_um=depth_um, synthesis=synthesis)
    with tempfile.TemporaryDirectory(prefix="gearwatch-synth-") as tmp:
        data = write_record(sim.record, Path(tmp) / f"synthetic.{fmt}").read_bytes()
    return SyntheticFile(data, sim.record.wear_depth_um, sim.record.hours, sim.record.mesh_frequency_hz)
