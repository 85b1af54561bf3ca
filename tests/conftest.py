from __future__ import annotations

import fcntl
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from service.cli import app

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


#: What a twin curve is made from: the twin, and the analysis settings that choose its depths,
#: torques and harmonics. The shared cache is keyed by these sources, so a change to any of them
#: builds afresh instead of reading a curve of the code before.
CURVE_SOURCES = ("twin", "service/analysis")


def _curve_cache_dir() -> Path:
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for folder in CURVE_SOURCES:
        for f in sorted((root / folder).rglob("*.py")):
            digest.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    base = Path(os.environ.get("GEARWATCH_TEST_CURVE_CACHE", root / "build" / "test-cache"))
    return base / f"curves-{digest.hexdigest()[:16]}"


@pytest.fixture(scope="session")
def curve_cache() -> Path:
    """One twin-curve cache for every test of every worker and run (a curve takes ~12 s to build):
    entries are keyed by the curve's inputs and written atomically, so workers share them safely.
    The paper's analysis curve, which most service tests read, is built once under a file lock
    while the other workers wait for it instead of building it too."""
    from service.analysis.pipeline import analysis_curve
    from service.analysis.twin_views import resolve

    cache = _curve_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / ".warm.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            analysis_curve(resolve("paper-gb2-stage1"), cache)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return cache


@pytest.fixture
def cli():
    """Run the gearwatch CLI in-process; returns (exit_code, stdout, stderr)."""
    runner = CliRunner()

    def run(*args: str) -> tuple[int, str, str]:
        result = runner.invoke(app, list(args))
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            raise result.exception
        return result.exit_code, result.stdout, result.stderr

    return run


@pytest.fixture
def cli_json(cli):
    def run(*args: str) -> dict[str, Any]:
        code, out, err = cli(*args, "--json")
        assert code == 0, err
        return json.loads(out)

    return run
