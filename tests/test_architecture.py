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


def _service_graph() -> dict[str, set[str]]:
    """service/'s parts and what each imports of the others: a sub-package is one part, a module at
    the top of service/ another (lazy imports inside functions count too)."""
    base = ROOT / "service"

    def part(dotted: list[str]) -> str | None:
        if not dotted:
            return None
        return dotted[0] if (base / dotted[0]).is_dir() else (dotted[0] if (base / f"{dotted[0]}.py").exists() else None)

    graph: dict[str, set[str]] = {}
    for f in sorted(base.rglob("*.py")):
        rel = f.relative_to(base).with_suffix("").parts
        src = rel[0]
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        for node in ast.walk(tree):
            targets: list[list[str]] = []
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.split(".")[0] == "service":
                mod = node.module.split(".")[1:]
                targets = [mod] if mod else [[a.name] for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name.split(".")[1:] for a in node.names if a.name.split(".")[0] == "service"]
            for t in targets:
                dst = part(t)
                if dst is not None and dst != src:
                    graph.setdefault(src, set()).add(dst)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_service_parts_import_one_way() -> None:
    """The shell's sub-packages (api, web, reports, jobs, alarms, ...) and its top modules import one
    another without cycles (the developers' guide: sub-packages that show its parts)."""
    graph = _service_graph()
    assert len([p for p in graph if (ROOT / "service" / p).is_dir()]) >= 5, sorted(graph)
    assert _cycle(graph) is None


def test_cycle_finder_finds_a_cycle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}}) is None
