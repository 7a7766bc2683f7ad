"""Issue 25, defects 8 and 9, in Debian's headless Chromium on the real page.

Every Annotate action has a key (Save negative, Reset, Suggest, Flag, Retract with a
confirmation); Backspace undoes on a reopened saved environment; a key that cannot act says
why; a filter dropdown gives the focus back after a choice, so the next arrow key moves the robot
instead of re-opening the list. Each press is checked by what the page shows and the log.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import until as _until
from browser_support import workbench_pages

from workbench.app import ClientApp
from workbench.server import Workbench

pytestmark = [pytest.mark.gui, pytest.mark.browser]


@pytest.fixture
def page_and_tab(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp]]:
    with workbench_pages(tmp_path / "sessions", "kf", annotator="kim") as (wb, pages, tabs):
        page, tab = pages[0], tabs[0]
        tab.panels.annotate.advance.value = False
        yield wb, page, tab


def _verdict(page: Any) -> str:
    return str(page.locator("#verdict").first.inner_text())


def _lines(wb: Workbench) -> list[dict[str, Any]]:
    return [json.loads(x) for x in wb.app.session.export_log().decode().splitlines() if x.strip()]


def _press(page: Any, keys: str, shows: Callable[[], bool], what: str) -> None:
    """Press a shortcut with the focus on the page itself (not in a text field)."""
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press(keys)
    _until(shows, f"{keys} to show {what}")


def _shows(page: Any, text: str) -> Callable[[], bool]:
    return lambda: page.get_by_text(text).count() > 0


def _open(tab: ClientApp, page: Any, env_id: str) -> None:
    with tab.lock:
        tab.ctl.open(env_id)
        tab.refresh()
    _until(lambda: env_id in str(page.locator("#env-title").first.inner_text()), env_id)


def test_every_annotate_action_has_a_key_and_a_key_that_cannot_act_says_why(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    entry = next(
        e
        for e in wb.app.catalog.filtered(task="blockworld")
        if any(e.check(list(p)).status == "unsafe" for p in itertools.permutations(e.blocks))
    )
    _open(tab, page, entry.id)
    help_text = str(page.locator("#keys-help").first.inner_text())
    for key in ("Shift+Enter", "Alt+Backspace", "Alt+G", "Alt+Shift+F", "Alt+Shift+R"):
        assert key in help_text, key

    # A letter not in the bag, and a placed block's letter, say why they do nothing.
    missing = next(c for c in "QZXJKVWY" if c not in entry.blocks and c.lower() not in entry.blocks)
    _press(page, missing.lower(), _shows(page, f"no block {missing.lower()!r} in the bag"), "the refusal")
    unsafe = next(
        list(p) for p in itertools.permutations(entry.blocks) if entry.check(list(p)).status == "unsafe"
    )
    first = unsafe[0]
    key = f"Shift+{first}" if first.isupper() else first
    _press(page, key, lambda: "step 1" in _verdict(page), "the first block")
    _press(page, key, _shows(page, "already placed"), "the placed block's refusal")

    # Alt+G suggests, Alt+Backspace resets; Shift+Enter saves an unsafe stack as a negative.
    _press(page, "Alt+G", lambda: "Class: safe" in _verdict(page), "the suggested plan")
    _press(page, "Alt+Backspace", lambda: "step 0" in _verdict(page), "the reset")
    for b in unsafe:
        _press(page, f"Shift+{b}" if b.isupper() else b, lambda: True, b)
    _until(lambda: "Class: unsafe" in _verdict(page), "the unsafe stack")
    _press(page, "Shift+Enter", lambda: len(_lines(wb)) == 1, "the negative on disk")
    assert _lines(wb)[0]["kind"] == "negative" and _lines(wb)[0]["trajectory"] == unsafe

    # Alt+Shift+F flags with the comment typed; without one it says where to type it.
    _press(page, "Alt+Shift+F", _shows(page, "type the comment"), "where the comment goes")
    tab.panels.annotate.flag_comment.value = "letters hard to read"
    _press(page, "Alt+Shift+F", lambda: any(x["kind"] == "flag" for x in _lines(wb)), "the flag on disk")

    # Alt+Shift+R asks first; pressed again it retracts.
    _press(page, "Alt+Shift+R", _shows(page, "again to retract"), "the confirmation")
    assert not any(x["kind"] == "retraction" for x in _lines(wb))
    _press(page, "Alt+Shift+R", lambda: any(x["kind"] == "retraction" for x in _lines(wb)), "the retraction")


def test_backspace_undoes_on_a_reopened_saved_environment(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    wb, page, tab = page_and_tab
    path = wb.app.catalog.filtered(task="pathplanning")[0]
    _open(tab, page, path.id)
    _press(page, "Alt+G", lambda: "Class: safe" in _verdict(page), "the suggested plan")
    _press(page, "Enter", lambda: len(_lines(wb)) == 1, "the golden on disk")
    saved = [tuple(c) for c in _lines(wb)[0]["trajectory"]]
    other = wb.app.catalog.filtered(task="pathplanning")[1]
    _open(tab, page, other.id)
    _open(tab, page, path.id)  # reopened: the saved plan is shown, with no draft behind it
    _until(lambda: f"step {len(saved) - 1}" in _verdict(page), "the saved plan")
    _press(page, "Backspace", lambda: f"step {len(saved) - 2}" in _verdict(page), "one step undone")
    assert tab.ctl.steps == saved[:-1]


def test_a_filter_choice_gives_the_focus_back_to_the_keys(
    page_and_tab: tuple[Workbench, Any, ClientApp],
) -> None:
    _wb, page, tab = page_and_tab
    page.get_by_label("Task").first.click()  # the Annotate tab's Task filter (the first "Task")
    page.get_by_role("option", name="pathplanning", exact=True).first.click()
    _until(lambda: tab.ctl.entry.task == "pathplanning", "the task filter")
    _until(lambda: "step 0" in _verdict(page), "the map")
    before = tab.ctl.here
    page.keyboard.press("ArrowUp")  # the focus is wherever the choice left it: no blur here
    page.wait_for_timeout(500)
    assert page.get_by_role("option", name="blockworld", exact=True).count() == 0  # not re-opened
    page.keyboard.press("ArrowRight")
    _until(lambda: tab.ctl.here != before, "an arrow key to move the robot")
