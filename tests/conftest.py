from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from service.cli import app

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def curve_cache(tmp_path_factory) -> Path:
    """One twin-curve cache for the session (service and security tests): the analysis curve takes
    ~12 s to build."""
    return tmp_path_factory.mktemp("curve-cache")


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
