"""The README's screenshot of ``aril serve`` during an alarm, and the page's frame rate.

Collects ``--demos`` expert demonstrations and trains a model on them (the task's default
training config), then runs ``python -m aril.serve`` twice on fresh sessions in a temporary
directory, each watched by headless Chromium (:mod:`aril.serve.browser`):

1. **Frame rate.** With no alarms (k = 1e9) and no pause between episodes, the robot runs its
   policy without stopping, so every control step is a new picture. Every 0.5 s for
   ``--fps-seconds``, the script reads the rate the page measures: new frames received per
   second over its last 2 s, and the control loop's rate.
2. **Screenshot.** With the gate ``dae_rollout`` T=5, k = ``--multiple``, it waits for an
   alarm at step ``--min-step`` or later (earlier ones are declined with Done, which ends
   the episode) and saves a screenshot of the whole page.

::

    python scripts/serve_screenshot.py --out docs/media/serve_alarm.png
"""

from __future__ import annotations

import argparse
import contextlib
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from aril.data.demos import collect
from aril.gate.fitting import fit
from aril.serve.browser import launch

VIEWPORT = {"width": 1140, "height": 1000}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="pick_and_place")
    p.add_argument("--demos", type=int, default=20, help="expert demonstrations to train on")
    p.add_argument("--multiple", type=float, default=6.0, help="gate threshold multiple k")
    p.add_argument("--min-step", type=int, default=4, help="earliest alarm step to show")
    p.add_argument("--fps-seconds", type=float, default=20.0, help="frame-rate sampling time")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this (s)")
    p.add_argument("--out", default="docs/media/serve_alarm.png")
    args = p.parse_args()

    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as pw:
        tmp_path = Path(tmp)
        ds = collect(args.task, args.demos, seed=0)
        ds.save(tmp_path / "demos.npz")
        fit(ds).save(tmp_path / "model")
        browser = launch(pw)
        base = ["--task", args.task, "--model", str(tmp_path / "model")]
        base += ["--demos", str(tmp_path / "demos.npz")]

        if args.fps_seconds > 0:
            with _server(tmp_path, "fps", [*base, "--multiple", "1e9", "--pause", "0"]) as url:
                page = _open(browser, url)
                fps, hz, render_ms = _sample_rates(page, args.fps_seconds)
                page.close()
            print(
                f"robot running continuously, {len(fps)} samples over {args.fps_seconds:g} s: "
                f"frames received by the page median {statistics.median(fps):.1f}/s "
                f"(min {min(fps):.1f}, max {max(fps):.1f}); control loop median "
                f"{statistics.median(hz):.1f} Hz (min {min(hz):.1f}); server render + JPEG "
                f"median {statistics.median(render_ms):.1f} ms a frame"
            )

        with _server(tmp_path, "alarm", [*base, "--multiple", str(args.multiple)]) as url:
            page = _open(browser, url)
            _wait_for_alarm(page, args.min_step, time.monotonic() + args.timeout)
            time.sleep(0.5)  # let the plots and the banner settle
            out = Path(args.out)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out), full_page=True)
            alarm = page.evaluate("window.aril.alarm")
        browser.close()
    print(f"wrote {out}: alarm at step {alarm['step']} of episode {alarm['episode']}")
    return 0


@contextlib.contextmanager
def _server(tmp: Path, name: str, args: list[str]) -> Iterator[str]:
    """``python -m aril.serve`` on a fresh session; yields its URL."""
    log = tmp / f"{name}.log"
    cmd = [sys.executable, "-m", "aril.serve", "--port", "0", "--session", str(tmp / name)]
    with open(log, "wb") as err:
        proc = subprocess.Popen([*cmd, *args], stdin=subprocess.DEVNULL, stdout=err, stderr=err)
    try:
        yield _wait_url(log, proc)
    finally:
        proc.terminate()
        proc.wait(10)


def _open(browser, url: str):
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(url)
    page.wait_for_function("window.aril && window.aril.hello !== null")
    return page


def _sample_rates(page, seconds: float) -> tuple[list[float], list[float], list[float]]:
    time.sleep(3.0)  # the page's 2 s window fills first
    fps: list[float] = []
    hz: list[float] = []
    render: list[float] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        s = page.evaluate("window.aril.status")
        fps.append(page.evaluate("window.aril.fps"))
        hz.append(s["rate_hz"])
        render.append(s["render_ms"])
        time.sleep(0.5)
    return fps, hz, render


def _wait_url(log: Path, proc: subprocess.Popen) -> str:
    for _ in range(1200):
        m = re.search(r"serving .* on (http://\S+/)", log.read_text())
        if m:
            return m.group(1)
        if proc.poll() is not None:
            raise RuntimeError(f"aril serve exited:\n{log.read_text()}")
        time.sleep(0.1)
    raise RuntimeError(f"aril serve did not start:\n{log.read_text()}")


def _wait_for_alarm(page, min_step: int, deadline: float) -> None:
    """Return at the first alarm at ``min_step`` or later; decline earlier ones."""
    declined = -1
    while time.monotonic() < deadline:
        s = page.evaluate("window.aril.status")
        a = page.evaluate("window.aril.alarm")
        if s["mode"] == "alarm" and a is not None:
            if a["step"] >= min_step:
                return
            if declined != s["episode"]:
                declined = s["episode"]
                page.keyboard.press("Enter")  # too early to show much: decline, next episode
        time.sleep(0.2)
    raise RuntimeError("no alarm late enough before the timeout")


if __name__ == "__main__":
    sys.exit(main())
