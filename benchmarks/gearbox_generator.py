"""Seeded gearboxes of the kind a new user brings, as gear files (the dicts ``twin.gear_file.gearbox_from_dict``
reads, written as JSON for ``gearwatch twin curves --gear-file`` and the service).

Two sets:

* :func:`generated_gearboxes`: 24 single-stage external pairs, half spur and half helical, ratios
  1.2 to 6, normal modules 1 to 8 mm, pinions of 17 to 40 teeth, face widths 6 to 14 modules,
  1500 to 3000 rpm at the pinion. The file's torque is a fraction 1 % to 150 % (log-uniform, both
  ends included) of a rated torque, the pinion torque at a unit load F_t / (b m_n) = 100 N/mm^2
  (a case-hardened industrial pair; the paper's 59/13 stage runs at 113 N/mm^2, the rig below at
  12 N/mm^2 with 5 N m). So the set spans idling to overload, which is where contact is lost.
* :func:`rig`: the two-stage spur laboratory drivetrain of the light-load report, 32/80 then
  48/64, module 1.5 mm, 12 mm face, 1800 rpm at the input; the first stage is monitored.

The generator is fixed by its seed (default :data:`SEED`) and draws from an explicit
``np.random.Generator``; the same seed gives the same 24 files on every machine.

    .venv/bin/python benchmarks/gearbox_generator.py --out /tmp/gearboxes     # writes 24 + 3 JSON files
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

SEED = 20261224
COUNT = 24
RATIO_RANGE = (1.2, 6.0)
MODULES_MM = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)
TORQUE_FRACTION_RANGE = (0.01, 1.5)
#: rated unit load F_t / (b m_n), N/mm^2
RATED_UNIT_LOAD_N_MM2 = 100.0
RIG_TORQUES_NM = (2.5, 5.0, 50.0)


def rated_torque_nm(teeth: int, module_mm: float, helix_deg: float, face_mm: float) -> float:
    """Pinion torque at the rated unit load: T = (w b m_n) d / 2, d = z m_n / cos(beta)."""
    d_m = teeth * module_mm * 1e-3 / math.cos(math.radians(helix_deg))
    force_n = RATED_UNIT_LOAD_N_MM2 * face_mm * module_mm
    return force_n * d_m / 2


def generated_gearboxes(seed: int = SEED, count: int = COUNT) -> list[dict[str, Any]]:
    """``count`` gear files (dicts), even indices spur, odd helical. Modules cycle through
    :data:`MODULES_MM` in a shuffled order so that 1 and 8 mm are both present; torque fractions are
    stratified in log over :data:`TORQUE_FRACTION_RANGE` (one draw per stratum, shuffled), the first
    and last stratum pinned to the range's ends."""
    rng = np.random.default_rng(seed)
    modules = [MODULES_MM[i % len(MODULES_MM)] for i in range(count)]
    rng.shuffle(modules)
    lo, hi = (math.log(x) for x in TORQUE_FRACTION_RANGE)
    edges = np.linspace(lo, hi, count + 1)
    log_fractions = rng.uniform(edges[:-1], edges[1:])
    log_fractions[0], log_fractions[-1] = lo, hi
    rng.shuffle(log_fractions)
    boxes = []
    for i in range(count):
        helical = bool(i % 2)
        module = float(modules[i])
        z1 = int(rng.integers(17, 41))
        ratio_target = math.exp(rng.uniform(math.log(RATIO_RANGE[0]), math.log(RATIO_RANGE[1])))
        z2 = int(min(max(round(z1 * ratio_target), math.ceil(z1 * RATIO_RANGE[0])), math.floor(z1 * RATIO_RANGE[1])))
        helix = round(float(rng.uniform(10.0, 30.0)), 1) if helical else 0.0
        face = round(float(module * rng.uniform(6.0, 14.0)), 1)
        speed = round(float(rng.uniform(1500.0, 3000.0)), 0)
        fraction = float(math.exp(log_fractions[i]))
        rated = rated_torque_nm(z1, module, helix, face)
        torque = round(rated * fraction, 4)
        kind = "helical" if helical else "spur"
        boxes.append({
            "name": f"gen-{i + 1:02d}-{kind}-{z1}x{z2}-m{module:g}",
            "description": (f"generated (seed {seed}, #{i + 1}): {kind} {z1}/{z2} (ratio {z2 / z1:.3f}), "
                            f"m_n {module:g} mm, beta {helix:g} deg, b {face:g} mm, {speed:g} rpm, "
                            f"{100 * fraction:.1f} % of the rated {rated:.2f} N m"),
            "stages": [{
                "driver": {"teeth": z1},
                "driven": {"teeth": z2},
                "normal_module_mm": module,
                "helix_angle_deg": helix,
                "face_width_mm": face,
            }],
            "operating_point": {"speed_rpm": speed, "torque_nm": torque},
        })
    return boxes


def rig(torque_nm: float = 5.0) -> dict[str, Any]:
    """The two-stage spur rig (32/80 then 48/64, m 1.5 mm, b 12 mm, 1800 rpm) at ``torque_nm`` on
    the input shaft; stage 1 is the monitored one."""
    stage = {"normal_module_mm": 1.5, "helix_angle_deg": 0.0, "face_width_mm": 12.0}
    return {
        "name": f"rig-spur-32x80-48x64-{torque_nm:g}nm",
        "description": f"two-stage spur laboratory rig, 32/80 then 48/64, m 1.5 mm, b 12 mm, 1800 rpm, {torque_nm:g} N m",
        "stages": [{"driver": {"teeth": 32}, "driven": {"teeth": 80}, **stage},
                   {"driver": {"teeth": 48}, "driven": {"teeth": 64}, **stage}],
        "operating_point": {"speed_rpm": 1800.0, "torque_nm": float(torque_nm)},
        "monitored_stage": 1,
    }


def write_all(out: Path, seed: int = SEED) -> list[Path]:
    """Write the generated gear files and the rig at :data:`RIG_TORQUES_NM` to ``out``; their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for box in generated_gearboxes(seed) + [rig(t) for t in RIG_TORQUES_NM]:
        path = out / f"{box['name']}.json"
        path.write_text(json.dumps(box, indent=2) + "\n", encoding="utf-8")
        paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="directory for the JSON gear files")
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args()
    for path in write_all(args.out, args.seed):
        print(path)


if __name__ == "__main__":
    main()
