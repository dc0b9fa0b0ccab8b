"""The documentation site's checks of names: docstring roles and the pages' module paths.

Two entry points, both named in ``mkdocs.yml``:

- ``SphinxRoles``, a Griffe extension (mkdocstrings' python handler loads it). aril's
  docstrings cross-reference with Sphinx roles (``:class:`aril.gate.monitor.Monitor```,
  ``:func:`~aril.learn.train.fit```, ``:meth:`to_dict```). Markdown has no roles, so each one
  is rewritten before rendering: a name that resolves in the loaded package becomes an
  optional cross-reference (a link when the object has a rendered anchor, code text when it
  has none, e.g. a private helper); a name outside aril, or a short name that resolves in no
  enclosing scope, becomes code text. A fully qualified ``aril.`` name that names nothing
  (a module that was moved or removed) is a warning, so ``mkdocs build --strict`` fails on it,
  as it does on a double-backtick literal ``aril.x.y`` that names nothing.
- ``on_page_markdown`` / ``on_post_build``, MkDocs hooks. Every ``aril.x.y`` path and every
  ``from aril.x import a, b`` in the hand-written pages (``docs/*.md``, ``docs/api/*.md``) and
  in ``README.md`` must name something in ``src/aril``; one that does not is a warning, so the
  strict build fails on it too. The committed records' reports under ``docs/results/`` are
  generated, and not checked.

Set ``ARIL_DOCS_ROLES_LOG=FILE`` to write every role that stayed code text to FILE.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path
from typing import Any

import griffe

_log = logging.getLogger("mkdocs.plugins.aril_docs")

_ROLE = re.compile(
    r":(?:py:)?(?P<role>class|func|meth|mod|attr|data|obj|exc|const|type):"
    r"`(?P<body>[^`]+)`"
)
_LITERAL = re.compile(r"``(?P<path>aril(?:\.[A-Za-z_]\w*)+)``")


def _resolve(collection: Any, path: str) -> Any | None:
    """The object at ``path`` in the loaded modules, or None (aliases followed)."""
    try:
        obj = collection[path]
    except (KeyError, ValueError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return None
    if isinstance(obj, griffe.Alias):
        try:
            obj.final_target  # noqa: B018 -- raises when the alias points nowhere
        except (griffe.AliasResolutionError, griffe.CyclicAliasError):
            return None
    return obj


def _in_scopes(obj: Any, name: str) -> Any | None:
    """A short name looked up in obj, then in each enclosing class, module and package."""
    first, _, rest = name.partition(".")
    scope = obj
    while scope is not None:
        members = getattr(scope, "members", {})
        if first in members:
            target = members[first]
            try:
                for part in rest.split(".") if rest else []:
                    target = target.members[part]
                if isinstance(target, griffe.Alias):
                    target.final_target  # noqa: B018
                return target
            except (KeyError, AttributeError, griffe.AliasResolutionError, griffe.CyclicAliasError):
                return None
        scope = scope.parent
    return None


_SECTION = re.compile(r"^(?P<indent>\s*)(?:Args|Arguments|Parameters|Params|Keyword Args):\s*$")
_GROUPED = re.compile(
    r"^(?P<indent>\s+)(?P<names>\w+(?:\s*,\s*\w+)+)(?P<rest>\s*(?:\([^)]*\))?:.*)$"
)


def _deeper(lines: list[str], k: int, indent: int) -> bool:
    """Whether line k exists and is indented more than ``indent`` (a continuation)."""
    return k < len(lines) and len(lines[k]) - len(lines[k].lstrip()) > indent


def _split_grouped_params(text: str) -> str:
    """``a, b: what they are`` in an Args section, as one entry per name (Google style has
    one name an entry; griffe would read ``a, b`` as one parameter that does not exist)."""
    lines = text.split("\n")
    out: list[str] = []
    i = 0
    section_indent: int | None = None
    while i < len(lines):
        line = lines[i]
        if (m := _SECTION.match(line)) is not None:
            section_indent = len(m["indent"])
            out.append(line)
            i += 1
            continue
        indent = len(line) - len(line.lstrip())
        if section_indent is not None and line.strip() and indent <= section_indent:
            section_indent = None
        g = _GROUPED.match(line) if section_indent is not None else None
        if g is None:
            out.append(line)
            i += 1
            continue
        block = [lines[i]]
        i += 1
        while i < len(lines) and _deeper(lines, i if lines[i].strip() else i + 1, indent):
            block.append(lines[i])
            i += 1
        for name in (n.strip() for n in g["names"].split(",")):
            out.append(f"{g['indent']}{name}{g['rest']}")
            out.extend(block[1:])
    return "\n".join(out)


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles as cross-references or code; warn on aril names that name nothing."""

    def __init__(self) -> None:
        super().__init__()
        self.unresolved: list[str] = []

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if pkg.name != "aril":
            return
        seen: set[int] = set()
        self._walk(pkg, loader.modules_collection, seen)
        if log_file := os.environ.get("ARIL_DOCS_ROLES_LOG"):
            Path(log_file).write_text("\n".join(self.unresolved) + "\n")

    def _walk(self, obj: griffe.Object, collection: Any, seen: set[int]) -> None:
        if id(obj) in seen:
            return
        seen.add(id(obj))
        if obj.docstring is not None:
            text = _split_grouped_params(obj.docstring.value)
            obj.docstring.value = self._rewrite(obj, text, collection)
        for member in obj.members.values():
            if not isinstance(member, griffe.Alias):
                self._walk(member, collection, seen)

    def _rewrite(self, obj: griffe.Object, text: str, collection: Any) -> str:
        where = f"{obj.path} ({obj.relative_filepath}:{obj.lineno})"

        def role(m: re.Match[str]) -> str:
            body = m["body"].strip()
            explicit = re.fullmatch(r"(?P<title>.*?)\s*<(?P<target>[^<>]+)>", body)
            if explicit:
                title, target = explicit["title"], explicit["target"]
            else:
                title, target = None, body
            short = target.startswith("~")
            target = re.sub(r"\s+", "", target).lstrip("~!").removesuffix("()")
            if target.startswith("."):  # relative to the module (Sphinx's leading dot)
                module = obj if obj.is_module else obj.module
                target = f"{module.path}{target}"
            if title is None:
                title = target.rsplit(".", 1)[-1] if short else target
            if target.startswith("aril."):
                found = _resolve(collection, target)
                if found is None:
                    _log.warning("docstring of %s names %s, which does not exist", where, target)
                    return f"`{title}`"
            elif target == "aril":
                found = collection["aril"]
            else:
                found = _in_scopes(obj, target)
                if found is None:
                    self.unresolved.append(f"{where}: :{m['role']}:`{body}`")
                    return f"`{title}`"
            path = found.path
            return f'<autoref identifier="{path}" optional><code>{title}</code></autoref>'

        def literal(m: re.Match[str]) -> str:
            if _resolve(collection, m["path"]) is None:
                _log.warning("docstring of %s names %s, which does not exist", where, m["path"])
            return m[0]

        return _LITERAL.sub(literal, _ROLE.sub(role, text))


# ---- MkDocs hooks: the pages' aril names -------------------------------------------------

_PATH = re.compile(r"(?<![\w./-])aril(?:\.[A-Za-z_]\w*)+(?!\.?\w)")
_FILE_SUFFIXES = (".md", ".py", ".json", ".png", ".txt")
_FROM = re.compile(r"^\s*from (aril(?:\.\w+)*) import \(?([\w, ]+)\)?", re.MULTILINE)
_package: griffe.Module | None = None


def _aril(config: Any) -> griffe.Module:
    global _package
    if _package is None:
        src = Path(config["config_file_path"]).parent / "src"
        _package = griffe.load("aril", search_paths=[str(src)], resolve_aliases=False)
    return _package


def _exists(pkg: griffe.Module, path: str) -> bool:
    parts = path.split(".")[1:]
    obj: Any = pkg
    for i, part in enumerate(parts):
        try:
            obj = obj.members[part]
            if isinstance(obj, griffe.Alias):
                obj = obj.final_target
        except (KeyError, AttributeError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            # an attribute of an instance (a dataclass field set in __init__) is not a member
            return i > 0 and isinstance(obj, griffe.Class) and i == len(parts) - 1
    return True


def _check_text(text: str, source: str, pkg: griffe.Module) -> None:
    for m in _PATH.finditer(text):
        path = m[0]
        if path.endswith(_FILE_SUFFIXES):
            continue
        if not _exists(pkg, path):
            _log.warning("%s names %s, which does not exist in src/aril", source, path)
    for m in _FROM.finditer(text):
        for name in (n.strip() for n in m[2].split(",")):
            if name and not _exists(pkg, f"{m[1]}.{name}"):
                _log.warning("%s imports %s from %s, which does not exist", source, name, m[1])


def _unescape_code_pipes(row: re.Match[str]) -> str:
    return re.sub(r"`[^`]*`", lambda m: m[0].replace("\\|", "|"), row[0])


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any, **kwargs: Any) -> str:
    # The reports fold tables into <details>, where GitHub reads Markdown and Python-Markdown
    # reads it only when told (md_in_html).
    markdown = re.sub(r"<details>", '<details markdown="1">', markdown)
    # A pipe in a table cell's code: GitHub needs it escaped (\|), Python-Markdown reads the
    # code span first and would show the backslash.
    markdown = re.sub(r"^\|.*$", _unescape_code_pipes, markdown, flags=re.MULTILINE)
    if not page.file.src_uri.startswith("results/"):
        text = re.sub(r"^:::.*$", "", markdown, flags=re.MULTILINE)  # mkdocstrings' own blocks
        _check_text(text, f"docs/{page.file.src_uri}", _aril(config))
    return markdown


def on_post_build(config: Any, **kwargs: Any) -> None:
    readme = Path(config["config_file_path"]).parent / "README.md"
    if readme.exists():
        _check_text(readme.read_text(), "README.md", _aril(config))
