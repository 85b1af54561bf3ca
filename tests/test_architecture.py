"""The shape of the house, checked with ``ast`` and ``tokenize`` (DEVELOPERS.md; STYLE.md 'The shape
of the house'): the pure core stays pure (twin/ and dsp/ never import the shell, SQL, web or
plotting libraries, nor each other); service/'s parts and its modules import one another without a
circle; no module in service/ over 700 lines and no class over 300; no comment or docstring in
service/, twin/, dsp/ or db/ cites an issue number. Each checker has a test that it sees a bad example."""

from __future__ import annotations

import ast
import io
import re
import tokenize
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


def module_graph(package: Path) -> dict[str, set[str]]:
    """Every module of ``package`` (dotted, ``service.web.pages``; a package's ``__init__`` is the
    package) and the modules of the same package it imports, at the top or inside functions. An
    import names the module it reads from (``from service.web import pages`` is ``service.web.pages``,
    ``from service.cli import app`` is ``service.cli``), not the packages above it."""
    modules: dict[str, Path] = {}
    for f in sorted(package.rglob("*.py")):
        parts = f.relative_to(package.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f

    def known(dotted: str) -> str | None:
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    graph: dict[str, set[str]] = {}
    for name, f in modules.items():
        here = name if f.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"), filename=str(f))):
            targets: list[str | None] = []
            if isinstance(node, ast.Import):
                targets = [known(a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else known(base) for a in node.names]
            for t in targets:
                if t is not None and t != name:
                    graph.setdefault(name, set()).add(t)
    return graph


def test_service_modules_import_one_way() -> None:
    """No circle between the modules of service/ either (a lazy import inside a function closes one
    as surely as one at the top: it only moves the failure to the first call)."""
    graph = module_graph(ROOT / "service")
    assert len(graph) >= 50, sorted(graph)
    assert _cycle(graph) is None


def test_module_graph_sees_a_lazy_circle(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("import numpy\n\n\ndef f():\n    from pkg.sub import b\n    return b\n")
    (pkg / "sub" / "b.py").write_text("from ..a import f\n")
    (pkg / "c.py").write_text("from pkg import a\nfrom pkg.sub import b as _\n")
    graph = module_graph(pkg)
    assert graph == {"pkg.a": {"pkg.sub.b"}, "pkg.sub.b": {"pkg.a"}, "pkg.c": {"pkg.a", "pkg.sub.b"}}
    assert _cycle(graph) == ["pkg.a", "pkg.sub.b", "pkg.a"]


MAX_MODULE_LINES = 700
MAX_CLASS_LINES = 300


def oversized(files: list[Path]) -> list[str]:
    """The modules over MAX_MODULE_LINES lines and the classes over MAX_CLASS_LINES (from the
    ``class`` line to the class's last line), as ``path: what, lines``."""
    found: list[str] = []
    for f in files:
        text = f.read_text(encoding="utf-8")
        if (n := len(text.splitlines())) > MAX_MODULE_LINES:
            found.append(f"{f}: module, {n} lines")
        for node in ast.walk(ast.parse(text, filename=str(f))):
            if isinstance(node, ast.ClassDef) and (n := node.end_lineno - node.lineno + 1) > MAX_CLASS_LINES:
                found.append(f"{f}: class {node.name}, {n} lines")
    return found


def test_service_modules_and_classes_stay_small() -> None:
    """No module over 700 lines and no class over 300 in service/ (the house rules): a part that
    grows past them is split along what it does."""
    assert oversized(sorted((ROOT / "service").rglob("*.py"))) == []


def test_size_check_sees_a_long_module_and_class(tmp_path: Path) -> None:
    ok, long_class, long_module = tmp_path / "ok.py", tmp_path / "long_class.py", tmp_path / "long_module.py"
    ok.write_text("class Small:\n" + "    x = 1\n" * (MAX_CLASS_LINES - 1) + "\n" * (MAX_MODULE_LINES - MAX_CLASS_LINES))
    long_class.write_text("class Big:\n" + "    x = 1\n" * MAX_CLASS_LINES)
    long_module.write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    assert oversized([ok, long_class, long_module]) == [f"{long_class}: class Big, {MAX_CLASS_LINES + 1} lines",
                                                         f"{long_module}: module, {MAX_MODULE_LINES + 1} lines"]


#: A comment or docstring that cites the tracker: the reason belongs in the text, in terms of the
#: physics or the plant, and the number means nothing to a reader of the code.
ISSUE_CITATION = re.compile(r"\bissues? #?\d+", re.IGNORECASE)


def issue_citations(path: Path) -> list[str]:
    """The comments (by ``tokenize``) and docstrings (by ``ast``) of ``path`` that cite an issue
    number, as ``path:line: text``."""
    text = path.read_text(encoding="utf-8")
    found: list[tuple[int, str]] = []
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT and ISSUE_CITATION.search(tok.string):
            found.append((tok.start[0], tok.string))
    for node in ast.walk(ast.parse(text, filename=str(path))):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc and ISSUE_CITATION.search(doc):
                found.append((node.body[0].lineno, doc.strip().splitlines()[0]))
    return [f"{path}:{line}: {what}" for line, what in sorted(found)]


@pytest.mark.parametrize("package", ["service", "twin", "dsp", "db"])
def test_no_comment_cites_an_issue_number(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"{package}/ has no modules"
    assert [c for f in files for c in issue_citations(f)] == []


def test_citation_check_sees_comments_and_docstrings(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text('"""Module (Issue 24)."""\n\nX = "issue 7 in a string is not a comment"  # see issue 12\n\n\n'
                   'class C:\n    """The tissue 5 is no citation."""\n\n    def f(self):\n'
                   '        """Fixed as issues 3 and 4 asked."""\n        return "# issue 9"\n')
    assert issue_citations(bad) == [f"{bad}:1: Module (Issue 24).", f"{bad}:3: # see issue 12",
                                    f"{bad}:10: Fixed as issues 3 and 4 asked."]
