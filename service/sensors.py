"""An asset's accelerometers: ``sensor.channels``, each a record channel read at a twin position.

``sensor.channels`` is a list of {``channel`` (the file's channel name or index), ``position`` (a
twin coordinate such as ``driven_y``, or a weighted combination, :mod:`twin.sensors`), ``unit``,
``sensitivity_v_per_m_s2``}. Without it the asset has one sensor at ``driven_y`` on the record's
vibration channel, as before sensors had positions. The command line writes the same as
``--sensor CHANNEL=POSITION``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from twin.dynamics import Sensor
from twin.errors import TwinError
from twin.sensors import DEFAULT_POSITION, position_label, sensor_of

from service.errors import InvalidInput
from service.units import SENSOR_UNITS

#: More channels than this on one gearbox is a mistake of the request, not a machine.
MAX_CHANNELS = 16
CHANNEL_KEYS = ("channel", "position", "unit", "sensitivity_v_per_m_s2")


@dataclass(frozen=True, slots=True)
class SensorChannel:
    """One configured accelerometer: ``channel`` of the record (None: the record's vibration
    channel), its twin ``sensor`` (position), its ``unit`` and sensitivity (None: the asset's)."""

    channel: str | int | None
    sensor: Sensor
    unit: str | None = None
    sensitivity_v_per_m_s2: float | None = None

    @property
    def position(self) -> str:
        return position_label(self.sensor)

    @property
    def name(self) -> str:
        """How warnings and pages name the channel."""
        return self.position if self.channel is None else str(self.channel)


def _fail(i: int, message: str) -> InvalidInput:
    return InvalidInput(f"sensor.channels[{i}]: {message}")


def check_channels(channels: Any) -> list[SensorChannel]:
    """The checked ``sensor.channels`` (InvalidInput quoting the bad entry otherwise)."""
    if not isinstance(channels, list) or not channels:
        raise InvalidInput(f"sensor.channels={channels!r}: give a non-empty list of {{channel, position, unit, "
                           "sensitivity_v_per_m_s2}}")
    if len(channels) > MAX_CHANNELS:
        raise InvalidInput(f"sensor.channels has {len(channels)} entries: at most {MAX_CHANNELS}")
    out: list[SensorChannel] = []
    for i, entry in enumerate(channels):
        if not isinstance(entry, dict):
            raise _fail(i, f"{entry!r} must be an object {{channel, position, unit, sensitivity_v_per_m_s2}}")
        unknown = sorted(set(entry) - set(CHANNEL_KEYS))
        if unknown:
            raise _fail(i, f"unknown field {unknown[0]!r}; fields: {', '.join(CHANNEL_KEYS)}")
        channel = entry.get("channel")
        if isinstance(channel, bool) or not (isinstance(channel, str) and channel.strip()
                                             or isinstance(channel, int) and channel >= 0):
            raise _fail(i, f"channel={channel!r} must be the file's channel name or its index (>= 0)")
        if "position" not in entry:
            raise _fail(i, f"position is missing: a twin coordinate (e.g. {DEFAULT_POSITION}) or a weighted sum")
        try:
            sensor = sensor_of(entry["position"])
        except TwinError as exc:
            raise _fail(i, str(exc)) from None
        unit = entry.get("unit")
        if unit is not None and unit not in SENSOR_UNITS:
            raise _fail(i, f"unit={unit!r}: choose one of {', '.join(SENSOR_UNITS)}")
        sens = entry.get("sensitivity_v_per_m_s2")
        if sens is not None and (isinstance(sens, bool) or not isinstance(sens, (int, float)) or not sens > 0
                                 or sens == float("inf")):
            raise _fail(i, f"sensitivity_v_per_m_s2={sens!r} must be a positive number (V per m/s^2)")
        if unit == "V" and sens is None:
            raise _fail(i, "unit='V' needs sensitivity_v_per_m_s2 (V per m/s^2) to convert the channel")
        out.append(SensorChannel(channel.strip() if isinstance(channel, str) else channel, sensor, unit,
                                 None if sens is None else float(sens)))
    for what, values in (("channel", [str(c.channel) for c in out]), ("position", [c.sensor.weights for c in out])):
        seen: dict[Any, int] = {}
        for i, v in enumerate(values):
            if v in seen:
                raise _fail(i, f"repeats the {what} of sensor.channels[{seen[v]}]: each sensor is one channel at "
                               "a position of its own")
            seen[v] = i
    return out


def sensor_channels(sensor: dict[str, Any] | None) -> list[SensorChannel]:
    """The asset's sensors: its ``sensor.channels``, else the one at ``driven_y`` on the record's
    vibration channel (with the asset's ``sensor.unit``)."""
    sensor = sensor or {}
    if sensor.get("channels"):
        return check_channels(sensor["channels"])
    return [SensorChannel(None, Sensor())]


def positions_of(channels: Sequence[SensorChannel]) -> tuple[Sensor, ...]:
    """The twin positions of the channels, in their order."""
    return tuple(c.sensor for c in channels)


def parse_cli_sensors(items: Sequence[str]) -> list[dict[str, Any]]:
    """``--sensor CHANNEL=POSITION`` options as ``sensor.channels`` entries (checked); a channel
    written as digits is an index."""
    entries = []
    for item in items:
        channel, sep, position = item.partition("=")
        if not sep or not channel.strip() or not position.strip():
            raise InvalidInput(f"--sensor {item!r}: write CHANNEL=POSITION, e.g. 0=driven_y or acc2=driver_z")
        name = channel.strip()
        entries.append({"channel": int(name) if name.isdigit() else name, "position": position.strip()})
    check_channels(entries)
    return entries
