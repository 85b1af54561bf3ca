"""A machine as the user describes it (a gear file, an asset's ``preset`` or ``gearbox``, the CLI's
``--teeth``): the one reading of a description (:func:`twin.gear_file.description_from_dict`) and what
the analysis takes from it whether it is a full gearbox or its kinematics alone.

A full gearbox has a twin (and so a wear depth); a description of tooth counts only, or of
bearings without stages, gives the train's orders, the speed prior and every measurement, but no
twin curve: its records' wear is ``no_model``/``no_curve`` with what the description lacks.
"""

from __future__ import annotations

import math
from typing import Any

from dsp.analysis import SPEED_TOLERANCE_PCT, AnalysisOptions
from dsp.wear import DEFAULT_THRESHOLDS_UM, STATE_MIN_PROBABILITY
from twin.kinematics import shaft_orders
from twin.presets import preset as load_preset
from twin.gear_file import description_from_dict
from twin.spec import Gearbox, GearTrain

from service.errors import InvalidInput

Machine = Gearbox | GearTrain


class NoTwin(InvalidInput):
    """What needs a twin (a curve, a prognosis, a synthetic record) asked of a machine described by
    its kinematics alone; the message says which geometry would give one."""


def machine_of(preset: str | None, gearbox: Any) -> Machine:
    """The machine of a preset name or of a description (a parsed gear file or an asset's ``gearbox``)."""
    return load_preset(preset) if preset is not None else description_from_dict(gearbox or {})


def teeth_description(teeth: int, speed_rpm: float | None = None) -> dict[str, Any]:
    """The description the CLI's ``--teeth`` stands for: one stage, its driver's count (and the
    nominal speed where one is given)."""
    out: dict[str, Any] = {"stages": [{"driver": {"teeth": teeth}}]}
    if speed_rpm is not None:
        out["operating_point"] = {"speed_rpm": speed_rpm}
    return out


def no_twin_reason(machine: Machine) -> str | None:
    """Why the machine has no twin curve (None: it has one)."""
    if isinstance(machine, Gearbox):
        return None
    return f"no twin curve: the gearbox is described by its kinematics only; {machine.missing_for_depth()}"


def require_twin(machine: Machine) -> Gearbox:
    """The machine's full gearbox, or :class:`NoTwin` saying what is missing."""
    reason = no_twin_reason(machine)
    if reason is not None:
        raise NoTwin(reason)
    assert isinstance(machine, Gearbox)
    return machine


def no_curve_wear(reason: str, code: str = "no_curve") -> dict[str, Any]:
    """The ``wear`` of an analysis without a twin curve, so without a depth (the record is stored
    and measured all the same): outside the asset's operating range, for a machine without the
    geometry, or after its curve's build failed (``no_curve``), or while the curve is built
    (``curve_building``)."""
    return {"depth_um": None, "state": "no_model", "reason_code": code, "reason": reason}


def train_orders(train: GearTrain, stage_index: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The train's other shafts and meshes in orders of stage ``stage_index``'s driver shaft (the
    reference shaft of the analysis): (shaft orders, mesh orders); none without stages."""
    if not train.stages:
        return (), ()
    shafts = {round(o, 9) for o in shaft_orders(train, stage_index) if o is not None}
    shafts.discard(1.0)
    return tuple(sorted(shafts)), tuple(train.other_mesh_orders(stage_index))


def train_options(train: GearTrain, stage_index: int, *, nominal_hz: float | None = None,
                  range_hz: tuple[float, float] | None = None, tolerance_pct: float = SPEED_TOLERANCE_PCT,
                  pulses_per_rev: int = 1, harmonics: int = 4,
                  thresholds_um: tuple[float, float, float] = DEFAULT_THRESHOLDS_UM,
                  engagement_teeth: float = 1.0, wear_limit_um: float = DEFAULT_THRESHOLDS_UM[2],
                  state_min_probability: float = STATE_MIN_PROBABILITY) -> AnalysisOptions:
    """The analysis options of a record of the machine, for the CLI and the service alike: the
    monitored stage's tooth counts and the train's orders (none for a machine without gears), and
    the speed prior (``nominal_hz`` +- ``tolerance_pct``, or the window ``range_hz``; default the
    train's nominal speed at that stage +- the tolerance). ``engagement_teeth``: the total contact
    ratio where the geometry gives it (1: a tooth's pitch, all a count says)."""
    if nominal_hz is None:
        speed_rpm = train.stage_point(stage_index)[0]
        nominal_hz = None if speed_rpm is None else speed_rpm / 60
    if nominal_hz is not None and not (math.isfinite(nominal_hz) and nominal_hz > 0):
        raise InvalidInput(f"nominal speed {nominal_hz!r} Hz must be > 0")
    shafts, meshes = train_orders(train, stage_index)
    pair = train.stage(stage_index) if train.stages else None
    return AnalysisOptions(teeth=None if pair is None else pair.driver.teeth, shaft_hz=nominal_hz,
                           speed_tolerance_pct=tolerance_pct, speed_range_hz=range_hz, shaft_orders=shafts,
                           mesh_orders=meshes, pulses_per_rev=pulses_per_rev, harmonics=harmonics,
                           thresholds_um=thresholds_um,
                           mating_teeth=None if pair is None or pair.driven is None else pair.driven.teeth,
                           engagement_teeth=engagement_teeth, wear_limit_um=wear_limit_um,
                           state_min_probability=state_min_probability)
