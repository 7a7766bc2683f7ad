"""The keyboard shortcuts, pressed in Debian's headless Chromium on the real page.

Undo (Ctrl+Z), redo (Ctrl+Y), wait (Alt+W), submit (Ctrl+Enter) and next (Alt+N) are viser
command hotkeys: the page's own key handler turns each into a command trigger. Every press is
checked by what the page shows afterwards (the verdict's step counter and class, the "Saved as
golden" notification, the environment title), and submit by the record on disk.
"""

from __future__ import annotations

import io
import itertools
import json
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import until as _until
from browser_support import workbench_pages

from workbench.app import ClientApp
from workbench.controller import suggest_plan
from workbench.scene import grid_camera
from workbench.server import Workbench

pytestmark = [pytest.mark.gui, pytest.mark.browser]


@pytest.fixture
def page_and_tab(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp]]:
    with workbench_pages(tmp_path / "sessions", "keys", annotator="kim") as (wb, pages, tabs):
        page, tab = pages[0], tabs[0]
        yield wb, page, tab


def _verdict(page: Any) -> str:
    return str(page.locator("#verdict").first.inner_text())


def _title(page: Any) -> str:
    return str(page.locator("#env-title").first.inner_text())


def _press(page: Any, keys: str, shows: Callable[[], bool], what: str) -> None:
    """Press a shortcut with the focus on the page itself (not in a text field)."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press(keys)
    _until(shows, f"{keys} to show {what}")


def test_hotkeys_undo_redo_submit_next_and_wait(page_and_tab: tuple[Workbench, Any, ClientApp]) -> None:
    wb, page, tab = page_and_tab
    entry = tab.ctl.entry
    assert entry.task == "blockworld"
    n = len(entry.blocks)
    _until(lambda: entry.id in _title(page), "the first environment's title")
    assert "step 0" in _verdict(page) and "incomplete" in _verdict(page)

    page.get_by_role("button", name="Suggest", exact=True).click()
    _until(lambda: f"step {n}" in _verdict(page), "the suggested stack")
    assert "safe" in _verdict(page)

    _press(page, "Control+z", lambda: "step 0" in _verdict(page), "the undone stack")
    assert "incomplete" in _verdict(page) and tab.ctl.steps == []
    _press(page, "Control+y", lambda: f"step {n}" in _verdict(page), "the redone stack")
    assert "Class: safe" in _verdict(page)

    _press(page, "Control+Enter", lambda: page.get_by_text("Saved as golden").count() > 0, "the saved note")
    saved = json.loads(wb.app.session.export_log().decode().splitlines()[-1])
    assert saved["env_id"] == entry.id and saved["kind"] == "golden" and saved["annotator"] == "kim"
    assert len(saved["trajectory"]) == n

    _until(lambda: entry.id not in _title(page), "the next unannotated environment after the save")
    advanced = tab.ctl.entry.id
    _until(lambda: advanced in _title(page), "its title")
    _press(page, "Alt+n", lambda: advanced not in _title(page), "the next environment")
    nxt = tab.ctl.entry
    assert nxt.id not in (entry.id, advanced) and nxt.id in _title(page) and "step 0" in _verdict(page)

    path = wb.app.catalog.filtered(task="pathplanning")[0]
    with tab.lock:  # jump to a map: the wait shortcut is for path planning
        tab.ctl.open(path.id)
        tab.refresh()
    _until(lambda: path.id in _title(page) and "step 0" in _verdict(page), "the map")
    _press(page, "Alt+w", lambda: "step 1" in _verdict(page), "one waited step")
    start_cell = tuple(path.env.start)
    assert tab.ctl.steps == [start_cell, start_cell]
    _press(page, "Alt+w", lambda: "step 2" in _verdict(page), "a second waited step")
    _press(page, "Control+z", lambda: "step 1" in _verdict(page), "the undone wait")


def test_letters_arrows_and_enter_annotate_without_the_mouse(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    entry = tab.ctl.entry
    order = [str(b) for b in suggest_plan(entry)]
    _until(lambda: entry.id in _title(page), "the first environment's title")
    # Typing in a text field is typing, not placing blocks.
    page.evaluate(  # focus the annotator field (found by its value: it has no stable id)
        "Array.from(document.querySelectorAll('input')).find(e => e.value === 'kim').focus()"
    )
    page.keyboard.type("".join(order))  # the very keys that would place the blocks
    _until(
        lambda: tab.panels.annotate.annotator.value == "kim" + "".join(order),
        "the typed name to reach the server",
    )
    assert tab.ctl.steps == []
    for k, b in enumerate(order, start=1):  # one key per block
        _press(page, f"Shift+{b}" if b.isupper() else b, lambda k=k: f"step {k}" in _verdict(page), b)
    assert "Class: safe" in _verdict(page)
    _press(page, "Enter", lambda: page.get_by_text("Saved as golden").count() > 0, "the saved note")
    saved = json.loads(wb.app.session.export_log().decode().splitlines()[-1])
    assert saved["trajectory"] == order and saved["env_id"] == entry.id

    path = wb.app.catalog.filtered(task="pathplanning")[0]
    with tab.lock:
        tab.ctl.open(path.id)
        tab.refresh()
    _until(lambda: path.id in _title(page) and "step 0" in _verdict(page), "the map")
    plan = suggest_plan(path)
    keys = {(0, 1): "ArrowUp", (0, -1): "ArrowDown", (-1, 0): "ArrowLeft", (1, 0): "ArrowRight"}
    for k, (a, b) in enumerate(itertools.pairwise(plan), start=1):
        d = (b[0] - a[0], b[1] - a[1])
        _press(
            page,
            keys.get(d, "Space"),
            lambda k=k: re.search(rf"step {k}\b", _verdict(page)) is not None,
            f"step {k}",
        )
    assert tab.ctl.steps == [tuple(c) for c in plan] and "Class: safe" in _verdict(page)


def test_a_reload_comes_back_as_the_same_annotator_with_the_work_in_progress(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    page.evaluate(
        "(() => { const e = Array.from(document.querySelectorAll('input')).find(e => e.value === 'kim');"
        " e.focus(); e.select(); })()"
    )
    page.keyboard.type("bob")
    _until(lambda: tab.ctl.annotator == "bob", "the tab to annotate as bob")
    entry = tab.ctl.entry
    first = str(suggest_plan(entry)[0])
    _press(
        page, f"Shift+{first}" if first.isupper() else first, lambda: "step 1" in _verdict(page), "a block"
    )
    page.reload()
    page.get_by_text("Connected").first.wait_for(timeout=30_000)

    def fresh() -> ClientApp | None:
        tabs = [c for c in wb.app.clients.values() if c is not tab and c.ready]
        return tabs[0] if tabs else None

    _until(lambda: fresh() is not None, "the reloaded tab")
    new = fresh()
    assert new is not None

    def state() -> tuple[str, str, list[object]]:
        # Under the tab's lock: the recall thread sets the annotator, then restores the draft, in one
        # locked call; read without the lock, a test can land between the two.
        with new.lock:
            return new.ctl.annotator, new.ctl.entry.id, list(new.ctl.steps)

    _until(lambda: state()[0] == "bob", "the browser to say it was bob")
    assert state() == ("bob", entry.id, [first])
    _until(lambda: "step 1" in _verdict(page) and page.get_by_text("Welcome back").count() > 0, "the restore")
    assert any(t == "Draft restored" for t, _ in new.notes)


def test_save_figure_downloads_the_publication_figure_as_pdf_and_300_dpi_png(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    """The Replay tab's figure buttons save the matplotlib figure of the two sides shown (vector PDF,
    300-dpi PNG), not a screenshot: its title names the environment, its legend the sources."""
    image = pytest.importorskip("PIL.Image")
    wb, page, tab = page_and_tab
    path = wb.app.catalog.filtered(task="pathplanning")[0]
    with tab.lock:
        tab.ctl.open(path.id)
        tab.refresh()
    page.get_by_role("tab", name="Replay", exact=True).click()
    page.get_by_role("button", name="Step", exact=True).click()
    _until(lambda: tab.mode == "Replay" and tab.replay_scene.grid.ghosts, "the replay with whole paths")
    assert tab.replay.sides is not None
    sources = [s.source for s in tab.replay.sides]
    with page.expect_download(timeout=60_000) as dl:
        page.get_by_role("button", name="Save figure (PDF)", exact=True).click()
    pdf = Path(dl.value.path()).read_bytes()
    assert dl.value.suggested_filename == f"replay-{path.id}.pdf"
    assert pdf.startswith(b"%PDF") and b"/Subtype /Image" not in pdf
    assert f"/Title ({path.id}: {sources[0]} vs {sources[1]})".encode() in pdf
    with page.expect_download(timeout=60_000) as dl:
        page.get_by_role("button", name="Save figure (PNG)", exact=True).click()
    png = Path(dl.value.path()).read_bytes()
    assert dl.value.suggested_filename == f"replay-{path.id}.png"
    img = image.open(io.BytesIO(png))
    assert img.info["dpi"] == pytest.approx((300, 300), abs=0.01) and img.width >= 1050
    assert img.info.get("Title") == f"{path.id}: {sources[0]} vs {sources[1]}"


def _camera(tab: ClientApp) -> np.ndarray:
    cam = tab.client.camera
    return np.concatenate([np.asarray(cam.position, dtype=float), np.asarray(cam.wxyz, dtype=float)])


def test_arrow_keys_move_the_robot_and_never_the_camera_and_alt_v_resets_the_view(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    path = wb.app.catalog.filtered(task="pathplanning")[0]
    with tab.lock:
        tab.ctl.open(path.id)
        tab.refresh()
    _until(lambda: path.id in _title(page) and "step 0" in _verdict(page), "the map")
    want = grid_camera(path.scene.width, path.scene.height)
    _until(
        lambda: np.allclose(np.asarray(tab.client.camera.look_at), want.look_at, atol=1e-3),
        "the browser to report the map's camera",
    )
    time.sleep(0.5)
    framed = _camera(tab)
    # Twelve arrow presses that each move the robot (away and back): the issue saw ~45° of camera
    # turn after 8 presses. Each press is held as a person's is, ~80 ms.
    here = tab.ctl.here
    x, y = here
    free = (x + 1, y) not in set(path.scene.obstacles) and x + 1 < path.scene.width
    there, back = ("ArrowRight", "ArrowLeft") if free else ("ArrowLeft", "ArrowRight")
    for k in range(1, 13):
        page.evaluate("document.activeElement && document.activeElement.blur()")
        page.keyboard.down(there if k % 2 else back)
        time.sleep(0.08)
        page.keyboard.up(there if k % 2 else back)
        _until(lambda k=k: re.search(rf"step {k}\b", _verdict(page)) is not None, f"step {k}")
    assert len(tab.ctl.steps) == 13 and tab.ctl.here == here
    time.sleep(0.5)  # a moved camera reports itself within a frame or two
    assert np.allclose(_camera(tab), framed, atol=1e-3), "the arrow keys moved the camera"
    assert "Alt+V resets the view" in page.locator("#keys-help").first.inner_text()

    # The mouse still turns the view; Alt+V frames the map again.
    page.mouse.move(500, 500)
    page.mouse.down()
    page.mouse.move(650, 420, steps=10)
    page.mouse.up()
    _until(lambda: not np.allclose(_camera(tab), framed, atol=1e-2), "the dragged view")
    _press(page, "Alt+v", lambda: np.allclose(_camera(tab), framed, atol=1e-2), "the framed view again")
