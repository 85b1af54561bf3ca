"""What every command group of the CLI shares: the consoles, the error wrapper, the options that
pick a gearbox and its operating point, and the parsing and output helpers."""

from __future__ import annotations

import contextlib
import enum
import functools
import json
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from dsp.errors import DSPError
from twin.errors import TwinError
from twin.presets import PRESET_NAMES

from service.errors import ServiceError
from service.analysis.twin_views import DEFAULT_PRESET, TwinContext, resolve

#: stdout: the text output's tables and lines (``--json`` writes its one line itself).
out = Console(soft_wrap=True)
#: stderr: errors, warnings and progress bars.
err = Console(stderr=True, soft_wrap=True)

F = TypeVar("F", bound=Callable[..., Any])


class ConventionChoice(str, enum.Enum):
    iso = "iso"
    paper = "paper"


class CouplingChoice(str, enum.Enum):
    full = "full"
    paper = "paper"


def cli_errors(fn: F) -> F:
    """Turn the twin's and the service's errors into one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (TwinError, ServiceError, DSPError) as exc:
            err.print(f"error: {exc}", markup=False, highlight=False)
            raise typer.Exit(2) from None

    return wrapper  # type: ignore[return-value]


PresetOpt = Annotated[str | None, typer.Option("--preset", help=f"Gearbox preset ({', '.join(PRESET_NAMES)}); default {DEFAULT_PRESET}.")]
GearFileOpt = Annotated[Path | None, typer.Option("--gear-file", help="Gearbox specification, JSON or TOML.")]
StageOpt = Annotated[int | None, typer.Option("--stage", help="Stage number (1-based); default: the monitored stage.")]
ConventionOpt = Annotated[ConventionChoice, typer.Option("--convention", help="Geometry convention.")]
SpeedOpt = Annotated[float | None, typer.Option("--speed-rpm", help="Speed of the pair's driving member, rpm.")]
TorqueOpt = Annotated[float | None, typer.Option("--torque-nm", help="Torque on the pair's driving member, N m.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Machine-readable JSON on stdout.")]
WearRateScaleOpt = Annotated[float, typer.Option("--wear-rate-scale", help="The machine's wear rate over the twin's (multiplies the wear coefficient; 1.0: the twin as calibrated).")]


def twin_context(preset: str | None, gear_file: Path | None, stage: int | None, convention: ConventionChoice,
                 speed_rpm: float | None, torque_nm: float | None) -> TwinContext:
    return resolve(preset, gear_file, stage, convention.value, speed_rpm, torque_nm)


def emit_json(payload: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(payload, allow_nan=False) + "\n")


def parse_numbers(option: str, text: str, *, strict: bool = True) -> list[float]:
    """Comma-separated numbers >= 0 in increasing order (``strict``: no repeats)."""
    try:
        values = [float(h) for h in text.split(",") if h.strip()]
    except ValueError:
        raise ServiceError(f"{option}={text!r}: give comma-separated numbers, e.g. 180,360,540,720") from None
    if not values or any(not math.isfinite(v) or v < 0 for v in values):
        raise ServiceError(f"{option}={text!r}: give one or more finite numbers >= 0")
    if any(b <= a if strict else b < a for a, b in zip(values, values[1:])):
        raise ServiceError(f"{option}={text!r}: give the values in increasing order")
    return values


def checked_scale(scale: float) -> float:
    if not (math.isfinite(scale) and scale > 0):
        raise ServiceError(f"--wear-rate-scale {scale!r}: give a number > 0")
    return scale


@contextlib.contextmanager
def progress_bar(label: str) -> Iterator[Callable[[float], None]]:
    """A progress bar on stderr (only on a terminal); yields the callback taking the fraction done."""
    with Progress(TextColumn(label), BarColumn(), TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                  console=err, transient=True, disable=not err.is_terminal) as bar:
        task = bar.add_task(label, total=1.0)
        yield lambda fraction: bar.update(task, completed=fraction)
