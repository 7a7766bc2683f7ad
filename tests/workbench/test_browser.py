"""End to end in Debian's headless Chromium: the page connects, draws, and a person can annotate.

Runs under ``CI=true`` without skipping (a missing browser fails); locally it skips when
/usr/bin/chromium or Playwright is absent. Screenshots are kept in the test's tmp folder.
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import chromium_or_skip, close, launch, pixels, project
from browser_support import until as _until

from workbench.app import ClientApp
from workbench.controller import suggest_plan
from workbench.scene import block_camera, grid_camera
from workbench.server import Workbench, WorkbenchConfig, start

pytestmark = [pytest.mark.gui, pytest.mark.browser]
VIEWPORT = (1400, 900)


@pytest.fixture(scope="module")
def env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Workbench, Any, ClientApp, Path]]:
    chromium_or_skip()
    from playwright.sync_api import sync_playwright

    tmp = tmp_path_factory.mktemp("browser")
    wb = start(WorkbenchConfig(port=0, sessions_dir=tmp / "sessions", session="e2e", annotator="alice"))
    with sync_playwright() as p:
        ctx, profile = launch(p, width=VIEWPORT[0], height=VIEWPORT[1])
        try:
            page = ctx.new_page()
            page.goto(wb.url)
            page.get_by_text("Connected").first.wait_for(timeout=30_000)
            tab = wb.app.wait_for_clients(1, timeout=30)[0]
            yield wb, page, tab, tmp
        finally:
            close(ctx, profile)
            wb.stop()


def _canvas(page: Any) -> np.ndarray:
    return pixels(page, {"x": 0, "y": 150, "width": 950, "height": 700})


def _tableish(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(((r - b > 40) & (r > g) & (g > b) & (r > 120)).sum())


def _blueish(img: np.ndarray) -> int:
    r, _, b = (img[..., i].astype(int) for i in range(3))
    return int(((b - r > 80) & (b > 150)).sum())


def _greenish(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(((g - r > 80) & (g - b > 50)).sum())


def _darkish(img: np.ndarray) -> int:
    return int((img.max(axis=2) < 110).sum())


def _reddish(img: np.ndarray) -> int:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return int(((r - g > 100) & (r - b > 100)).sum())


def _settled(page: Any, tab: ClientApp, look_at: tuple[float, float, float]) -> None:
    """Wait until the camera the browser reports has arrived at ``look_at`` and stopped moving."""

    def still() -> bool:
        a = np.array(tab.client.camera.position)
        time.sleep(0.3)
        b = np.array(tab.client.camera.position)
        return bool(np.allclose(a, b) and np.allclose(tab.client.camera.look_at, look_at, atol=1e-3))

    _until(still, what="the camera to settle")
    # The browser eases the camera to its new pose: wait until two frames agree before clicking.
    last = _canvas(page)

    def same() -> bool:
        nonlocal last
        time.sleep(0.4)
        now = _canvas(page)
        moved = int((np.abs(now.astype(int) - last.astype(int)).sum(axis=2) > 30).sum())
        last = now
        return moved < 20

    _until(same, what="the view to stop moving")


def _verdict(page: Any) -> str:
    return str(page.locator("#verdict").first.inner_text())


def _wait_drawn(page: Any, test: Callable[[np.ndarray], bool], what: str) -> np.ndarray:
    img = _canvas(page)
    end = time.monotonic() + 20
    while not test(img) and time.monotonic() < end:
        time.sleep(0.2)
        img = _canvas(page)
    assert test(img), f"the scene never showed {what}"
    return img


def test_page_connects_and_draws_blocks(env: tuple[Workbench, Any, ClientApp, Path]) -> None:
    _, page, tab, tmp = env
    assert tab.ctl.entry.task == "blockworld"
    img = _wait_drawn(page, lambda im: _tableish(im) > 2000, "the table")
    page.screenshot(path=str(tmp / "blocks.png"))
    assert _tableish(img) > 2000
    assert page.get_by_role("button", name="Submit golden", exact=True).is_visible()
    assert page.get_by_text("Share").count() == 0


def test_clicking_blocks_builds_a_safe_stack_and_submit_writes_it(
    env: tuple[Workbench, Any, ClientApp, Path],
) -> None:
    wb, page, tab, tmp = env
    with tab.lock:
        tab.ctl.open(wb.app.catalog.ids()[0])
        tab.refresh()
    _settled(page, tab, block_camera(len(tab.ctl.entry.blocks)).look_at)
    order = suggest_plan(tab.ctl.entry)
    texts = [_verdict(page)]
    for k, label in enumerate(order, start=1):
        u, v = project(tab.client.camera, tuple(tab.env_scene.stack.boxes[str(label)].position), VIEWPORT)
        page.mouse.click(u, v)
        _until(lambda k=k: len(tab.ctl.steps) == k, what=f"block {label} to be placed")
        _until(lambda: _verdict(page) != texts[-1], what="the verdict text to change")
        texts.append(_verdict(page))
    assert "incomplete" in texts[1] and "safe" in texts[-1] and len(set(texts)) == len(texts)
    _wait_drawn(page, lambda im: _blueish(im) + _greenish(im) > 500, "the placed blocks")
    page.screenshot(path=str(tmp / "stack.png"))
    page.get_by_role("button", name="Submit golden", exact=True).click()
    _until(lambda: len(wb.app.session.export_log()) > 0, what="the record on disk")
    record = json.loads(wb.app.session.export_log().decode().splitlines()[-1])
    assert record["trajectory"] == list(order) and record["kind"] == "golden"
    page.get_by_text("Saved as golden").first.wait_for(timeout=10_000)


def test_clicking_cells_and_wait_build_a_safe_path(env: tuple[Workbench, Any, ClientApp, Path]) -> None:
    wb, page, tab, tmp = env
    small = wb.app.catalog.filtered(task="pathplanning", level="small")
    entry = min(small, key=lambda e: len(suggest_plan(e)))
    with tab.lock:
        tab.ctl.open(entry.id)
        tab.refresh()
    _settled(page, tab, grid_camera(entry.env.width, entry.env.height).look_at)
    img = _wait_drawn(page, lambda im: _reddish(im) > 30, "the robot")
    assert _darkish(img) > 0 or not entry.env.obstacles
    page.screenshot(path=str(tmp / "grid.png"))
    plan = suggest_plan(entry)
    before = _verdict(page)
    for k, cell in enumerate(plan[1:], start=2):
        assert isinstance(cell, tuple)
        if cell == plan[k - 2]:
            page.get_by_role("button", name="Wait", exact=True).click()
        else:
            u, v = project(tab.client.camera, (float(cell[0]), float(cell[1]), 0.02), VIEWPORT)
            page.mouse.click(u, v)
        _until(lambda k=k: len(tab.ctl.steps) == k, what=f"step {k - 1} (last notes: {tab.notes[-2:]})")
        _until(lambda old=before: _verdict(page) != old, what="the verdict text to change")
        before = _verdict(page)
    assert "safe" in before and tab.ctl.view.complete
    page.screenshot(path=str(tmp / "path.png"))
    n = len(wb.app.session.export_log().decode().splitlines())
    page.get_by_role("button", name="Submit golden", exact=True).click()
    _until(lambda: len(wb.app.session.export_log().decode().splitlines()) == n + 1, what="the path record")


def test_export_downloads_and_loads(env: tuple[Workbench, Any, ClientApp, Path]) -> None:
    wb, page, tab, tmp = env
    if not wb.app.session.records:
        pytest.fail("the annotation tests above must run first (they write the records exported here)")
    page.get_by_role("tab", name="Session", exact=True).click()
    # Narrow the prompt augmentations by name in the export panel. A multiline text's textarea has
    # no id (viser gives only single-line inputs their uuid): find it after its label.
    label = page.get_by_text("Prompt augmentations", exact=True)
    label.locator("xpath=following::textarea[1]").fill("collection=sack\nagent=drone")
    status = page.locator("#augment-status").first
    _until(lambda: "collection='sack'" in status.inner_text(), what="the augmentation status to update")
    assert (
        "agent='drone'" in status.inner_text()
        and tab.panels.session.export_augment.value == "collection=sack\nagent=drone"
    )
    with page.expect_download(timeout=30_000) as info:
        page.get_by_role("button", name="Download export", exact=True).click()
    target = tmp / "export.zip"
    info.value.save_as(target)
    out = tmp / "export"
    zipfile.ZipFile(io.BytesIO(target.read_bytes())).extractall(out)
    sft = out / "e2e" / "blockworld" / "sft.jsonl"
    assert sft.exists()
    datasets = pytest.importorskip("datasets", reason="the train extra (datasets) is not installed")
    rows = datasets.load_dataset("json", data_files=str(sft), split="train")
    assert len(rows) >= 1 and "completion" in rows.column_names
    assert all("<sack>" in p and "<bag>" not in p for p in rows["prompt"])
    paths = out / "e2e" / "pathplanning" / "sft.jsonl"
    assert all("drone" in json.loads(line)["prompt"] for line in paths.read_text().splitlines())
    page.get_by_role("tab", name="Annotate", exact=True).click()


def test_upload_through_the_file_input(env: tuple[Workbench, Any, ClientApp, Path]) -> None:
    wb, page, _, tmp = env
    page.get_by_role("tab", name="Session", exact=True).click()
    bad = tmp / "bad.jsonl"
    bad.write_bytes(b'{"prompt": "p", "completion": "c"}\n')
    page.locator("input[type=file]").first.set_input_files(str(bad))
    page.get_by_text("training files such as sft.jsonl cannot be imported").first.wait_for(timeout=15_000)
    good = tmp / "plans.jsonl"
    row = {
        "env_id": wb.app.catalog.ids()[0],
        "source": "browser/upload",
        "output": "<sequence>[i, f, G]</sequence>",
    }
    good.write_text(json.dumps(row) + "\n")
    page.locator("input[type=file]").first.set_input_files(str(good))
    _until(lambda: wb.app.plans.get(row["env_id"], "browser/upload") is not None, what="the imported plan")
    page.get_by_role("tab", name="Annotate", exact=True).click()


def test_play_and_pause_move_the_robots(env: tuple[Workbench, Any, ClientApp, Path]) -> None:
    wb, page, tab, tmp = env
    path = max(wb.app.catalog.filtered(task="pathplanning"), key=lambda e: e.env.t_min)
    with tab.lock:  # a long map, whatever an earlier test's save moved on to
        tab.ctl.open(path.id)
        tab.refresh()
    page.get_by_role("tab", name="Replay", exact=True).click()
    page.get_by_role("button", name="Play", exact=True).click()
    _until(lambda: tab.replay.sides is not None and tab.mode == "Replay", what="the replay")
    first = tuple(tab.replay_scene.grid.robots["left"].position) if tab.replay_scene.grid.robots else None
    shot0 = _canvas(page)
    _until(lambda: tab.panels.replay.time.value >= 3, timeout=20, what="the replay to advance")
    page.get_by_role("button", name="Pause", exact=True).click()
    _until(lambda: not tab.replay.playing, what="pause")
    paused = tab.panels.replay.time.value
    time.sleep(0.8)
    assert tab.panels.replay.time.value == paused
    if first is not None:
        assert tuple(tab.replay_scene.grid.robots["left"].position) != first
    time.sleep(1.0)
    shot1 = _canvas(page)
    page.screenshot(path=str(tmp / "replay.png"))
    assert int((np.abs(shot1.astype(int) - shot0.astype(int)).sum(axis=2) > 60).sum()) > 50
