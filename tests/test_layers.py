"""The layers of ``src/aril``: every import points down or sideways, never up, and no modules
or packages import each other in a circle.

Bottom to top (:data:`LAYERS`): plain values (``settings``, ``kernels``, ``version``,
``provenance``), the tasks, the envs, data, learning, gates, loops, rendering, the runner,
the experiments, the front ends (``report``, ``bench``, ``serve``), the command line, and the
entry points (the package root, which registers the tasks, and every ``__main__``).

The check reads the source with ``ast`` and imports nothing. It sees every import statement:
at module level, under ``if TYPE_CHECKING:``, in ``try`` blocks, class bodies and inside
functions. An upward arrow anywhere fails; a circle fails among module-level imports
(``TYPE_CHECKING`` ones included: a circle of annotations is still two modules that each
need the other), and among packages, counting each package as one box, for every import.

An import statement's edges go to the modules it names: ``from aril.a import x`` is an edge
to ``aril.a.x`` when that is a module, else to ``aril.a``; ``import aril.a.b`` to
``aril.a.b``. The parents that Python runs first (``aril``, ``aril.a``) are left out, as in
``tests/test_imports.py``: a package that imports its submodules would otherwise be in a
circle with each of them.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "aril"

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("values", ("aril.settings", "aril.kernels", "aril.version", "aril.provenance")),
    ("tasks", ("aril.tasks",)),
    ("envs", ("aril.envs",)),
    ("data", ("aril.data",)),
    ("learn", ("aril.learn",)),
    ("gate", ("aril.gate",)),
    ("loop", ("aril.loop",)),
    ("render", ("aril.render",)),
    ("runner", ("aril.runner",)),
    ("experiments", ("aril.experiments",)),
    ("front", ("aril.report", "aril.bench", "aril.serve")),
    ("cli", ("aril.cli",)),
)
"""(layer, the modules and packages in it), bottom first. The root package and every
``__main__`` are the ``entry`` layer above them all."""

ENTRY = "entry"
RANK = {name: i for i, (name, _) in enumerate(LAYERS)} | {ENTRY: len(LAYERS)}


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name, or ``None`` if no layer claims it."""
    if module == "aril" or module.rsplit(".", 1)[-1] == "__main__":
        return ENTRY
    for name, members in LAYERS:
        if any(_within(module, m) for m in members):
            return name
    return None


def modules(package: Path = PACKAGE) -> dict[str, Path]:
    """Dotted module name -> file, for every module under ``package``."""
    out = {}
    for f in sorted(package.rglob("*.py")):
        parts = list(f.relative_to(package.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = f
    return out


@dataclass(frozen=True)
class Arrow:
    """One import edge: ``source`` imports ``target`` at ``line`` of ``path``."""

    source: str
    target: str
    path: Path
    line: int
    module_level: bool
    """Runs when ``source`` is imported (or is a ``TYPE_CHECKING`` import), not in a function."""

    def where(self) -> str:
        try:
            rel = self.path.relative_to(SRC.parent)
        except ValueError:
            rel = self.path
        return f"{rel}:{self.line}"


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def arrows(mods: dict[str, Path], source: str, text: str, path: Path) -> list[Arrow]:
    """Every import of a module of ``mods`` in the source ``text`` of module ``source``."""
    tree = ast.parse(text, str(path))
    package = source if _is_package(path) else source.rpartition(".")[0]

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    out: list[Arrow] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            targets: list[str | None] = []
            if isinstance(child, ast.Import):
                targets = [resolve(a.name) for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")
                    parts = parts[: len(parts) - child.level + 1]
                    base = ".".join([*parts, base] if base else parts)
                for a in child.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in mods else resolve(base))
            for t in targets:
                if t is not None and t != source:
                    out.append(Arrow(source, t, path, child.lineno, top))
            inner = isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            visit(child, top and not inner)

    visit(tree, True)
    return out


def all_arrows(mods: dict[str, Path]) -> list[Arrow]:
    return [a for name, f in mods.items() for a in arrows(mods, name, f.read_text(), f)]


def upward(arrows_: list[Arrow]) -> list[str]:
    """One line per import that points up a layer."""
    bad = []
    for a in arrows_:
        lf, lt = layer_of(a.source), layer_of(a.target)
        if lf is not None and lt is not None and RANK[lt] > RANK[lf]:
            bad.append(f"{a.where()}: {a.source} -> {a.target} ({lf} -> {lt})")
    return bad


def cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` (``[a, b, ..., a]``), or ``None``."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        path.append(n)
        for m in sorted(graph.get(n, ())):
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


def module_graph(arrows_: list[Arrow]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for a in arrows_:
        if a.module_level:
            graph.setdefault(a.source, set()).add(a.target)
    return graph


def package_of(module: str, mods: dict[str, Path]) -> str:
    """The box a module counts in: its package (a ``__main__`` is a box of its own)."""
    if module.rsplit(".", 1)[-1] == "__main__" or _is_package(mods[module]):
        return module
    return module.rpartition(".")[0]


def package_graph(arrows_: list[Arrow], mods: dict[str, Path]) -> dict[str, set[str]]:
    """Package -> the packages it imports from, for every import. A package and the packages
    inside it are one box's inside and not an edge (``aril.tasks`` registers
    ``aril.tasks.fetch``'s tasks)."""
    graph: dict[str, set[str]] = {}
    for a in arrows_:
        s, t = package_of(a.source, mods), package_of(a.target, mods)
        if not (_within(s, t) or _within(t, s)):
            graph.setdefault(s, set()).add(t)
    return graph


MODULES = modules()
ARROWS = all_arrows(MODULES)


# --- the checker itself -----------------------------------------------------------------------


def _planted(files: dict[str, str]) -> tuple[dict[str, Path], list[Arrow]]:
    """A pretend package from ``{dotted name: source}`` (paths only name the modules)."""
    mods = {
        name: PACKAGE.parent / (name.replace(".", "/") + ("/__init__.py" if pkg else ".py"))
        for name in files
        for pkg in [any(other.startswith(name + ".") for other in files)]
    }
    return mods, [a for n, text in files.items() for a in arrows(mods, n, text, mods[n])]


def test_the_checker_sees_an_upward_import():
    mods, found = _planted(
        {
            "aril": "",
            "aril.settings": "",
            "aril.learn": "",
            "aril.learn.train": "import numpy\n\ndef f():\n    from aril.gate import uncertainty\n",
            "aril.gate": "",
            "aril.gate.uncertainty": "from aril.learn.train import f\n",
            "aril.tasks": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
            "    from aril.envs import make_env\n",
            "aril.tasks.registry": "",
            "aril.envs": "from aril.tasks import Task\nfrom aril import settings\n",
        }
    )
    assert upward(found) == [
        "src/aril/learn/train.py:4: aril.learn.train -> aril.gate.uncertainty (learn -> gate)",
        "src/aril/tasks/__init__.py:3: aril.tasks -> aril.envs (tasks -> envs)",
    ]
    # ...the module-level circle through TYPE_CHECKING (not the one through a function)...
    assert cycle(module_graph(found)) == ["aril.envs", "aril.tasks", "aril.envs"]
    # ...and, packages as boxes, the one through a function too.
    assert cycle(package_graph(found, mods)) == ["aril.gate", "aril.learn", "aril.gate"]


def test_the_checker_sees_circles():
    assert cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_graph_is_not_empty_by_mistake():
    pairs = {(a.source, a.target) for a in ARROWS}
    assert ("aril.learn.inference", "aril.learn.nets") in pairs
    assert ("aril.gate.estimators", "aril.learn.inference") in pairs
    assert ("aril.tasks.fetch.task", "aril.tasks.fetch.env") in pairs  # in a function
    assert len(pairs) > 300


# --- the package ------------------------------------------------------------------------------


def test_every_module_has_a_layer():
    loose = sorted(m for m in MODULES if layer_of(m) is None)
    assert not loose, f"modules outside every layer (add them to LAYERS): {loose}"


def test_no_upward_import():
    bad = upward(ARROWS)
    assert not bad, "imports from a higher layer into a lower one:\n  " + "\n  ".join(bad)


def test_no_module_import_circle():
    found = cycle(module_graph(ARROWS))
    assert found is None, "import circle (module level or TYPE_CHECKING): " + " -> ".join(found)


def test_no_module_import_circle_through_functions():
    graph: dict[str, set[str]] = {}
    for a in ARROWS:
        graph.setdefault(a.source, set()).add(a.target)
    found = cycle(graph)
    assert found is None, "import circle through function-level imports: " + " -> ".join(found)


def test_no_package_import_circle():
    found = cycle(package_graph(ARROWS, MODULES))
    assert found is None, "packages import each other in a circle: " + " -> ".join(found)
