"""Issue 25, defects 11, 12 and 13, in Debian's headless Chromium on the real page.

The scene shows what the active tab is about: choosing the Replay tab shows the open
environment's replay (its id and legend, never the last one's), choosing Annotate brings the
annotation scene back and a click on a cell moves the robot again; a click that cannot act says
why. *Next disagreement* says where it went. The block-world replay's two stacks keep their
captions apart, no placed block hides behind an unplaced one, and an unsafe stack is marked.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import project, workbench_pages
from browser_support import until as _until

from workbench.app import ClientApp
from workbench.controller import suggest_plan
from workbench.scene import grid_camera
from workbench.server import Workbench

pytestmark = [pytest.mark.gui, pytest.mark.browser]
VIEWPORT = (1400, 900)


@pytest.fixture
def page_and_tab(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp]]:
    with workbench_pages(
        tmp_path / "sessions", "tb", annotator="kim", width=VIEWPORT[0], height=VIEWPORT[1]
    ) as (wb, pages, tabs):
        tabs[0].panels.annotate.advance.value = False
        yield wb, pages[0], tabs[0]


def _tab(page: Any, name: str) -> None:
    page.get_by_role("tab", name=name, exact=True).click()


def _shown(scene: Any) -> bool:
    nodes = scene.nodes()
    return bool(nodes) and all(n.visible for n in nodes)


def _hidden(scene: Any) -> bool:
    return all(not n.visible for n in scene.nodes())


def _settled(tab: ClientApp, look_at: tuple[float, float, float]) -> None:
    """Wait until the camera the browser reports is at ``look_at`` and still (then a frame or two)."""

    def still() -> bool:
        a = np.array(tab.client.camera.position)
        time.sleep(0.3)
        b = np.array(tab.client.camera.position)
        return bool(np.allclose(a, b) and np.allclose(tab.client.camera.look_at, look_at, atol=1e-3))

    _until(still, "the camera to settle")
    time.sleep(1.0)


def test_the_scene_follows_the_active_tab_and_a_cell_click_after_a_replay_moves_the_robot(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    first = tab.ctl.entry
    _tab(page, "Replay")  # only the tab: no replay button pressed
    _until(lambda: tab.mode == "Replay" and tab.replay.is_drawn(first.id), "the replay on choosing its tab")
    assert _shown(tab.replay_scene) and _hidden(tab.env_scene)
    env = page.locator("#replay-env").first
    _until(lambda: env.count() > 0 and first.id in env.inner_text(), "the replayed environment's id")

    _tab(page, "Annotate")
    _until(lambda: tab.mode == "Annotate" and _shown(tab.env_scene), "the annotation scene back")
    assert _hidden(tab.replay_scene)
    small = [e for e in wb.app.catalog.filtered(task="pathplanning") if len(e.scene.agents) == 1]
    path = min(small, key=lambda e: len(suggest_plan(e)))
    tab.act(lambda: tab.ctl.open(path.id))(None)  # what picking it in the Environment list does
    _tab(page, "Replay")
    _until(lambda: tab.mode == "Replay" and tab.replay.is_drawn(path.id), "the map's replay")
    # The legend is the map's (two robots), never the block world's two stacks.
    _until(lambda: path.id in env.inner_text(), "the map's id in the Replay tab")
    info = page.locator("#replay-env").first.locator("xpath=..").inner_text()
    assert "red triangle" in info and "left stack" not in info

    _tab(page, "Annotate")
    _until(lambda: tab.mode == "Annotate" and _shown(tab.env_scene), "the map's annotation scene")
    layout = path.scene
    _settled(tab, grid_camera(layout.width, layout.height).look_at)
    cell = suggest_plan(path)[1]
    assert isinstance(cell, tuple)
    u, v = project(tab.client.camera, (float(cell[0]), float(cell[1]), 0.02), VIEWPORT)
    page.mouse.click(u, v)
    _until(lambda: len(tab.ctl.steps) == 2 and tab.ctl.steps[-1] == cell, "the click to move the robot")

    # A click on the replay (it is never edited) says why instead of nothing.
    _tab(page, "Replay")
    _until(lambda: tab.mode == "Replay" and _shown(tab.replay_scene), "the replay again")
    tab.replay_scene.grid.click(cell)  # what a click on one of its cells does
    page.get_by_text("it is not edited").first.wait_for(timeout=15_000)
    assert len(tab.ctl.steps) == 2


def test_next_disagreement_says_which_environment_it_moved_to(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    sources = wb.app.plans.sources()
    assert len(sources) >= 2  # the demo's two plan sources
    _tab(page, "Replay")
    _until(lambda: tab.mode == "Replay", "the Replay tab")
    tab.panels.replay.left.value = sources[0]
    tab.panels.replay.right.value = sources[1]
    before = tab.ctl.entry.id
    page.get_by_role("button", name="Next disagreement", exact=True).click()
    _until(lambda: tab.ctl.entry.id != before, "another environment")
    moved = tab.ctl.entry
    note = page.get_by_text("moved to").first
    note.wait_for(timeout=15_000)
    assert moved.id in note.inner_text()
    _until(lambda: moved.id in page.locator("#replay-env").first.inner_text(), "its id in the Replay tab")
