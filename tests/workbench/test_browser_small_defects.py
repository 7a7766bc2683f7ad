"""Issue 25, the smaller defects that show on the page (items 17 and 20), in Debian's headless
Chromium on the real page: a refused import stands alone (no "File uploaded successfully."),
and a multi-robot map names each robot's colour, rings each goal in it and highlights the chosen
robot's next cells."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import pixels, project, workbench_pages
from browser_support import until as _until

from workbench.app import ClientApp
from workbench.scene import grid_camera
from workbench.server import Workbench

pytestmark = [pytest.mark.gui, pytest.mark.browser]


@pytest.fixture
def page_and_tab(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp]]:
    with workbench_pages(tmp_path / "sessions", "sd", annotator="kim") as (wb, pages, tabs):
        yield wb, pages[0], tabs[0]


def _upload_notices(page: Any) -> Any:
    return page.locator("[role=alert]", has_text="Uploading ")


def test_a_refused_import_shows_the_refusal_and_no_upload_success(
    page_and_tab: tuple[Workbench, Any, ClientApp], tmp_path: Path
) -> None:
    wb, page, tab = page_and_tab
    page.get_by_role("tab", name="Session", exact=True).click()
    bad = tmp_path / "bad.jsonl"
    bad.write_bytes(b"{not json\n")
    page.locator("input[type=file]").first.set_input_files(str(bad))
    page.get_by_text("not valid JSON").first.wait_for(timeout=15_000)  # the workbench's refusal
    _until(lambda: bool(tab.notes) and tab.notes[-1][0] == "Not done", "the refusal")
    # viser's own notice about the same upload is in the page, and hidden: the refusal stands alone.
    _until(lambda: _upload_notices(page).count() > 0, "viser's upload notice")
    time.sleep(0.5)
    done = page.get_by_text("File uploaded successfully.")
    assert done.count() == 0 or not any(done.nth(i).is_visible() for i in range(done.count()))
    assert page.get_by_text("not valid JSON").first.is_visible()

    # A good file: the workbench's "Imported" says so, and nothing else claims it.
    good = tmp_path / "plans.jsonl"
    env_id = wb.app.catalog.ids()[0]
    good.write_text(f'{{"env_id": "{env_id}", "source": "browser/ok", "output": "x"}}\n')
    page.locator("input[type=file]").first.set_input_files(str(good))
    page.get_by_text("1 new of 1 plans").first.wait_for(timeout=15_000)
    assert wb.app.plans.get(env_id, "browser/ok") is not None


VIEWPORT = (1400, 900)  # workbench_pages' default window


def _share(page: Any, tab: ClientApp, point: tuple[float, float], test: Any, *, z: float = 0.05) -> float:
    """The share of pixels passing ``test`` within ±0.12 cell of a point of the map."""
    cam = tab.client.camera
    u, v = project(cam, (point[0], point[1], z), VIEWPORT)
    u1, _ = project(cam, (point[0] + 1.0, point[1], z), VIEWPORT)
    half = max(2, int(abs(u1 - u) * 0.12))
    patch = pixels(page)[int(v) - half : int(v) + half, int(u) - half : int(u) + half]
    return float(test(patch).mean()) if patch.size else 0.0


def _hint(img: np.ndarray) -> np.ndarray:  # a highlighted next cell (pale green)
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (g > 180) & (g - r > 15) & (g - b > 12)  # the cells' greys differ by under 5


def _red(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 160) & (g < 100) & (b < 100)


def _blue(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (b > 160) & (r < 110) & (g < 150)


def _around(tab: ClientApp, cell: tuple[int, int]) -> set[tuple[int, int]]:
    grid = tab.env_scene.grid
    x, y = cell
    near = {(x, y + 1), (x, y - 1), (x - 1, y), (x + 1, y)}
    return {c for c in near if 0 <= c[0] < grid.width and 0 <= c[1] < grid.height and c not in grid.obstacles}


def test_a_multi_robot_map_names_its_colours_rings_its_goals_and_highlights_the_chosen_robots_moves(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    _, page, tab = page_and_tab
    tab.act(lambda: tab.ctl.new_random("multirobot", "small", 3))(None)  # what New random does
    entry = tab.ctl.entry
    r1, r2 = entry.scene.agents[:2]
    want = np.asarray(grid_camera(entry.scene.width, entry.scene.height).look_at)
    _until(lambda: np.allclose(np.asarray(tab.client.camera.look_at), want, atol=1e-3), "the map's camera")
    time.sleep(1.5)  # software WebGL: let a frame or two draw
    guide = page.locator("#guide").first
    _until(lambda: "Move every robot" in guide.inner_text(), "the multi-robot guide")
    text = guide.inner_text()
    assert "R1 is red" in text and "R2 is blue" in text
    assert f"in [{r1.window[0]}, {r1.window[1]}]" in text and f"in [{r2.window[0]}, {r2.window[1]}]" in text

    # Each goal is ringed in its robot's colour (both goals were the same orange).
    for agent, colour in ((r1, _red), (r2, _blue)):
        gx, gy = agent.goal
        ring = max(
            _share(page, tab, (gx + dx, gy + dy), colour, z=0.07)
            for dx, dy in ((0.4, 0), (0, 0.4), (-0.4, 0))
        )
        assert ring > 0.3, f"{agent.name}'s goal ring is not drawn in its colour ({ring:.0%})"

    # The chosen robot's next cells are highlighted: R1's first, then R2's after pressing 2.
    only_r1 = _around(tab, r1.start) - _around(tab, r2.start) - {r2.start}
    only_r2 = _around(tab, r2.start) - _around(tab, r1.start) - {r1.start}
    assert only_r1 and only_r2
    for cell in only_r1:
        assert _share(page, tab, cell, _hint) > 0.5, f"R1's next cell {cell} is not highlighted"
    page.keyboard.press("2")
    _until(lambda: tab.ctl.agent == 1, "robot 2 chosen")
    time.sleep(1.5)
    for cell in only_r2:
        assert _share(page, tab, cell, _hint) > 0.5, f"R2's next cell {cell} is not highlighted"
    for cell in only_r1:
        assert _share(page, tab, cell, _hint) < 0.2, f"R1's cell {cell} is still highlighted"
