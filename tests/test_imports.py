"""Module structure of ``src/aril``: no import circle, no oversized module, and imports at the
top of files except where a comment says why.

The rules are checked on the source (``ast``), without importing anything. An import
statement's edges go to the modules it names; ``import aril.a.b`` also runs ``aril`` and
``aril.a`` first, but those edges are left out: a package that imports its own submodules
(``aril.envs`` does) would otherwise be a circle with each of them, although Python resolves
that order fine. ``from aril.a import x`` is an edge to ``aril.a`` (its namespace must be
complete), or to ``aril.a.x`` when ``x`` is a submodule.
"""

from __future__ import annotations

import ast
import io
import subprocess
import tokenize
from collections.abc import Iterable
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "aril"

MAX_LINES = 700
"""No module of ``src/aril`` is longer than this."""

KNOWN_OVERSIZE: set[str] = set()
"""Modules over :data:`MAX_LINES` that are being split elsewhere. Temporary: remove each
entry when its module is back under the limit (the test says when)."""

KNOWN_LOCAL_IMPORT_CIRCLES = {"aril.envs"}
"""Packages whose modules import each other inside functions (``aril.envs`` and its
``instances`` and ``task_env``); circles inside one of them are tolerated by
:func:`test_no_import_circle_through_function_level_imports` for now."""

KNOWN_UNEXPLAINED_LOCAL_IMPORTS: set[str] = set()
"""Modules with function-level imports that have no comment saying why yet (see
:func:`test_function_level_imports_say_why`). Temporary, like :data:`KNOWN_OVERSIZE`: remove
each entry when its module is clean (the test says when)."""


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package."""
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = list(f.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _rel(f: Path) -> str:
    return f.relative_to(PACKAGE).as_posix()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.Module) -> tuple[list[ast.stmt], list[tuple[ast.stmt, str]]]:
    """The import statements of a module: those run when it is imported (module level, class
    bodies, ``try``/``if`` blocks; not ``if TYPE_CHECKING:``), and those inside functions,
    each with the qualified name of its function (methods: without the class)."""
    top: list[ast.stmt] = []
    local: list[tuple[ast.stmt, str]] = []

    def walk(children: Iterable[ast.AST], func: str | None) -> None:
        for node in children:
            if isinstance(node, ast.Import | ast.ImportFrom):
                (top.append(node) if func is None else local.append((node, func)))
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                walk(node.body, node.name if func is None else f"{func}.{node.name}")
            elif isinstance(node, ast.If) and _is_type_checking(node.test):
                walk(node.orelse, func)
            else:
                walk(ast.iter_child_nodes(node), func)

    walk(tree.body, None)
    return top, local


def _targets(module: str, node: ast.stmt) -> set[str]:
    """The package modules an import statement in ``module`` loads (see the module
    docstring for what counts)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        assert isinstance(node, ast.ImportFrom)
        base = node.module or ""
        if node.level:
            pkg = module.split(".")
            if MODULES[module].name != "__init__.py":
                pkg = pkg[:-1]
            pkg = pkg[: len(pkg) - node.level + 1]
            base = ".".join([*pkg, base] if base else pkg)
        # ``from aril import uncertainty`` loads a submodule; ``from aril import x`` an
        # attribute of the package.
        subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
        names = subs if len(subs) == len(node.names) else [base, *subs]
    return {n for n in names if n in MODULES}


def _graph(local: bool = False) -> dict[str, set[str]]:
    """Module -> the package modules it imports at module level (with ``local``: also
    inside functions, except between two modules of a package in
    :data:`KNOWN_LOCAL_IMPORT_CIRCLES`)."""
    graph = {}
    for name, f in MODULES.items():
        top, inner = _imports(ast.parse(f.read_text(), str(f)))
        graph[name] = set().union(*(_targets(name, n) for n in top)) - {name}
        if local:
            for node, _ in inner:
                graph[name] |= {
                    m
                    for m in _targets(name, node) - {name}
                    if not any(
                        _within(name, p) and _within(m, p) for p in KNOWN_LOCAL_IMPORT_CIRCLES
                    )
                }
    return graph


def _within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph``, or ``None`` (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                return [*path[path.index(m) :], m]
            if m not in state and (found := visit(m)):
                return found
        path.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_the_checker_sees_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None
    tree = ast.parse(
        "import os\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import aril.nets\n"
        "try:\n    import aril.data\nexcept ImportError:\n    pass\n"
        "def f():\n    import aril.bundle\n"
    )
    top, local = _imports(tree)
    assert [ast.unparse(n) for n in top] == [
        "import os",
        "from typing import TYPE_CHECKING",
        "import aril.data",
    ]
    assert [(ast.unparse(n), f) for n, f in local] == [("import aril.bundle", "f")]


def test_no_import_circle():
    graph = _graph()
    assert "aril.learn.nets" in graph["aril.learn.inference"]  # the graph is not empty by mistake
    cycle = _cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_no_import_circle_through_function_level_imports():
    # A function-level import hides a circle from Python's import machinery, not from the
    # design: the two modules still each need the other (aril.fit and the estimators did).
    graph = _graph(local=True)
    assert "aril.learn.inference" in graph["aril.gate.estimators"]
    cycle = _cycle(graph)
    assert cycle is None, "import circle through function-level imports: " + " -> ".join(cycle)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_module_size(name):
    f = MODULES[name]
    n = len(f.read_text().splitlines())
    if _rel(f) in KNOWN_OVERSIZE:
        assert n > MAX_LINES, f"{_rel(f)} has {n} lines now: remove it from KNOWN_OVERSIZE"
    else:
        assert n <= MAX_LINES, f"{_rel(f)} has {n} lines (limit {MAX_LINES}): split it"


def _unexplained_local_imports(f: Path) -> list[str]:
    """Function-level imports of ``f`` with no comment on their first line or the line
    above it."""
    text = f.read_text()
    commented = {
        tok.start[0]
        for tok in tokenize.generate_tokens(io.StringIO(text).readline)
        if tok.type == tokenize.COMMENT
    }
    _, local = _imports(ast.parse(text, str(f)))
    return [
        f"{_rel(f)}:{node.lineno} in {func}(): {ast.unparse(node)}"
        for node, func in local
        if node.lineno not in commented and node.lineno - 1 not in commented
    ]


@pytest.mark.parametrize("name", sorted(MODULES))
def test_function_level_imports_say_why(name):
    f = MODULES[name]
    bad = _unexplained_local_imports(f)
    if _rel(f) in KNOWN_UNEXPLAINED_LOCAL_IMPORTS:
        assert bad, f"{_rel(f)} is clean now: remove it from KNOWN_UNEXPLAINED_LOCAL_IMPORTS"
    else:
        assert not bad, (
            "imports belong at the top of the file; a function-level one needs a comment "
            "(same line or the line above) saying why:\n  " + "\n  ".join(bad)
        )


# --- merge conflict markers ------------------------------------------------------------------

_MARKERS = ("<<<<<<< ", ">>>>>>> ", "=======\n")


def _conflict_lines(text: str) -> list[int]:
    """1-based numbers of the lines that a merge conflict leaves behind."""
    return [
        i
        for i, line in enumerate(text.splitlines(keepends=True), 1)
        if line.startswith(_MARKERS[:2]) or line == _MARKERS[2]
    ]


def test_no_merge_conflict_markers_in_the_repository():
    root = SRC.parent
    files = subprocess.run(
        ["git", "ls-files", "*.py", "*.md", "*.toml", "*.cfg", "Makefile", ".ci/*"],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    found = {f: _conflict_lines((root / f).read_text()) for f in files if (root / f).is_file()}
    assert not {f: n for f, n in found.items() if n}
    # The check sees a real conflict.
    assert _conflict_lines("a\n<<<<<<< HEAD\nb\n=======\nc\n>>>>>>> other\n") == [2, 4, 6]
