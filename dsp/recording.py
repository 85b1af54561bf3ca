"""The one record type the analysis works on, and its validation.

A :class:`Recording` holds the sampling rate, named channels with their units, which channel is the
vibration and which the tacho, and what metadata the file carried. File readers (the service's
ingest layer) build it with :func:`build_recording`, which converts units, assigns channel roles and
validates the content.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dsp.errors import InvalidRecording, UnknownChannel

STANDARD_GRAVITY = 9.80665
#: Factors to m/s^2 for acceleration units (case-insensitive keys).
ACCELERATION_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "m/s**2": 1.0, "g": STANDARD_GRAVITY, "mm/s^2": 1e-3, "mm/s2": 1e-3}
VOLT_UNITS = {"v": 1.0, "mv": 1e-3}


def to_m_s2(data: NDArray[np.float64], unit: str, sensitivity: float | None = None) -> NDArray[np.float64]:
    """Convert a channel to m/s^2: acceleration units directly; volts (or mV) with ``sensitivity``
    in V per (m/s^2)."""
    u = (unit or "m/s^2").strip().lower()
    if u in ACCELERATION_UNITS:
        factor = ACCELERATION_UNITS[u]
        return data if factor == 1.0 else data * factor
    if u in VOLT_UNITS:
        if sensitivity is None or not (math.isfinite(sensitivity) and sensitivity > 0):
            raise InvalidRecording(f"unit={unit!r} needs a sensitivity in V/(m/s^2): give it (e.g. 0.0102 for 100 mV/g)")
        return data * (VOLT_UNITS[u] / sensitivity)
    raise InvalidRecording(f"unit={unit!r} is not an acceleration unit; use m/s^2, g, mm/s^2 or V with a sensitivity")


@dataclass(frozen=True, slots=True)
class Channel:
    name: str
    data: NDArray[np.float64]
    unit: str = "m/s^2"


@dataclass(frozen=True, slots=True)
class Recording:
    """A validated record. ``vibration`` and ``tacho`` index ``channels``; ``candidates`` are the other
    channels that could be the vibration; ``metadata`` holds what the file carried (speed_rpm,
    load, timestamp, operating_hours, format, ...)."""

    fs_hz: float
    channels: tuple[Channel, ...]
    vibration: int
    tacho: int | None = None
    candidates: tuple[int, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def vibration_signal(self) -> NDArray[np.float64]:
        return self.channels[self.vibration].data

    @property
    def tacho_signal(self) -> NDArray[np.float64] | None:
        return None if self.tacho is None else self.channels[self.tacho].data

    @property
    def samples(self) -> int:
        return int(self.vibration_signal.size)

    @property
    def duration_s(self) -> float:
        return self.samples / self.fs_hz


def is_pulse_train(x: NDArray[np.float64]) -> bool:
    """A two-level signal with at least two transitions: >= 97 % of samples within 10 % of the
    range from the low or the high level, each level held by >= 0.2 % of the samples."""
    if x.size < 16:
        return False
    lo, hi = float(np.min(x)), float(np.max(x))
    span = hi - lo
    if not span > 0:
        return False
    near_lo = x < lo + 0.1 * span
    near_hi = x > hi - 0.1 * span
    f_lo, f_hi = near_lo.mean(), near_hi.mean()
    if f_lo + f_hi < 0.97 or min(f_lo, f_hi) < 0.002:
        return False
    return int(np.count_nonzero(np.diff(near_hi.astype(np.int8)) == 1)) >= 2


def channel_index(names: list[str], which: int | str, role: str) -> int:
    """The index of the channel ``which`` (a name, or a 0-based index as int or digits) among
    ``names``; :class:`UnknownChannel` naming the role when there is none."""
    if isinstance(which, str) and not which.lstrip("-").isdigit():
        if which not in names:
            raise UnknownChannel(f"{role} channel {which!r} not found; the file has {names}")
        return names.index(which)
    i = int(which)
    if not 0 <= i < len(names):
        raise UnknownChannel(f"{role} channel {i} does not exist; the file has {len(names)} channels (0-based: "
                             f"{names})")
    return i


def build_recording(
    fs_hz: float | None,
    channels: list[Channel] | tuple[Channel, ...],
    *,
    vibration: int | str | None = None,
    tacho: int | str | None = None,
    metadata: dict[str, Any] | None = None,
) -> Recording:
    """Assign channel roles and validate (:func:`validate_recording`).

    Defaults: a channel that is a two-level pulse train is the tacho; the vibration is the first
    other channel; ``candidates`` lists the rest. ``vibration``/``tacho`` (index or name) override.
    """
    chans = tuple(channels)
    if fs_hz is None:
        raise InvalidRecording("the sampling rate is unknown: give fs (e.g. --fs 25600 or the form field fs)")
    if not (isinstance(fs_hz, (int, float)) and math.isfinite(fs_hz) and fs_hz > 0):
        raise InvalidRecording(f"fs={fs_hz!r}: the sampling rate must be a positive number of Hz")
    if not chans:
        raise InvalidRecording("the file holds no numeric channel: give a file with at least one signal")
    names = [c.name for c in chans]
    t_idx = None if tacho is None else channel_index(names, tacho, "tacho")
    v_idx = None if vibration is None else channel_index(names, vibration, "vibration")
    if t_idx is None:
        pulses = [i for i, c in enumerate(chans) if i != v_idx and is_pulse_train(c.data)]
        t_idx = pulses[0] if pulses else None
    others = [i for i in range(len(chans)) if i != t_idx]
    if v_idx is None:
        if not others:
            raise InvalidRecording("the only channel is a pulse train (a tacho): give a file with a vibration channel")
        v_idx = others[0]
    if v_idx == t_idx:
        raise InvalidRecording(f"channel {chans[v_idx].name!r} cannot be both the vibration and the tacho")
    rec = Recording(float(fs_hz), chans, v_idx, t_idx, tuple(i for i in others if i != v_idx), dict(metadata or {}))
    validate_recording(rec)
    return rec


def validate_recording(rec: Recording) -> list[str]:
    """Check what makes a record unusable (raise :class:`InvalidRecording`) and return warnings.

    Errors: fewer than 16 samples; NaN or Inf in the vibration; a flat or all-zero vibration; channels
    of unequal length. Warnings: what the file's reader noticed (``metadata["read_warnings"]``),
    clipping (>= 0.1 % of samples at the extreme values), a tacho channel that is flat.
    """
    x = rec.vibration_signal
    name = rec.channels[rec.vibration].name
    lengths = {c.data.size for c in rec.channels}
    if len(lengths) > 1:
        raise InvalidRecording(f"channels have different lengths {sorted(lengths)}: give equally long channels")
    if x.size < 16:
        raise InvalidRecording(f"the vibration channel {name!r} has {x.size} sample(s): a record needs thousands")
    # min and max are NaN or infinite exactly when some sample is: two passes instead of a mask
    lo, hi = float(np.min(x)), float(np.max(x))
    if not (math.isfinite(lo) and math.isfinite(hi)):
        bad = ~np.isfinite(x)
        raise InvalidRecording(f"the vibration channel {name!r} has {int(bad.sum())} NaN/Inf samples (first at "
                               f"index {int(np.argmax(bad))}): remove or repair them")
    peak = max(-lo, hi)
    if peak == 0 or hi == lo:
        raise InvalidRecording(f"the vibration channel {name!r} is flat (all samples {lo:g}): check the sensor and cabling")
    warnings = [str(w) for w in rec.metadata.get("read_warnings") or ()]
    level = peak * (1 - 1e-6)
    # a side whose extreme stays inside the level has no sample at it: no pass over the record
    at_max = (np.count_nonzero(x >= level) if hi >= level else 0) + (np.count_nonzero(x <= -level) if lo <= -level else 0)
    if at_max >= max(0.001 * x.size, 10):
        warnings.append(f"clipping: {at_max} samples at the extreme value {peak:.4g}; reduce the input gain")
    if rec.tacho is not None and float(np.ptp(rec.channels[rec.tacho].data)) == 0:
        warnings.append("the tacho channel is flat")
    return warnings
