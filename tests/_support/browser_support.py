"""Driving the workbench in Debian's headless Chromium with Playwright (see shared/TESTING.md).

- :func:`chromium_or_skip`: the browser, or a skip with the reason locally; under ``CI=true`` a
  missing browser fails instead of skipping.
- :func:`launch`: a headless persistent context with the flags that work on this kind of machine.
- :func:`project`: where a world point lands on the page, from the camera the browser reported.
- :func:`workbench_pages`: a real workbench server and ``n`` Chromium pages, each a built tab.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

__all__ = [
    "CHROMIUM",
    "FLAGS",
    "chromium_or_skip",
    "close",
    "launch",
    "new_tab_task",
    "pixels",
    "project",
    "workbench_pages",
]

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_or_skip() -> str:
    """The Chromium binary; skips locally (fails under CI=true) when it or Playwright is missing."""
    problem = None
    if not os.path.exists(CHROMIUM):
        problem = f"{CHROMIUM} is missing (apt-get install -y chromium)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            problem = "playwright is not installed (pip install playwright; never `playwright install`)"
    if problem is not None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"browser tests must run in CI: {problem}")
        pytest.skip(problem)
    return CHROMIUM


def launch(playwright: Any, *, width: int = 1400, height: int = 900) -> tuple[Any, str]:
    """A headless persistent context on a fresh profile; returns ``(context, profile dir)``.

    Args:
        playwright: The object ``sync_playwright()`` gives.
        width: Viewport width.
        height: Viewport height.
    """
    profile = tempfile.mkdtemp(prefix="wb-chromium-")
    ctx = playwright.chromium.launch_persistent_context(
        profile,
        executable_path=CHROMIUM,
        headless=True,
        args=FLAGS,
        viewport={"width": width, "height": height},
        accept_downloads=True,
    )
    return ctx, profile


def close(ctx: Any, profile: str) -> None:
    """Close the context and delete its profile."""
    ctx.close()
    shutil.rmtree(profile, ignore_errors=True)


def pixels(page: Any, clip: dict[str, float] | None = None) -> np.ndarray:
    """A screenshot as an (H, W, 3) uint8 array.

    Args:
        page: The page.
        clip: Optional region ``{"x", "y", "width", "height"}``.
    """
    import io

    from PIL import Image

    png = page.screenshot(clip=clip) if clip else page.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def project(
    camera: Any, point: tuple[float, float, float], canvas: tuple[float, float] | None = None
) -> tuple[float, float]:
    """Page pixel of a world point, from a viser ``CameraHandle`` (OpenCV convention, +Z forward).

    The browser reports its render size, which viser lowers when frames are slow (software
    WebGL): the result is scaled to the canvas size on the page.

    Args:
        camera: ``client.camera`` (as the browser last reported it).
        point: The world point.
        canvas: The canvas size in page pixels (the viewport: viser's canvas fills the window);
            ``None``: the render size.
    """
    w, x, y, z = (float(v) for v in camera.wxyz)
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    p = rot.T @ (np.asarray(point, dtype=float) - np.asarray(camera.position, dtype=float))
    h, wd = float(camera.image_height), float(camera.image_width)
    f = (h / 2) / np.tan(float(camera.fov) / 2)
    u, v = wd / 2 + f * p[0] / p[2], h / 2 + f * p[1] / p[2]
    if canvas is None:
        return (u, v)
    return (u * canvas[0] / wd, v * canvas[1] / h)


def until(cond: Callable[[], bool], what: str = "condition", timeout: float = 15.0) -> None:
    """Poll ``cond`` every 50 ms until it holds; fail naming ``what`` after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def new_tab_task(page: Any, tab: Any, task: str) -> tuple[Any, Any]:
    """Pick ``task`` in the New tab's Task dropdown and wait until the switch has landed.

    The switch puts that task's typed map and formula in the fields (a callback on a worker), so
    a ``fill`` before it lands is overwritten; this returns once the page shows what the server
    holds. Returns the page's map and formula textareas.
    """
    n = tab.panels.new
    n.task.value = task
    layout = page.get_by_text("Bag or map", exact=True).locator("xpath=following::textarea[1]")
    formula = page.get_by_text("STL formula", exact=True).locator("xpath=following::textarea[1]")
    until(lambda: n.typed_task == task, f"the New tab switched to {task}")
    until(
        lambda: layout.input_value() == str(n.layout.value) and formula.input_value() == str(n.formula.value),
        "the page showing the fields the switch put there",
    )
    return layout, formula


@contextmanager
def workbench_pages(
    sessions_dir: Path,
    session: str,
    n: int = 1,
    *,
    annotator: str = "ann",
    width: int = 1400,
    height: int = 900,
) -> Iterator[tuple[Any, list[Any], list[Any]]]:
    """A workbench on ``sessions_dir/session`` and ``n`` Chromium pages, opened one after another.

    Yields ``(workbench, pages, tabs)``: ``tabs[i]`` is the server's :class:`ClientApp` of
    ``pages[i]``, already built. Everything is closed afterwards.
    """
    chromium_or_skip()
    from playwright.sync_api import sync_playwright

    from workbench.server import WorkbenchConfig, start

    wb = start(WorkbenchConfig(port=0, sessions_dir=sessions_dir, session=session, annotator=annotator))
    with sync_playwright() as p:
        ctx, profile = launch(p, width=width, height=height)
        try:
            pages: list[Any] = []
            tabs: list[Any] = []
            for k in range(1, n + 1):
                page = ctx.new_page()
                page.goto(wb.url)
                page.get_by_text("Connected").first.wait_for(timeout=30_000)
                until(lambda k=k: len(wb.app.clients) >= k, "the tab")
                tab = next(c for c in wb.app.clients.values() if c not in tabs)
                until(lambda t=tab: t.ready, "the tab to build")
                pages.append(page)
                tabs.append(tab)
            yield wb, pages, tabs
        finally:
            close(ctx, profile)
            wb.stop()
