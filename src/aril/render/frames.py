"""Drawing on frames: colours, fonts, caption bands, the composed frame and the tile grid.

Caption text is drawn with Pillow on the band alone (the rest of the frame is untouched);
DejaVu Sans ships with matplotlib, so the font is always there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
from matplotlib import font_manager
from PIL import Image, ImageDraw, ImageFont

PANEL_FRACTION = 1 / 3
"""Height of the trace panel as a fraction of the camera frame's height."""

# Colours (RGB) of the caption bands and of the trace.
POLICY_RGB = (31, 119, 180)
ALARM_RGB = (214, 39, 40)
EXPERT_RGB = (230, 126, 0)
SOLVED_RGB = (34, 139, 34)
FAILED_RGB = (178, 24, 24)
AFTER_RGB = (120, 120, 120)

Caption = tuple[list[str], tuple[int, int, int]]
"""Lines of text and the colour of their band."""


def hex_colour(rgb: tuple[int, int, int]) -> str:
    """``#rrggbb`` of an RGB triple (matplotlib's colour form)."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def check_size(width: int, height: int) -> None:
    """Raise ``ValueError`` unless ``width`` and ``height`` are even integers >= 64."""
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 64 or v % 2:
            raise ValueError(f"{name} must be an even integer >= 64, got {v!r}")


def panel_height(height: int) -> int:
    """Height (even) of the trace panel under a camera frame ``height`` pixels high."""
    return 2 * max(20, round(height * PANEL_FRACTION / 2))


def font_size(width: int) -> int:
    """Caption font size (pixels) for a frame ``width`` pixels wide."""
    return max(9, round(width / 36))


def band_height(size: int, lines: int) -> int:
    """Height of a caption band of ``lines`` lines at font size ``size``."""
    return round(size * 1.35) * lines + round(size * 0.5)


@lru_cache(maxsize=8)
def _font(size: int, bold: bool = False) -> Any:
    """DejaVu Sans at ``size`` pixels: it ships with matplotlib, so it is always there."""
    prop = font_manager.FontProperties(family="DejaVu Sans", weight="bold" if bold else "normal")
    return ImageFont.truetype(font_manager.findfont(prop), size)


def band(
    img: np.ndarray,
    lines: Sequence[str],
    rgb: tuple[int, int, int],
    where: str = "top",
    right: str = "",
    alpha: float = 0.8,
    size: int | None = None,
) -> None:
    """Paint a caption band with ``lines`` of text over the top or bottom of ``img``.

    A solid swatch of ``rgb`` at the band's left edge says who acts at a glance (and gives
    tests a pixel to check); the rest of the band is ``rgb`` blended over the picture.
    ``size``: font size in pixels (default: scaled to the width of ``img``).
    """
    h, w = img.shape[:2]
    size = font_size(w) if size is None else size
    line_h = round(size * 1.35)
    bh = min(h, band_height(size, len(lines)))
    rows = slice(0, bh) if where == "top" else slice(h - bh, h)
    region = img[rows].astype(np.float32)
    region = region * (1.0 - alpha) + np.asarray(rgb, dtype=np.float32) * alpha
    pil = Image.fromarray(region.astype(np.uint8))
    draw = ImageDraw.Draw(pil)
    sw = max(4, size // 2)
    draw.rectangle((0, 0, sw - 1, bh - 1), fill=rgb)
    pad = round(size * 0.25)
    for i, text in enumerate(lines):
        font = _font(size, bold=i == 0)
        draw.text((sw + pad + 2, pad + i * line_h), text, fill=(255, 255, 255), font=font)
    if right:
        font = _font(max(8, size - 2))
        tw = draw.textlength(right, font=font)
        draw.text((w - tw - pad - 2, pad + 1), right, fill=(235, 235, 235), font=font)
    img[rows] = np.asarray(pil)


def caption(actor: str, t: int, alarm: int | None) -> Caption:
    """The top caption of the video frame of step ``t``, in which ``actor`` acts."""
    if actor == "alarm":
        return [f"ALARM at step {t}: expert takes over"], ALARM_RGB
    if actor == "expert" or (actor == "end" and alarm is not None):
        return [f"expert  (step {t}; ALARM at step {alarm})"], EXPERT_RGB
    return [f"policy  (step {t})"], POLICY_RGB


def compose(
    camera: np.ndarray,
    panel: np.ndarray,
    top: Caption,
    right: str = "",
    bottom: Caption | None = None,
) -> np.ndarray:
    """Camera frame with its caption bands, above the trace panel."""
    img = np.array(camera, dtype=np.uint8, copy=True)
    band(img, top[0], top[1], "top", right=right)
    if bottom is not None:
        band(img, [x for x in bottom[0] if x], bottom[1], "bottom", alpha=0.88)
    return np.concatenate([img, panel], axis=0)


def grid(tiles: Sequence[np.ndarray], columns: int, gap: int = 4) -> np.ndarray:
    """Tiles (all one size) in rows of ``columns``, on white, ``gap`` pixels apart."""
    h, w = tiles[0].shape[:2]
    cols = min(columns, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    out = np.full((rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 255, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = tile
    return out
