"""Read a gearbox specification from a JSON or TOML gear file (the I/O edge of ``twin.spec``)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from twin.gear_file import description_from_dict
from twin.spec import Gearbox

from service.analysis.gearbox_description import Machine, require_twin
from service.errors import GearFileError

MAX_GEAR_FILE_BYTES = 1 << 20


def load_gearbox(path: str | Path) -> Gearbox:
    """The full gearbox of the gear file ``path`` (:func:`load_description`); a file of the
    kinematics alone is :class:`service.analysis.gearbox_description.NoTwin`, saying what it lacks."""
    return require_twin(load_description(path))


def load_description(path: str | Path) -> Machine:
    """Parse ``path`` (``.json`` or ``.toml``; other names are sniffed by content) into the machine
    it describes: a full gearbox, or its kinematics alone (tooth counts, or bearings without stages).

    Raises :class:`GearFileError` for unreadable or malformed files and lets
    :class:`twin.errors.SpecError` through for well-formed files with bad values.
    """
    p = Path(path)
    try:
        if p.stat().st_size > MAX_GEAR_FILE_BYTES:
            raise GearFileError(f"gear file {str(p)!r} is larger than {MAX_GEAR_FILE_BYTES} bytes; is it a gear file?")
        data = p.read_bytes()
    except FileNotFoundError:
        raise GearFileError(f"gear file {str(p)!r} does not exist") from None
    except IsADirectoryError:
        raise GearFileError(f"gear file {str(p)!r} is a directory; give a .json or .toml file") from None
    except OSError as exc:
        raise GearFileError(f"gear file {str(p)!r} cannot be read: {exc.strerror}") from None
    return description_from_dict(parse_gear_file(str(p), data))


def parse_gear_file(name: str, data: bytes) -> dict[str, Any]:
    """The contents of a gear file called ``name`` (``.json`` or ``.toml``; other names are sniffed
    by content), not yet checked as a gearbox: :class:`GearFileError` when it is too large, not
    UTF-8, or malformed."""
    if len(data) > MAX_GEAR_FILE_BYTES:
        raise GearFileError(f"gear file {name!r} is larger than {MAX_GEAR_FILE_BYTES} bytes; is it a gear file?")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise GearFileError(f"gear file {name!r} is not UTF-8 text; give a .json or .toml file") from None
    suffix = Path(name).suffix.lower()
    as_json = suffix == ".json" or (suffix != ".toml" and text.lstrip().startswith(("{", "[")))
    try:
        return json.loads(text) if as_json else tomllib.loads(text)
    except json.JSONDecodeError as exc:
        raise GearFileError(f"gear file {name!r} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except tomllib.TOMLDecodeError as exc:
        raise GearFileError(f"gear file {name!r} is not valid TOML: {exc}") from None
