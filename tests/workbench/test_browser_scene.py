"""Issue 25, defects 2 and 3, in Debian's headless Chromium: a scene never inherits the last one.

One page opens a single-robot map, then a multi-robot map in the same tab, and replays both.
Every marker is looked for where it belongs: the screenshot's pixels around the cell the
browser's own camera projects it to (a node that kept a previous scene's transform is drawn
cells away; a reload used to hide the defect, so there is none here).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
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
VIEWPORT = (1400, 900)


@pytest.fixture
def page_and_tab(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp]]:
    with workbench_pages(
        tmp_path / "sessions", "sc", annotator="kim", width=VIEWPORT[0], height=VIEWPORT[1]
    ) as (wb, pages, tabs):
        page, tab = pages[0], tabs[0]
        yield wb, page, tab


def _orange(img: np.ndarray) -> np.ndarray:  # a goal marker outside its window
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 200) & (g > 95) & (g < 190) & (b < 110) & (r - g > 50)


def _red(img: np.ndarray) -> np.ndarray:  # robot 1's colour (not its faded whole path)
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 160) & (g < 100) & (b < 100)


def _blue(img: np.ndarray) -> np.ndarray:  # robot 2's colour
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (b > 160) & (r < 110) & (g < 150)


def _aimed(tab: ClientApp, width: int, height: int) -> None:
    """Wait until the browser reports the camera that frames a W×H map (and has drawn a frame)."""
    want = np.asarray(grid_camera(width, height).look_at)
    _until(lambda: np.allclose(np.asarray(tab.client.camera.look_at), want, atol=1e-3), "the map's camera")
    time.sleep(1.0)  # software WebGL: let a frame or two draw


def _share(
    page: Any,
    tab: ClientApp,
    cell: tuple[float, float],
    z: float,
    test: Callable[[np.ndarray], np.ndarray],
    size: float = 0.3,
) -> float:
    """The share of pixels that pass ``test`` within ±``size`` cell of ``cell`` (the centre of a marker)."""
    cam = tab.client.camera
    u, v = project(cam, (cell[0], cell[1], z), VIEWPORT)
    u1, _ = project(cam, (cell[0] + 1.0, cell[1], z), VIEWPORT)
    half = max(3, int(abs(u1 - u) * size))
    img = pixels(page)
    patch = img[int(v) - half : int(v) + half, int(u) - half : int(u) + half]
    return float(test(patch).mean()) if patch.size else 0.0


def _stray(
    page: Any,
    tab: ClientApp,
    size: tuple[int, int],
    allowed: list[tuple[float, float]],
    test: Callable[[np.ndarray], np.ndarray],
) -> int:
    """Pixels over the map (and a margin of 1.5 cells) that pass ``test`` but lie farther than
    0.75 cell from every ``allowed`` cell: something of that colour drawn where nothing is."""
    cam = tab.client.camera
    w, h = size
    corners = [project(cam, (x, y, 0.0), VIEWPORT) for x in (-1.5, w + 0.5) for y in (-1.5, h + 0.5)]
    u0, u1 = (int(f([c[0] for c in corners])) for f in (min, max))
    v0, v1 = (int(f([c[1] for c in corners])) for f in (min, max))
    cell = abs(project(cam, (1.0, 0.0, 0.0), VIEWPORT)[0] - project(cam, (0.0, 0.0, 0.0), VIEWPORT)[0])
    img = pixels(page)
    vs, us = np.nonzero(test(img[max(v0, 0) : v1, max(u0, 0) : u1]))
    us, vs = us + max(u0, 0), vs + max(v0, 0)
    near = np.zeros(len(us), dtype=bool)
    for x, y in allowed:
        cu, cv = project(cam, (x, y, 0.1), VIEWPORT)
        near |= np.hypot(us - cu, vs - cv) <= 0.75 * cell
    return int((~near).sum())


def _eventually(read: Callable[[], float], at_least: float, what: str) -> float:
    got = read()
    end = time.monotonic() + 15
    while got < at_least and time.monotonic() < end:
        time.sleep(0.3)
        got = read()
    assert got >= at_least, f"{what}: only {got:.0%} of the pixels there"
    return got


def test_multi_robot_markers_and_replay_sit_on_their_cells_after_a_single_robot_map(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    single = wb.app.catalog.filtered(task="pathplanning")[0]
    with tab.lock:
        tab.ctl.open(single.id)
        tab.refresh()
    layout = single.scene
    _aimed(tab, layout.width, layout.height)
    # A replay of the single-robot map, stepped so its robots have moved and turned.
    page.get_by_role("tab", name="Replay", exact=True).click()
    for _ in range(3):
        page.get_by_role("button", name="Step", exact=True).click()
    _until(lambda: tab.mode == "Replay" and tab.replay.t >= 3, "the single-robot replay at step 3")
    page.get_by_role("tab", name="Annotate", exact=True).click()

    with tab.lock:  # what New → multirobot → New random does
        multi = tab.ctl.new_random("multirobot", "small", 3)
        tab.mode = "Annotate"
        tab.refresh()
    agents = multi.scene.agents
    assert len(agents) >= 2 and any(tuple(a.goal) != tuple(agents[0].goal) for a in agents)
    _aimed(tab, multi.scene.width, multi.scene.height)
    for a in agents:
        _eventually(
            # Inside the disc, below its label and inside the ring of the robot's colour.
            lambda a=a: _share(page, tab, (a.goal[0], a.goal[1] - 0.22), 0.1, _orange, size=0.1),
            0.3,
            f"{a.name}'s goal marker at {tuple(a.goal)}",
        )

    # The multi-robot replay: every robot on its own cell, the slider as long as the plan.
    plan = multi.suggest()
    page.get_by_role("tab", name="Replay", exact=True).click()
    page.get_by_role("button", name="Step", exact=True).click()
    _until(lambda: tab.replay.drawn is not None and tab.replay.drawn[0] == multi.id, "the multi-robot replay")
    longest = max(len(p) for p in plan) - 1
    assert longest > 1 and tab.replay.length == longest and tab.panels.replay.time.max == longest
    t = 2
    page.get_by_role("button", name="Step", exact=True).click()
    _until(lambda: tab.replay.t == t, "the replay at step 2")
    with tab.lock:  # only the robots count: the lines of the paths so far run through their cells
        for line in tab.replay_scene.grid.paths.values():
            line.visible = False
    _aimed(tab, multi.scene.width, multi.scene.height)
    size = (multi.scene.width, multi.scene.height)
    for i, test in ((0, _red), (1, _blue)):
        cell = plan[i][min(t, len(plan[i]) - 1)]
        _eventually(
            lambda cell=cell, test=test: _share(page, tab, (float(cell[0]), float(cell[1])), 0.2, test),
            0.2,
            f"robot {i + 1} at {tuple(cell)} at step {t}",
        )
        # Nothing of robot i's colour anywhere else but its start disc and its goal's ring (both
        # its triangle and its disc are on its cell: the discs used to float above the map's corner).
        allowed = [(float(cell[0]), float(cell[1])), (float(agents[i].start[0]), float(agents[i].start[1]))]
        allowed.append((float(agents[i].goal[0]), float(agents[i].goal[1])))
        stray = _stray(page, tab, size, allowed, test)
        assert stray <= 40, f"{stray} pixels of robot {i + 1}'s colour away from its cell and its start"
