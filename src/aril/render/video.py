"""Writing pictures and videos to files: MP4 (libx264) or GIF through imageio, atomically.

Every file is written to a temporary file beside its target and renamed onto it when
complete (:func:`atomic_target`), so that a failed write leaves nothing behind and an
existing file untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np

from aril.data.demos import umask_mode

VIDEO_FORMATS = {".mp4": "mp4", ".gif": "gif"}
"""Video file formats by file extension."""


def video_format(path: str | os.PathLike) -> str:
    """``mp4`` or ``gif`` from a file name; raises ``ValueError`` naming an unknown one."""
    ext = Path(path).suffix.lower()
    try:
        return VIDEO_FORMATS[ext]
    except KeyError:
        raise ValueError(
            f"{path}: unknown video format {ext or '(no extension)'!r}; use .mp4 or .gif"
        ) from None


def _temp_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder (made if missing)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    except OSError as e:
        raise ValueError(f"{path}: cannot write there ({e.strerror or e})") from None
    os.close(fd)
    return Path(name)


@contextmanager
def atomic_target(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path``, renamed onto it if the block succeeds, else removed.

    Raises:
        ValueError: ``path``'s folder cannot be made or written in (before the block runs).
    """
    tmp = _temp_beside(path)
    try:
        yield tmp
        os.chmod(tmp, umask_mode())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def check_writable(path: str | os.PathLike) -> None:
    """Fail now as writing ``path`` would later: a ``ValueError`` naming it if its folder
    cannot be made or written in. Makes the folder; leaves no file."""
    _temp_beside(Path(path)).unlink()


def png_bytes(image: np.ndarray) -> bytes:
    """``image`` (H, W, 3) uint8 encoded as PNG."""
    return iio.imwrite("<bytes>", image, extension=".png")


def write_png(path: Path, image: np.ndarray) -> None:
    """``image`` (H, W, 3) uint8 into a PNG file, atomically."""
    with atomic_target(path) as tmp:
        iio.imwrite(tmp, image, extension=".png")


class VideoSink:
    """Frames into an MP4 (libx264, yuv420p) or a GIF, both through imageio.

    A frame shown for ``repeat`` frame times is repeated in an MP4, whose frame rate is
    fixed, and is one GIF frame of ``repeat`` times the duration (Pillow would merge
    identical GIF frames anyway). The MP4 streams to ffmpeg; Pillow writes a GIF when it
    is closed, so a GIF's frames stay in memory until then.
    """

    def __init__(self, tmp: Path, fmt: str, fps: float) -> None:
        self.fmt, self.fps = fmt, fps
        self.size: tuple[int, int] | None = None
        self.durations: list[float] = []
        self.pending: np.ndarray | None = None
        if fmt == "mp4":
            self.writer: Any = iio2.get_writer(
                tmp,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                pixelformat="yuv420p",
                quality=8,
                macro_block_size=2,  # frame sizes are even: never resized
                ffmpeg_log_level="error",
            )
        else:
            self.writer = iio.imopen(tmp, "w", plugin="pillow", extension=".gif")

    def add(self, frame: np.ndarray, repeat: int = 1) -> None:
        h, w = frame.shape[:2]
        if self.size is None:
            if h % 2 or w % 2:
                raise ValueError(f"video frames must have even sizes, got {w}x{h}")
            self.size = (w, h)
        elif self.size != (w, h):
            raise ValueError(f"frame of {w}x{h} in a video of {self.size[0]}x{self.size[1]}")
        if self.fmt == "mp4":
            for _ in range(repeat):
                self.writer.append_data(frame)
            return
        # One frame is held back, so that the last write can carry the GIF-wide options
        # (every frame's duration) that Pillow applies when the file is closed.
        if self.pending is not None:
            self.writer.write(self.pending, is_batch=False)
        self.pending = frame
        self.durations.append(1000.0 * repeat / self.fps)

    def close(self) -> None:
        if self.fmt == "gif" and self.pending is not None:
            self.writer.write(self.pending, is_batch=False, duration=self.durations, loop=0)
            self.pending = None
        self.writer.close()

    def abort(self) -> None:
        # The temporary file goes anyway; keep the error that got us here.
        with contextlib.suppress(Exception):
            self.writer.close()
