"""Issue 25, defect 1, in Debian's headless Chromium: reviewing never touches the reviewer's work.

Two pages share one server: alice saves a golden, bob reviews it. Bob's own open environment,
its draft and the Annotate tab stay his; Enter then acts on his work, not on alice's record. The
one way alice's trajectory enters bob's draft is *Copy into my draft*, and that save is written
as copied and never counted as a second opinion. Each step is checked on the page and in the log.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import until as _until
from browser_support import workbench_pages

from workbench.app import ClientApp
from workbench.controller import suggest_plan
from workbench.server import Workbench

pytestmark = [pytest.mark.gui, pytest.mark.browser]


@pytest.fixture
def two(tmp_path: Path) -> Iterator[tuple[Workbench, Any, ClientApp, Any, ClientApp]]:
    with workbench_pages(tmp_path / "sessions", "rv", 2, annotator="ann") as (wb, pages, tabs):
        yield wb, pages[0], tabs[0], pages[1], tabs[1]


def _lines(wb: Workbench) -> list[dict[str, Any]]:
    return [json.loads(x) for x in wb.app.session.export_log().decode().splitlines() if x.strip()]


def _title(page: Any) -> str:
    return str(page.locator("#env-title").first.inner_text())


def _verdict(page: Any) -> str:
    return str(page.locator("#verdict").first.inner_text())


def _press(page: Any, key: str) -> None:
    page.evaluate("document.activeElement && document.activeElement.blur()")
    page.keyboard.press(key)


def _name(page: Any, tab: ClientApp, name: str) -> None:
    """Type an annotator name into the Annotator field, as a person does."""
    old = tab.ctl.annotator
    page.evaluate(
        "(old) => { const e = Array.from(document.querySelectorAll('input')).find(e => e.value === old);"
        " e.focus(); e.select(); }",
        old,
    )
    page.keyboard.type(name)
    _until(lambda: tab.ctl.annotator == name, f"the tab to annotate as {name}")


def test_review_leaves_the_reviewers_work_and_a_copy_is_saved_as_copied(
    two: tuple[Workbench, Any, ClientApp, Any, ClientApp],
) -> None:
    wb, alice_page, alice, bob_page, bob = two
    _name(alice_page, alice, "alice")
    _name(bob_page, bob, "bob")
    blocks = wb.app.catalog.filtered(task="blockworld")
    reviewed, own = blocks[0], blocks[1]
    alice.panels.annotate.advance.value = False
    with alice.lock:
        alice.ctl.open(reviewed.id)
        alice.refresh()
    _until(lambda: reviewed.id in _title(alice_page), "alice's environment")
    alice_page.get_by_role("button", name="Suggest", exact=True).click()
    _until(lambda: "Class: safe" in _verdict(alice_page), "alice's safe stack")
    alice_page.get_by_role("button", name="Submit golden", exact=True).click()
    _until(lambda: len(_lines(wb)) == 1, "alice's golden on disk")
    golden = _lines(wb)[0]

    # bob works on another environment: one block placed, by key (his draft).
    with bob.lock:
        bob.ctl.open(own.id)
        bob.refresh()
    _until(lambda: own.id in _title(bob_page), "bob's environment")
    first = str(suggest_plan(own)[0])
    _press(bob_page, f"Shift+{first}" if first.isupper() else first)
    _until(lambda: "step 1" in _verdict(bob_page), "bob's first block")
    draft = bob.app.session.drafts.get("bob", own.id)
    assert draft is not None and draft["steps"] == [first]

    bob_page.get_by_role("tab", name="Review", exact=True).click()
    bob_page.get_by_role("button", name="Next to review", exact=True).click()
    _until(lambda: "alice" in bob_page.locator("#review-info").first.inner_text(), "alice's record")
    _until(lambda: bob.ctl.reviewing is not None, "the record under review")

    assert bob.mode == "Review" and bob.review_scene.stack.boxes  # drawn in a scene of its own
    bob_page.get_by_role("tab", name="Annotate", exact=True).click()
    # The Annotate tab is still bob's: his environment, his block, no Submit for alice's stack.
    assert own.id in _title(bob_page) and reviewed.id not in _title(bob_page)
    assert "step 1" in _verdict(bob_page) and "incomplete" in _verdict(bob_page)
    assert bob_page.get_by_role("button", name="Submit golden", exact=True).is_disabled()
    assert bob.ctl.entry.id == own.id and bob.ctl.steps == [first]
    assert bob.app.session.drafts.get("bob", own.id) == draft
    assert bob.app.session.current("bob") == own.id
    _press(bob_page, "Enter")  # submits bob's own (unfinished) stack: refused, nothing written
    _until(lambda: any(t == "Not done" for t, _ in bob.notes), "the refusal")
    assert "not complete" in bob.notes[-1][1]
    assert len(_lines(wb)) == 1 and bob.ctl.steps == [first]

    # Editing alice's answer is a choice bob makes, and the log says so.
    bob_page.get_by_role("tab", name="Review", exact=True).click()
    bob_page.get_by_role("button", name="Copy into my draft", exact=True).click()
    bob_page.get_by_role("tab", name="Annotate", exact=True).click()
    _until(lambda: reviewed.id in _title(bob_page) and "Class: safe" in _verdict(bob_page), "the copy")
    _until(
        lambda: not bob_page.get_by_role("button", name="Submit golden", exact=True).is_disabled(),
        "Submit for the copied stack",
    )
    _press(bob_page, "Enter")
    _until(lambda: len(_lines(wb)) == 2, "bob's save on disk")
    saved = _lines(wb)[-1]
    assert saved["annotator"] == "bob" and saved["kind"] == "golden"
    assert saved["trajectory"] == golden["trajectory"]
    assert saved["provenance"] == {
        "origin": "copied",
        "edits": 0,
        "copied_from": golden["record_id"],
        "copied_from_annotator": "alice",
    }
    agree = wb.app.session.agreement(reviewed.id)
    assert (agree.pairs, agree.identical, agree.annotators) == (0, 0, ("alice",))
    assert (agree.verdict_pairs, agree.verdict_agree) == (0, 0)
    assert "golden pairs identical" not in bob.panels.annotate.progress.content
    assert reviewed.id in wb.app.session.annotated()
