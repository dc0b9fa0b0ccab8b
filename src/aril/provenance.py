"""Which code made a record: the git commit of aril's source tree, and whether it was dirty.

A record of a long run can span many commits (the gate benchmark's span about 20); each one
states its own, so that a report can list the commits its records come from and flag one made
from a tree with uncommitted changes. An installed aril outside a git checkout, or a machine
without git, has no commit to state: ``None``, which a report reads as "commit unknown", as it
reads records written before the field existed.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path
from typing import Any

_ROOT = Path(__file__).resolve().parent


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(_ROOT), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return None
    return out.stdout if out.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def code_provenance() -> dict[str, Any]:
    """``{"commit": sha or None, "dirty": bool or None}`` of the tree this aril runs from.

    Dirty means a tracked file differs from the commit (untracked files, such as the records
    a run is writing, do not count). Computed once per process.
    """
    head = _git("rev-parse", "HEAD")
    if head is None:
        return {"commit": None, "dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": head.strip(), "dirty": None if status is None else bool(status.strip())}


def describe(code: Any) -> str:
    """A record's ``code`` field in words: ``abc1234``, ``abc1234 (dirty tree)`` or
    ``commit unknown`` (no field, or no commit in it)."""
    if not isinstance(code, dict) or not isinstance(code.get("commit"), str):
        return "commit unknown"
    short = code["commit"][:7]
    return f"{short} (dirty tree)" if code.get("dirty") else short


__all__ = ["code_provenance", "describe"]
