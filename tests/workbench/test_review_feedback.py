"""Issue 25, defects 6 and 7, on a real viser server driven over its websocket.

A rejection reaches the annotator (in their verdict, in the environment list and as a
notification in their open tab) and a rejected golden no longer counts as annotated. The Review
tab shows the record's rules, verdict and violated rule, and flagged environments are in its
queue.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser_wsclient import FakeViserClient

from workbench.app import ClientApp
from workbench.server import Workbench, WorkbenchConfig, start

pytestmark = pytest.mark.gui


@pytest.fixture
def wb(tmp_path: Path) -> Iterator[Workbench]:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="fb", annotator="ann"))
    yield bench
    bench.stop()


def _click(button: object) -> None:
    button.value = True  # type: ignore[attr-defined]  # a button "update" fires its click callbacks


def _two(wb: Workbench) -> tuple[ClientApp, ClientApp]:
    a, b = wb.app.wait_for_clients(2)
    a.ctl.set_annotator("alice")
    b.ctl.set_annotator("bob")
    a.panels.annotate.advance.value = False
    return a, b


def test_a_rejection_reaches_the_annotator_and_stops_counting_as_annotated(wb: Workbench) -> None:
    with FakeViserClient(wb.url) as fa, FakeViserClient(wb.url):
        alice, bob = _two(wb)
        entry = alice.ctl.entry
        _click(alice.panels.annotate.suggest_button)
        _click(alice.panels.annotate.submit_button)
        record = wb.app.session.records[-1]
        task = entry.task
        assert entry.id in wb.app.session.annotated()
        done_before = alice.ctl.progress()[task][0]
        assert "saved as golden" in alice.panels.annotate.verdict.content

        _click(bob.panels.review.next_button)
        assert bob.ctl.reviewing is not None and bob.ctl.reviewing.record_id == record.record_id
        bob.panels.review.reason.value = "the stack <b>ignores</b> rule 2"
        _click(bob.panels.review.reject_button)

        # The annotator's open tab is told, as it happens (no action of theirs needed).
        def told(_c: FakeViserClient) -> bool:
            return any(t == "Record rejected" and "rule 2" in b for t, b in alice.notes)

        fa.wait_for(told, "the rejection notification in alice's tab", timeout=10)
        assert any(t == "Record rejected" and "bob" in b for t, b in alice.notes)
        verdict = alice.panels.annotate.verdict.content
        assert "saved as golden" not in verdict
        assert "was rejected</b> by <b>bob</b>" in verdict and "&lt;b&gt;ignores&lt;/b&gt; rule 2" in verdict
        label = next(k for k, v in alice.panels.annotate.env_ids.items() if v == entry.id)
        assert label.startswith("✘ ") and "✓" not in label
        # No longer annotated: progress, the Annotated filter and "next unannotated" agree.
        assert entry.id not in wb.app.session.annotated()
        assert alice.ctl.progress()[task][0] == done_before - 1
        assert f"{task}: {done_before - 1} /" in alice.panels.annotate.progress.content
        ids = [e.id for e in alice.ctl.visible()]
        alice.ctl.open(ids[ids.index(entry.id) - 1])
        alice.ctl.skip()  # the next environment without a golden that counts: the rejected one
        assert alice.ctl.entry.id == entry.id
        alice.panels.annotate.annotated_filter.value = "no"
        assert entry.id in [e.id for e in alice.ctl.visible()]
        # bob's tab is not told: it is not his record.
        assert not any(t == "Record rejected" for t, _ in bob.notes)
