"""The session directory of ``aril serve``: its marker, its dataset and its model bundle.

::

    SESSION/
      aril-session.json   the marker: written first, when aril serve creates the directory
      demos.npz           every demonstration of the session (the starting ones included)
      model/              the live model bundle, replaced atomically after each retrain

Every file is written to a temporary name and renamed into place, so a server killed at any
moment leaves the previous or the next version of each, never half of one. The server only
ever uses a directory it created itself: an existing non-empty directory without the marker
is refused.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from aril.data.demos import DemoDataset, atomic_write_bytes
from aril.version import __version__

MARKER = "aril-session.json"
LOCK = ".serve.lock"
DATASET = "demos.npz"
MODEL = "model"
FORMAT = "aril-serve-session"
VERSION = 1


class SessionDir:
    """An ``aril serve`` session directory, created or resumed by :meth:`open`."""

    def __init__(self, path: Path, marker: dict[str, Any], created: bool) -> None:
        self.path = path
        self.marker = marker
        self.created = created
        """Whether :meth:`open` created it (else it resumes an earlier session)."""
        self._lock_fd: int | None = None

    @property
    def task(self) -> str:
        """The session's task."""
        return str(self.marker["task"])

    @property
    def dataset_path(self) -> Path:
        """The session's dataset file."""
        return self.path / DATASET

    @property
    def model_path(self) -> Path:
        """The session's model bundle directory."""
        return self.path / MODEL

    @classmethod
    def open(cls, path: str | Path, task: str) -> SessionDir:
        """Resume the session at ``path``, or create it if ``path`` is missing or empty.

        Raises:
            FileExistsError: ``path`` exists but is not a session aril serve created.
            ValueError: the session is for another task, or its marker is unreadable.
        """
        path = Path(path)
        marker_path = path / MARKER
        if path.exists() and not path.is_dir():
            raise FileExistsError(f"{path}: exists and is not a directory; not a session")
        if marker_path.is_file():
            try:
                marker = json.loads(marker_path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise ValueError(f"{marker_path}: unreadable session marker ({e})") from None
            if not isinstance(marker, dict) or marker.get("format") != FORMAT:
                raise ValueError(f"{marker_path}: not an aril serve session marker")
            if marker.get("version") != VERSION:
                raise ValueError(f"{marker_path}: unsupported session version")
            if marker.get("task") != task:
                raise ValueError(
                    f"{path}: the session is for task {marker.get('task')!r}, not {task!r}"
                )
            sdir = cls(path, marker, created=False)
            sdir._lock()
            sdir._remove_stale_temporaries()
            return sdir
        if path.is_dir() and any(path.iterdir()):
            raise FileExistsError(
                f"{path}: exists, is not empty and was not created by aril serve "
                f"(no {MARKER}); refusing to use it"
            )
        marker = {
            "format": FORMAT,
            "version": VERSION,
            "task": task,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "aril_version": __version__,
            "episodes": 0,
        }
        path.mkdir(parents=True, exist_ok=True)
        sdir = cls(path, marker, created=True)
        sdir._write_marker()  # first: from now on the directory is known to be a session
        sdir._lock()
        return sdir

    def _lock(self) -> None:
        # One server per session. The kernel drops the lock when the process dies, however
        # it dies, so a killed server never blocks its restart.
        fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise FileExistsError(
                f"{self.path}: another aril serve is using this session"
            ) from None
        self._lock_fd = fd

    def close(self) -> None:
        """Release the session for another server."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def _write_marker(self) -> None:
        atomic_write_bytes(self.path / MARKER, json.dumps(self.marker, indent=1).encode())

    def _remove_stale_temporaries(self) -> None:
        # What a killed server can leave behind: the temporary names of atomic writes (of
        # aril.data.demos.atomic_write_bytes and ModelBundle.save), never a file that was in use.
        for p in self.path.glob(".*.tmp"):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        for p in self.path.glob(f".{MODEL}.*.old"):
            shutil.rmtree(p, ignore_errors=True)

    def has_model(self) -> bool:
        """Whether the session has a model bundle yet."""
        return (self.model_path / "manifest.json").is_file()

    def load_dataset(self) -> DemoDataset:
        """The session's dataset (empty before the first save)."""
        if not self.dataset_path.exists():
            return DemoDataset(self.task, [], {})
        return DemoDataset.load(self.dataset_path, task=self.task)

    def save_dataset(self, dataset: DemoDataset) -> None:
        """Write the dataset atomically; it is on disk when this returns."""
        dataset.save(self.dataset_path)

    def next_episode(self) -> int:
        """Count one more episode (on disk, so that a restart draws fresh instances)."""
        self.marker["episodes"] = int(self.marker.get("episodes", 0)) + 1
        self._write_marker()
        return self.marker["episodes"]


__all__ = ["DATASET", "MARKER", "MODEL", "SessionDir"]
