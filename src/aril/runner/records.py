"""The runner's records on disk: where a job's record lives, reading records back, and the
lock that keeps two runs out of one directory (:mod:`aril.runner.run` re-exports what is public).

Records live at ``OUT/records/<experiment>/<task>/<method>/seed-<seed>-<params hash>.json``;
the runner writes each once, atomically (:func:`aril.data.demos.atomic_write_bytes`).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from aril.runner.job import Job


def record_path(out_dir: str | os.PathLike, job: Job) -> Path:
    """Where the record of ``job`` lives under ``out_dir``."""
    return (
        Path(out_dir)
        / "records"
        / job.experiment
        / job.task
        / job.method
        / f"seed-{job.seed:03d}-{job.params_hash}.json"
    )


def _read_record(path: Path) -> dict[str, Any]:
    """Parse one record file; raise ``ValueError`` naming the problem if it is not valid."""
    try:
        rec = json.loads(path.read_bytes())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"unreadable: {e}") from None
    if not isinstance(rec, dict):
        raise ValueError("not a JSON object")
    for key, kind in (("job_id", str), ("params_hash", str), ("job", dict), ("metrics", dict)):
        if not isinstance(rec.get(key), kind):
            raise ValueError(f"missing or invalid {key!r}")
    return rec


def valid_record_for(path: Path, job: Job) -> dict[str, Any] | None:
    """The record of ``job`` at ``path`` if it is valid, else ``None`` (missing or corrupt):
    what :func:`run_jobs` skips."""
    if not path.exists():
        return None
    try:
        rec = _read_record(path)
    except ValueError:
        return None
    if rec["job_id"] != job.job_id or rec["params_hash"] != job.params_hash:
        return None
    return rec


def load_records(out_dir: str | os.PathLike, experiment: str | None = None) -> list[dict[str, Any]]:
    """Read back the records under ``out_dir/records``.

    Corrupt or unparseable files are skipped with a ``RuntimeWarning`` naming them; temporary
    files of interrupted writes are ignored.

    Args:
        out_dir: The ``out_dir`` given to :func:`run_jobs`.
        experiment: Only this experiment's records.

    Returns:
        The records, sorted by job id, then params hash.
    """
    root = Path(out_dir) / "records"
    if experiment is not None:
        root = root / experiment
    if not root.is_dir():
        return []
    out = []
    for path in sorted(root.rglob("*.json")):
        if path.name.startswith("."):
            continue
        try:
            out.append(_read_record(path))
        except ValueError as e:
            warnings.warn(f"skipping corrupt record {path}: {e}", RuntimeWarning, stacklevel=2)
    out.sort(key=lambda r: (r["job_id"], r["params_hash"]))
    return out


@contextlib.contextmanager
def _dir_lock(out_dir: Path) -> Iterator[None]:
    out_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(out_dir / ".runner.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(
                f"another run is writing to {out_dir}; wait for it or use another --out"
            ) from None
        yield
    finally:
        os.close(fd)  # also releases the lock


def _clean_stray_temps(out_dir: Path) -> int:
    """Remove temporary files of writes that a killed run left behind (we hold the lock)."""
    n = 0
    root = out_dir / "records"
    if root.is_dir():
        for p in root.rglob(".*.tmp"):
            p.unlink(missing_ok=True)
            n += 1
    return n


def _jsonable(obj: Any, path: str, nonfinite: list[str]) -> Any:
    """A strict-JSON copy of ``obj``: numpy scalars and arrays become Python values and
    non-finite floats become ``None`` (their key paths are listed in ``nonfinite``), so that
    every record can be read by any JSON parser, not only Python's."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        nonfinite.append(path)
        return None
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v, f"{path}.{k}", nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, f"{path}[{i}]", nonfinite) for i, v in enumerate(obj)]
    if hasattr(obj, "tolist"):  # numpy (or torch) scalars and arrays, without importing them
        return _jsonable(obj.tolist(), path, nonfinite)
    raise TypeError(f"{path} is not JSON-ready: {type(obj).__name__}")


__all__ = ["load_records", "record_path", "valid_record_for"]
