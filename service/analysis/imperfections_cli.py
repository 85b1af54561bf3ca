"""The ``simulate`` options of imperfect gears (twin/imperfections.py), parsed and checked once."""

from __future__ import annotations

import math
from typing import Any

from twin.errors import SpecError
from twin.imperfections import MEMBERS, GearImperfections, ToothDamage, response_periods

from service.errors import ServiceError


def parse_damage(text: str, member: str) -> ToothDamage:
    """``TOOTH:PCT`` on ``member``."""
    tooth, sep, pct = text.partition(":")
    try:
        t, p = int(tooth), float(pct)
    except ValueError:
        raise ServiceError(f"--tooth-damage {text!r}: give TOOTH:PCT, e.g. 4:10") from None
    if not sep or not math.isfinite(p):
        raise ServiceError(f"--tooth-damage {text!r}: give TOOTH:PCT, e.g. 4:10")
    try:
        return ToothDamage(member, t, p)  # type: ignore[arg-type]
    except SpecError as exc:
        raise ServiceError(f"--tooth-damage {text!r}: {exc}") from None


def imperfections_of(wear_scatter_pct: float, pitch_error_um: float, runout_um: float, damage: list[str],
                     member: str, seed: int) -> GearImperfections:
    """The gears' imperfections, drawn from the machine's seed (the transfer path's ``--path-seed``)."""
    if member not in MEMBERS:
        raise ServiceError(f"--tooth-damage-member {member!r}: give driver or driven")
    try:
        return GearImperfections(wear_scatter_pct, pitch_error_um, runout_um,
                                 tuple(parse_damage(d, member) for d in damage), seed)
    except SpecError as exc:
        raise ServiceError(str(exc)) from None


def imperfections_truth(imp: GearImperfections, z_driver: int, z_driven: int) -> dict[str, Any]:
    """The ground truth of ``simulate --json``."""
    return {"wear_scatter_pct": imp.wear_scatter_pct, "pitch_error_um": imp.pitch_error_um, "runout_um": imp.runout_um,
            "tooth_damage": [{"member": d.member, "tooth": d.tooth, "stiffness_loss_pct": d.stiffness_loss_pct}
                             for d in imp.damage],
            "response_periods": response_periods(imp, z_driver, z_driven)}
