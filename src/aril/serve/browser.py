"""Headless Chromium for the page's browser tests and its README screenshot.

Debian's ``/usr/bin/chromium`` (``apt-get install chromium``), driven by Playwright for
Python. Playwright's own browser download (``playwright install``) is never used.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

CHROMIUM = Path("/usr/bin/chromium")

CHROMIUM_ARGS = (
    "--no-sandbox",  # tests and CI run as root
    "--headless",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)


def launch(playwright: Any) -> Any:
    """Launch Debian's Chromium through a started ``sync_playwright()``.

    Raises:
        FileNotFoundError: Chromium is not installed.
    """
    if not CHROMIUM.is_file():
        raise FileNotFoundError(f"{CHROMIUM}: no Chromium; apt-get install chromium")
    return playwright.chromium.launch(executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS))


__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "launch"]
