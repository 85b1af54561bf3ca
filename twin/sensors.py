"""Sensor positions: where on the housing an accelerometer reads the gear pair's response.

A position is a coordinate of the 8-DOF model's bearing translations (``driven_y``, ``driver_z``,
...) or a weighted combination of them, the weights of :class:`twin.dynamics.Sensor` (an
accelerometer tilted by an angle a in the y-z plane reads ``cos a * y + sin a * z``). Written as
text (``"driven_y"``, ``"0.98*driven_y + 0.17*driven_z"``) or as a mapping coordinate -> weight.
One steady response holds every coordinate's acceleration, so every position's signal follows
from one solve (:func:`signal_at`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Union

import numpy as np
from numpy.typing import NDArray

from twin.dynamics import TRANSLATIONS, Sensor, SteadyResponse
from twin.errors import SpecError

#: The default accelerometer: the driven member's bearing along the line of action.
DEFAULT_POSITION = "driven_y"

Position = Union[str, Mapping[str, float]]

_TERM = re.compile(r"^\s*(?:([-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)\s*\*\s*)?([a-z_]+)\s*$")


def sensor_of(position: Position) -> Sensor:
    """The :class:`Sensor` of a position: a coordinate name, ``"w1*c1 + w2*c2"`` or a mapping
    {coordinate: weight}; SpecError naming the bad part otherwise."""
    if isinstance(position, Mapping):
        items = list(position.items())
        if not items:
            raise SpecError("position", dict(position), "needs at least one coordinate with a weight")
        weights = []
        for name, w in items:
            if not isinstance(w, (int, float)) or isinstance(w, bool) or not math.isfinite(w):
                raise SpecError("position", dict(position), f"the weight of {name!r} must be a finite number")
            weights.append((str(name), float(w)))
    elif isinstance(position, str):
        weights = []
        for term in re.split(r"\s\+\s|\+(?=[a-z0-9.])", position.strip()):
            m = _TERM.match(term)
            if m is None:
                raise SpecError("position", position, "write a coordinate (e.g. driven_y) or a weighted sum such as "
                                                      "0.98*driven_y + 0.17*driven_z")
            weights.append((m.group(2), 1.0 if m.group(1) is None else float(m.group(1))))
    else:
        raise SpecError("position", position, "must be a coordinate name or a mapping of coordinates to weights")
    for name, _ in weights:
        if name not in TRANSLATIONS:
            raise SpecError("position", position, f"unknown coordinate {name!r}; choose from {', '.join(TRANSLATIONS)}")
    if len({n for n, _ in weights}) != len(weights):
        raise SpecError("position", position, "names a coordinate twice")
    if all(w == 0 for _, w in weights):
        raise SpecError("position", position, "has only zero weights: the sensor would read nothing")
    return Sensor(tuple(weights))


def position_label(sensor: Sensor) -> str:
    """The position as text: the coordinate alone for a unit weight, else ``w*c + ...``."""
    if len(sensor.weights) == 1 and sensor.weights[0][1] == 1.0:
        return sensor.weights[0][0]
    return " + ".join(f"{w:.6g}*{n}" for n, w in sensor.weights)


def signal_at(response: SteadyResponse, sensor: Sensor) -> NDArray[np.float64]:
    """The signal of ``sensor`` over the response's period, m/s^2: its weights on the bearing
    accelerations the solve computed (no further dynamics)."""
    return sensor.vector @ response.acceleration_m_s2
