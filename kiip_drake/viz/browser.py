"""Screenshots of web pages (a live Meshcat page, a recorded Meshcat HTML file) with headless
Chromium (Debian: ``apt-get install chromium``), and the pixel arithmetic the tests use."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--hide-scrollbars", "--mute-audio",
                  "--run-all-compositor-stages-before-draw")


class BrowserError(RuntimeError):
    """No browser, or the browser failed to make the screenshot."""


def find_chromium() -> str | None:
    """The path of a Chromium/Chrome executable ($KIIP_CHROMIUM first), or None."""
    env = os.environ.get("KIIP_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(target, png, *, size=(1280, 800), virtual_time_ms: int = 4000,
               timeout_s: float = 60.0, attempts: int = 2) -> Path:
    """Saves a PNG of ``target`` (a URL, or the path of an HTML file) as it is after
    ``virtual_time_ms`` of page time (Chromium's virtual time runs faster than the clock when
    the page is idle, so a 20 s Meshcat replay is shot at its end in a few seconds). Uses a
    fresh profile directory each time. A browser that has not finished after ``timeout_s`` is
    killed (its whole process group) and started again, up to ``attempts`` times. Raises
    BrowserError when no browser is installed or no screenshot was written."""
    exe = find_chromium()
    if exe is None:
        raise BrowserError("no headless browser found: install Chromium "
                           "(`apt-get install chromium`) or set KIIP_CHROMIUM")
    target = str(target)
    if "://" not in target:
        path = Path(target).resolve()
        if not path.is_file():
            raise BrowserError(f"{path}: no such file")
        target = path.as_uri()
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    problems = []
    for _ in range(max(1, attempts)):
        png.unlink(missing_ok=True)
        with tempfile.TemporaryDirectory(prefix="kiip_chromium_") as profile:
            cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                   f"--window-size={int(size[0])},{int(size[1])}",
                   f"--virtual-time-budget={int(virtual_time_ms)}", f"--screenshot={png}",
                   target]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            try:
                _, err = proc.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                _kill_group(proc)
                problems.append(f"no answer within {timeout_s:g} s")
                continue
            _kill_group(proc)      # helpers it may have left behind
        if png.is_file() and png.stat().st_size > 0:
            return png
        tail = err.decode(errors="replace").strip().splitlines()[-3:]
        problems.append(f"exit {proc.returncode}: " + " | ".join(tail))
    raise BrowserError(f"{exe} wrote no screenshot of {target}: " + "; ".join(problems))


def settled_screenshot(target, png, *, max_shots: int = 4, tolerance: float = 0.001,
                       **kwargs) -> Path:
    """A screenshot of a page that has finished loading: ``target`` is shot again (each time a
    fresh browser, see :func:`screenshot`) until a shot differs in at most ``tolerance`` of its
    pixels from an earlier one, and that shot is kept at ``png``. A page whose meshes or
    textures arrive after one shot's virtual time (a loaded machine) gives two different
    pictures; comparing such a shot with another page's would count the late content as a
    difference between the pages. Any earlier shot counts, not only the one before: CI once saw
    a live Meshcat page whose loads alternated between two pictures (four consecutive
    differences of exactly 353774 px), and its picture seen twice is the settled one (a wrong
    one fails the caller's pixel checks; it cannot pass them). Raises BrowserError when no two
    of ``max_shots`` shots agree; the message lists each shot's difference from the one before."""
    png = Path(png)
    seen, changes = [], []
    tries = [png.with_name(f"{png.stem}.try{i}{png.suffix}") for i in range(max(2, max_shots))]
    try:
        for shot in tries:
            rgb = load_rgb(screenshot(target, shot, **kwargs))
            diffs = [int(changed_pixels(before, rgb).sum()) for before in seen]
            if diffs:
                changes.append(diffs[-1])
            if any(d <= tolerance * rgb.shape[0] * rgb.shape[1] for d in diffs):
                shot.replace(png)
                return png
            seen.append(rgb)
    finally:
        for shot in tries:
            shot.unlink(missing_ok=True)
    raise BrowserError(f"{target} did not settle: consecutive screenshots differ in {changes} "
                       f"pixels (tolerance {tolerance:.3%} of the image)")


def _kill_group(proc: subprocess.Popen) -> None:
    """Kills the process group that ``proc`` leads (started with start_new_session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


def load_rgb(png) -> np.ndarray:
    """(h, w, 3) uint8 pixels of a PNG."""
    from PIL import Image
    with Image.open(png) as im:
        return np.asarray(im.convert("RGB"))


def changed_pixels(a: np.ndarray, b: np.ndarray, threshold: int = 40) -> np.ndarray:
    """(h, w) bool: pixels whose colours in the two images differ by more than ``threshold``
    (sum of absolute RGB differences)."""
    if a.shape != b.shape:
        raise ValueError(f"images differ in size: {a.shape} vs {b.shape}")
    return np.abs(a.astype(np.int32) - b.astype(np.int32)).sum(axis=2) > threshold


def saturation(rgb: np.ndarray) -> np.ndarray:
    """HSV saturation in [0, 1] of (..., 3) uint8 colours (grey = 0)."""
    rgb = rgb.astype(float)
    hi, lo = rgb.max(axis=-1), rgb.min(axis=-1)
    return np.where(hi > 0, (hi - lo) / np.maximum(hi, 1e-9), 0.0)
