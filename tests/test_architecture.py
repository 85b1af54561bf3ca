"""The pure core stays pure: twin/ and dsp/ never import the shell, SQL, web or plotting libraries,
nor each other (DEVELOPERS.md; STYLE.md 'The shape of the house')."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"service", "db", "fastapi", "starlette", "sqlalchemy", "alembic", "matplotlib", "uvicorn", "typer", "rich"}


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package, other", [("twin", "dsp"), ("dsp", "twin")])
def test_pure_core_imports(package: str, other: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    offenders = {
        str(f.relative_to(ROOT)): sorted(imported_roots(f) & (FORBIDDEN | {other}))
        for f in files
        if imported_roots(f) & (FORBIDDEN | {other})
    }
    assert offenders == {}


def test_checker_sees_forbidden_imports(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nfrom sqlalchemy.orm import Session\nimport matplotlib.pyplot as plt\nfrom . import x\n")
    assert imported_roots(bad) & FORBIDDEN == {"sqlalchemy", "matplotlib"}
