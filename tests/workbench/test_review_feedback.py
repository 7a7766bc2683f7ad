"""Issue 25, defects 6 and 7, on a real viser server driven over its websocket.

A rejection reaches the annotator (in their verdict, in the environment list and as a
notification in their open tab) and a rejected golden no longer counts as annotated. The Review
tab shows the record's rules, verdict and violated rule, and flagged environments are in its
queue.
"""

from __future__ import annotations

import html
import itertools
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

        # The notification is shown before the panels are redrawn, and the environment list is the
        # redraw's last step (ClientApp.refresh_progress): wait for the whole redraw.
        def label() -> str:
            return next(k for k, v in alice.panels.annotate.env_ids.items() if v == entry.id)

        fa.wait_for(
            lambda _c: (
                "saved as golden" not in alice.panels.annotate.verdict.content and label().startswith("✘ ")
            ),
            "alice's verdict and list redrawn",
        )
        verdict = alice.panels.annotate.verdict.content
        assert "saved as golden" not in verdict
        assert "was rejected</b> by <b>bob</b>" in verdict and "&lt;b&gt;ignores&lt;/b&gt; rule 2" in verdict
        assert label().startswith("✘ ") and "✓" not in label()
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


def _trigger(tab: ClientApp, label: str) -> None:
    """What pressing a command's hotkey does: run its callbacks."""
    for cb in tab.commands[label]._impl.trigger_cb:
        cb(None)


def test_the_review_tab_shows_rules_verdict_violated_rule_and_flags_and_has_keys(wb: Workbench) -> None:
    with FakeViserClient(wb.url), FakeViserClient(wb.url) as fb:
        alice, bob = _two(wb)
        grids = wb.app.catalog.filtered(task="pathplanning")
        plain, flagged = grids[0], grids[1]
        for entry in (plain, flagged):  # two goldens: the flagged environment's is saved last
            alice.ctl.open(entry.id)
            _click(alice.panels.annotate.suggest_button)
            _click(alice.panels.annotate.submit_button)
        alice.ctl.open(flagged.id)
        alice.panels.annotate.flag_comment.value = "goal window looks <i>off</i>"
        _click(alice.panels.annotate.flag_button)
        lonely = wb.app.catalog.filtered(task="blockworld")[0]  # flagged, nobody saved a record
        alice.ctl.open(lonely.id)
        alice.panels.annotate.flag_comment.value = "two blocks share a letter?"
        _click(alice.panels.annotate.flag_button)

        fb.wait_for(lambda c: c.has_html("Alt+A accepts"), "the review keys on bob's page")
        keys = bob.panels.review.keys_help.content
        assert "Alt+A" in keys and "Alt+R" in keys and "Alt+Shift+N" in keys
        _trigger(bob, "Next to review")
        under = bob.ctl.under_review
        assert under is not None and under.entry.id == flagged.id  # the flagged one first
        info = bob.panels.review.info.content
        assert "⚑" in info and "goal window looks &lt;i&gt;off&lt;/i&gt;" in info
        assert lonely.id in info and "two blocks share a letter?" in info  # no record, still listed
        check = bob.panels.review.check.content
        assert "Class: <b" in check and "safe" in check
        rules = bob.panels.review.rules.content
        assert rules.count("<tr>") == len(under.view.constraints) > 0
        _trigger(bob, "Accept")
        assert wb.app.session.review_of(under.record.record_id).decision == "accept"  # type: ignore[union-attr]
        assert bob.panels.review.check.content == "" and bob.panels.review.rules.content == ""

        # A negative: the review names the rule it breaks.
        stack = wb.app.catalog.filtered(task="blockworld")[1]
        order = next(
            list(p) for p in itertools.permutations(stack.blocks) if stack.check(list(p)).status == "unsafe"
        )
        alice.ctl.open(stack.id)
        for b in order:
            alice.ctl.place(b)
        _click(alice.panels.annotate.negative_button)
        negative = wb.app.session.records[-1]
        assert negative.kind == "negative" and negative.violated
        _trigger(bob, "Next to review")
        while bob.ctl.reviewing is not None and bob.ctl.reviewing.record_id != negative.record_id:
            _trigger(bob, "Accept")
            _trigger(bob, "Next to review")
        under = bob.ctl.under_review
        assert under is not None
        broken = [c.words for c in under.view.constraints if c.state == "violated"]
        assert broken and f"violated: {html.escape(broken[0])}" in bob.panels.review.check.content
        bob.panels.review.reason.value = "a negative of the wrong rule"
        _trigger(bob, "Reject")
        review = wb.app.session.review_of(negative.record_id)
        assert review is not None and review.decision == "reject"
