"""Issue 25, defects 10, 12 and 14, in Debian's headless Chromium on the real page.

What the control panel shows where: the verdict and every rule above the fold at 1366×768 (no
disabled button above them), the replay's environment id and where *Next disagreement* went,
and a long parse error whose caret is on screen in the panel.
"""

from __future__ import annotations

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
LAPTOP = (1366, 768)


@pytest.fixture
def laptop(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp]]:
    with workbench_pages(tmp_path / "sessions", "pn", annotator="kim", width=LAPTOP[0], height=LAPTOP[1]) as (
        wb,
        pages,
        tabs,
    ):
        yield wb, pages[0], tabs[0]


def _open(tab: ClientApp, env_id: str) -> None:
    with tab.lock:
        tab.ctl.open(env_id)
        tab.refresh()


def _on_screen(page: Any, selector: str) -> bool:
    """Whether the element's centre is inside the window and not covered (no scrolling needed)."""
    return bool(
        page.evaluate(
            """(sel) => { const el = document.querySelector(sel); if (!el) return false;
            const r = el.getBoundingClientRect(); const x = r.left + r.width / 2, y = r.top + r.height / 2;
            if (r.height === 0 || y < 0 || y > window.innerHeight) return false;
            if (x < 0 || x > window.innerWidth) return false;
            const hit = document.elementFromPoint(x, y); return !!hit && el.contains(hit); }""",
            selector,
        )
    )


def test_every_rule_of_a_nine_block_world_and_the_verdict_are_above_the_fold(
    laptop: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = laptop
    entry = next(
        e
        for e in wb.app.catalog.filtered(task="blockworld")
        if len(e.scene.items) == 9 and len(e.machine.constraints) == 7
    )
    _open(tab, entry.id)
    _until(lambda: entry.id in page.locator("#env-title").first.inner_text(), "the 9-block world")
    rows = page.locator("#rules tr")
    _until(lambda: rows.count() == 7, "its 7 rules")
    for i in range(7):
        assert _on_screen(page, f"#rules tr:nth-child({i + 1})"), f"rule {i + 1} of 7 is below the fold"
    assert _on_screen(page, "#verdict")
    bottom = page.locator("#rules").first.bounding_box()
    assert bottom is not None
    above = [
        b.inner_text()
        for b in page.get_by_role("button").all()
        if b.is_visible() and b.is_disabled() and (b.bounding_box() or {"y": 1e9})["y"] < bottom["y"]
    ]
    assert above == [], f"disabled buttons above the rules: {above}"


def test_the_caret_under_a_long_formulas_parse_error_is_on_screen_in_the_panel(
    laptop: tuple[Workbench, Any, ClientApp],
) -> None:
    _, page, tab = laptop
    page.get_by_role("tab", name="New", exact=True).click()
    layout, formula = new_tab_task(page, tab, "pathplanning")  # the Task dropdown
    layout.fill("S.#.\n..#.\n...G")
    rules = " ∧ ".join(f"G[0,20](x ≥ {k} ∨ y ≥ {k})" for k in range(6))
    bad = f"F[0,20](x = 3 ∧ y = 0) ∧ {rules}) ∧ G[0,9](x ≥ 0)"  # the stray ')' ~190 characters in
    formula.fill(bad)
    mark = page.locator("#parse-caret-mark").first
    _until(lambda: mark.count() > 0 and mark.is_visible(), "the parse error's caret")
    assert _on_screen(page, "#parse-caret-mark"), "the caret is outside the window or covered"
    pre, box = page.locator("#parse-caret").first.bounding_box(), mark.bounding_box()
    assert pre is not None and box is not None
    assert pre["x"] <= box["x"] and box["x"] + box["width"] <= pre["x"] + pre["width"], (pre, box)
    assert pre["width"] <= 400, f"the <pre> is {pre['width']} px wide in a 384 px panel"
    # The character shown above the caret is the stray ')' (aligned, in the window shown).
    source, marker = page.locator("#parse-caret").first.inner_text().splitlines()[:2]
    assert source[marker.index("^")] == ")" and source[marker.index("^") - 1] == ")", (source, marker)
