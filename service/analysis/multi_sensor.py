"""A record of several sensors: every configured channel measured, one wear estimate from all of
them (:func:`dsp.wear_joint.estimate_joint`).

The record's first configured channel is analysed as a one-sensor record is (speed, TSA,
indicators, findings); the wear object then comes from every channel: ``wear.channels`` (those the
estimate used), ``wear.per_channel`` (each channel's own estimate, its harmonics and why it was
left out), ``wear.left_out``. Each channel is calibrated on the same channel of the baselines. An
asset of one sensor answers as before sensors had positions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dsp.analysis import AnalysisOptions, Measurement, measure, wear_dict
from dsp.errors import DSPError
from dsp.recording import Recording
from dsp.states import WearState, state_of_bands
from dsp.wear import BaselineHarmonics, Calibration, CurveArrays, calibrate
from dsp.wear_joint import ChannelHarmonics, JointWearEstimate, channel_defect, estimate_joint

from service.errors import InvalidInput, ServiceError
from service.ingest.readers import ReadOptions, read_record
from service.sensors import SensorChannel, check_channels, parse_cli_sensors

#: The wear states a joint estimate does not replace: the record's own findings say why no depth.
KEPT_REASONS = ("no_curve", "speed_mismatch", "local_fault")


@dataclass(frozen=True, slots=True)
class ChannelReading:
    """One configured channel of a record and what its wear fit needs of it, as stored in the
    analysis payload's ``sensors`` (``amplitude``, ``stderr``, ``mesh_found``, ``shaft_hz``,
    ``defect``: flat, clipped, unreadable; None: none): a re-estimate needs no raw file."""

    channel: SensorChannel
    harmonics: dict[str, Any]

    @property
    def defect(self) -> str | None:
        return self.harmonics.get("defect")

    def entry(self) -> dict[str, Any]:
        return {"channel": self.channel.name, "position": self.channel.position, **self.harmonics}


def chosen_channels(items: Sequence[str], channel: str | None) -> list[SensorChannel]:
    """The command line's ``--sensor CHANNEL=POSITION`` sensors, or the one of them ``--channel``
    picks (empty without ``--sensor``)."""
    sensors = check_channels(parse_cli_sensors(items)) if items else []
    return picked_channels(sensors, channel, "--channel")


def picked_channels(sensors: Sequence[SensorChannel], channel: str | int | None, what: str) -> list[SensorChannel]:
    """The one configured channel ``channel`` names (an upload's ``vibration_channel``, the
    command line's ``--channel``), or all of them when it names none."""
    if channel is None or not sensors:
        return list(sensors)
    picked = [s for s in sensors if str(s.channel) == str(channel)]
    if not picked:
        raise InvalidInput(f"{what} {channel!r} is none of the configured sensor channels "
                           f"({', '.join(str(s.channel) for s in sensors)})")
    return picked


def sensors_measured(readings: Sequence[ChannelReading]) -> list[dict[str, Any]]:
    """The payload's ``sensors``: per channel its position, whether the mesh was found, the speed
    and mesh level it measured, its signal's defect and its harmonics (a trend of every channel,
    with or without a twin)."""
    return [r.entry() for r in readings]


def stored_readings(sensors: Sequence[dict[str, Any]] | None, channels: Sequence[SensorChannel]) -> list[ChannelReading]:
    """The readings of a stored payload's ``sensors`` for the configured ``channels`` (empty when
    it lacks one of them: a record analysed before the sensors were configured)."""
    by_name = {e.get("channel"): e for e in sensors or []}
    if not channels or any(c.name not in by_name for c in channels):
        return []
    keys = ("amplitude", "stderr", "mesh_found", "shaft_hz", "mesh_snr_db", "rms", "segments", "defect")
    return [ChannelReading(c, {k: by_name[c.name].get(k) for k in keys}) for c in channels]


def curve_of_sensors(curve: CurveArrays, sensors: Sequence[SensorChannel]) -> CurveArrays:
    """The curve of ``sensors``' positions in their order (the first its own, the others ``more``)."""
    own = [curve.for_position(s.position) for s in sensors]
    return replace(own[0], more=tuple(replace(c, more=()) for c in own[1:]))


def first_channel_of(measured: dict[str, Any], sensor: SensorChannel) -> dict[str, Any]:
    """A baseline's measurement with ``sensor``'s harmonics in place of its first channel's (the
    calibration of a record whose analysed channel is that sensor); as stored without them."""
    entry = next((e for e in measured.get("sensors") or [] if e.get("channel") == sensor.name), None)
    if entry is None or not entry.get("amplitude"):
        return measured
    return {**measured, **{k: entry[k] for k in ("amplitude", "stderr", "mesh_found", "shaft_hz")}}


def sensor_lines(wear: dict[str, Any] | None) -> list[str]:
    """The sensors of a wear estimate from several, a line each: used, or left out and why."""
    return [f"{c['channel']} ({c['position']}): " + ("used" if c.get("used") else f"left out: {c.get('left_out')}")
            for c in (wear or {}).get("per_channel") or []]


def _finite(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def channel_read_options(read: ReadOptions, ch: SensorChannel) -> ReadOptions:
    """The read of one channel: its name or index, its unit after the upload's (the upload's
    ``unit``, then ``sensor.channels[].unit``, then ``sensor.unit``, then the file's header)."""
    return replace(read, vibration=ch.channel, sensor_unit=ch.unit or read.sensor_unit,
                   sensitivity_v_per_m_s2=ch.sensitivity_v_per_m_s2 or read.sensitivity_v_per_m_s2)


def read_channels(path: str | Path, read: ReadOptions, channels: Sequence[SensorChannel],
                  options: AnalysisOptions) -> list[ChannelReading]:
    """Every configured channel of the record at ``path``, measured (the first must read: it is the
    record's; a later one that cannot is left out of the estimate with the reason)."""
    out = []
    for i, ch in enumerate(channels):
        try:
            rec = read_record(path, channel_read_options(read, ch))
        except ServiceError as exc:
            if i == 0:
                raise
            out.append(ChannelReading(ch, _harmonics(None, str(exc))))
            continue
        out.append(reading_of(rec, ch, options))
    return out


def reading_from(m: Measurement, rec: Recording, ch: SensorChannel) -> ChannelReading:
    """The reading of a channel already measured (the record's first)."""
    return ChannelReading(ch, _harmonics(m, channel_defect(rec.vibration_signal)))


def reading_of(rec: Recording, ch: SensorChannel, options: AnalysisOptions) -> ChannelReading:
    """One channel's recording measured, with its signal checked."""
    defect = channel_defect(rec.vibration_signal)
    try:
        return ChannelReading(ch, _harmonics(measure(rec, options), defect))
    except DSPError as exc:
        return ChannelReading(ch, _harmonics(None, defect or str(exc)))


def _harmonics(m: Measurement | None, defect: str | None) -> dict[str, Any]:
    h = None if m is None else m.harmonics
    return {"amplitude": None if h is None else [float(v) for v in h.amplitude],
            "stderr": None if h is None else [float(v) for v in h.stderr],
            "mesh_found": bool(m is not None and m.mesh_found),
            "shaft_hz": None if m is None else float(m.speed.shaft_hz),
            "mesh_snr_db": None if m is None else _finite(m.mesh_snr_db),
            "rms": None if m is None else _finite(m.indicators.get("raw_rms")),
            "segments": None if h is None or h.segment_log_amplitude is None else
            np.round(h.segment_log_amplitude, 4).tolist(),
            "defect": defect}


def channel_calibrations(baselines: Sequence[tuple[float, Sequence[ChannelReading], float | None]],
                         curve: CurveArrays, teeth: int | None) -> list[Calibration | None]:
    """Per channel, its path from the same channel of every baseline ((depth, readings, torque)
    each, one depth): None where a baseline shows no mesh on it (that channel is then uncalibrated)."""
    if not baselines:
        return [None] * len(curve.positions)
    depths = {d for d, _, _ in baselines}
    if len(depths) > 1:
        raise InvalidInput(f"the asset's baselines are at different wear depths {sorted(depths)} um: one depth calibrates")
    out: list[Calibration | None] = []
    for c, first in enumerate(baselines[0][1]):
        measured = []
        for _, readings, torque in baselines:
            h = readings[c].harmonics
            if not h.get("mesh_found") or h.get("defect") or not h.get("amplitude"):
                break
            measured.append(BaselineHarmonics(np.asarray(h["amplitude"], float), np.asarray(h["stderr"], float), torque,
                                              h["shaft_hz"] * teeth if teeth and h.get("shaft_hz") else None))
        else:
            out.append(calibrate(measured, curve.for_position(first.channel.position), baselines[0][0]))
            continue
        out.append(None)
    return out


def joint_wear(first_wear: dict[str, Any] | None, readings: Sequence[ChannelReading], curve: CurveArrays,
               calibrations: Sequence[Calibration | None], options: AnalysisOptions
               ) -> tuple[dict[str, Any] | None, list[str]]:
    """The record's wear object from every channel and the warnings naming those left out;
    ``first_wear`` is the first channel's (kept where the record's findings rule out a depth)."""
    if first_wear is None or first_wear.get("reason_code") in KEPT_REASONS:
        return first_wear, []
    chans = []
    for r, cal in zip(readings, calibrations):
        h = r.harmonics
        found = bool(h.get("mesh_found")) and h.get("amplitude") is not None
        chans.append(ChannelHarmonics(r.channel.name, np.asarray(h["amplitude"], float) if found else None,
                                      np.asarray(h["stderr"], float) if found else None,
                                      curve.for_position(r.channel.position), cal,
                                      h["shaft_hz"] * options.teeth if options.teeth and h.get("shaft_hz") else None,
                                      None if h.get("segments") is None else np.asarray(h["segments"], float),
                                      defect=r.defect))
    try:
        joint = estimate_joint(chans, torque_nm=options.torque_nm, torque_uncertainty_pct=options.torque_uncertainty_pct,
                               thresholds_um=options.thresholds_um, wear_limit_um=options.wear_limit_um)
    except DSPError as exc:
        return first_wear, [f"no channel gives a wear estimate: {exc}"]
    return _wear_object(joint, readings, options)


def _wear_object(joint: JointWearEstimate, readings: Sequence[ChannelReading], options: AnalysisOptions
                 ) -> tuple[dict[str, Any], list[str]]:
    w = joint.estimate
    if w.poor_fit:
        state = WearState.without_depth("poor_fit", "the twin does not explain the mesh harmonics of any sensor at an "
                                                    "admissible torque: check the sensors, their positions and the gear data")
    else:
        state = state_of_bands(w.bands, options.state_min_probability)
    out = wear_dict(w, state) or {}
    left = dict(joint.left_out)
    own = dict(joint.per_channel)
    per = []
    for r in readings:
        e = own.get(r.channel.name)
        per.append({"channel": r.channel.name, "position": r.channel.position,
                    "used": r.channel.name in joint.channels, "left_out": left.get(r.channel.name),
                    "depth_um": None if e is None else e.depth_um,
                    "ci95_um": None if e is None else list(e.ci95_um),
                    "gof_p_value": None if e is None or not math.isfinite(e.gof_p_value) else e.gof_p_value})
    out["channels"] = list(joint.channels)
    out["per_channel"] = per
    out["left_out"] = [{"channel": n, "reason": why} for n, why in joint.left_out]
    out["channel_correlation"] = np.round(joint.correlation, 3).tolist()
    warnings = [f"sensor {n} left out of the wear estimate: {why}" for n, why in joint.left_out]
    return out, warnings
