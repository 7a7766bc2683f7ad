"""Issue 9's reported defects, each replayed in Debian's headless Chromium on the real page.

Two pages share one server (two annotators). Each test drives the page as a person does
(buttons, keys, text fields) and checks what the page shows and what the log holds; navigation
that needs a dropdown is done through the tab's own controller under its lock.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import new_tab_task, workbench_pages
from browser_support import until as _until

from workbench.app import ClientApp
from workbench.server import Workbench

pytestmark = [pytest.mark.gui, pytest.mark.browser]


@pytest.fixture
def two(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp, Any, ClientApp]]:
    with workbench_pages(tmp_path / "sessions", "d", 2, annotator="ann") as (wb, pages, tabs):
        yield wb, pages[0], tabs[0], pages[1], tabs[1]


def _verdict(page: Any) -> str:
    return str(page.locator("#verdict").first.inner_text())


def _lines(wb: Workbench) -> list[dict[str, Any]]:
    return [json.loads(x) for x in wb.app.session.export_log().decode().splitlines() if x.strip()]


def test_double_submit_writes_one_record_and_the_other_tab_sees_it(
    two: tuple[Workbench, Any, ClientApp, Any, ClientApp],
) -> None:
    wb, page, tab, other_page, other = two
    tab.panels.annotate.advance.value = False  # stay on the environment to press again
    page.get_by_role("button", name="Suggest", exact=True).click()
    _until(lambda: "Class: safe" in _verdict(page), "the suggested golden")
    page.get_by_role("button", name="Submit golden", exact=True).click()
    page.get_by_text("Saved as golden").first.wait_for(timeout=15_000)
    _until(
        lambda: page.get_by_role("button", name="Submit golden", exact=True).is_disabled(),
        "a disabled Submit",
    )
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press("Enter")  # a second submit by key: said, not written
    page.get_by_text("Already saved").first.wait_for(timeout=15_000)
    assert len(_lines(wb)) == 1
    # Defect 9: the other tab's progress moves without it acting.
    _until(
        lambda: "blockworld: 1 / 14" in other_page.locator("text=Annotated:").first.inner_text(), "progress"
    )
    assert other.ctl.steps == []


def test_replay_then_a_map_then_step_replays_that_map(
    two: tuple[Workbench, Any, ClientApp, Any, ClientApp],
) -> None:
    wb, page, tab, _, _ = two
    page.get_by_role("tab", name="Replay", exact=True).click()
    page.get_by_role("button", name="Step", exact=True).click()
    _until(lambda: tab.mode == "Replay" and tab.replay.sides is not None, "the block-world replay")
    page.get_by_role("tab", name="Annotate", exact=True).click()
    path = wb.app.catalog.filtered(task="pathplanning")[0]
    tab.act(lambda: tab.ctl.open(path.id))(None)  # what picking it in the Environment list does
    _until(
        lambda: tab.mode == "Annotate" and path.id in page.locator("#env-title").first.inner_text(), "the map"
    )
    page.get_by_role("tab", name="Replay", exact=True).click()
    page.get_by_role("button", name="Step", exact=True).click()
    _until(lambda: tab.replay.drawn is not None and tab.replay.drawn[0] == path.id, "the map's replay")
    assert not [n for n in tab.notes if n[0] == "Internal error"]
    assert page.get_by_text("Internal error").count() == 0
    assert all(not h.visible for h in tab.env_scene.grid.handles)  # the annotator's own robot is hidden
    assert "red triangle" in page.get_by_text("red triangle").first.inner_text()


def test_a_typed_map_checks_its_drawn_obstacle_and_the_caret_sits_under_the_error(
    two: tuple[Workbench, Any, ClientApp, Any, ClientApp],
) -> None:
    _, page, tab, _, _ = two
    page.get_by_role("tab", name="New", exact=True).click()
    layout, formula = new_tab_task(page, tab, "pathplanning")  # the Task dropdown
    layout.fill("S.#.\n..#.\n...G")
    bad = "F[0,20](x = 3 ∧ y = 0) ∧ G[0,20](x ≥ 0) ∧ G[0,20](y ≥ 0) ∧ G[0,20](x ≤ 3 ∧ y ≤ 2)) ∧ G[0,9](x ≥ 0)"
    formula.fill(bad)
    caret = page.locator("#parse-caret").first
    _until(lambda: caret.count() > 0 and "^" in caret.inner_text(), "the parse error")
    source, marker = caret.inner_text().splitlines()[:2]
    # The long line is shown cut around the caret (issue 25 item 14): the caret sits under the
    # stray ')' itself, the second of "2))".
    column = marker.index("^")
    assert source[column - 2 : column + 1] == "2))", (source, marker)
    formula.fill("F[0,20](x = 3 ∧ y = 0)")
    _until(lambda: "the map's own rules are checked too" in page.locator("body").inner_text(), "the parse")
    page.get_by_role("button", name="Open typed", exact=True).click()
    _until(lambda: tab.ctl.entry.custom and tab.ctl.entry.task == "pathplanning", "the typed map")
    for cell in [(1, 2), (2, 2), (3, 2), (3, 1), (3, 0)]:  # (2, 2) is a '#'
        tab.env_scene.grid.click(cell)
    page.get_by_role("tab", name="Annotate", exact=True).click()
    _until(lambda: "Class: unsafe" in _verdict(page), "the unsafe verdict")
    assert page.get_by_role("button", name="Submit golden", exact=True).is_disabled()
    assert "avoid the obstacle [2, 2]" in page.locator("#rules").first.inner_text()
