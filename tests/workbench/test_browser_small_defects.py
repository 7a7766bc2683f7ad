"""Issue 25, the smaller defects that show on the page (items 17 and 20), in Debian's headless
Chromium on the real page."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from browser_support import workbench_pages
from browser_support import until as _until

from workbench.app import ClientApp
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
