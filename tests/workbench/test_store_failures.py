"""The workbench over a session whose files fail: a bad draft never stops a tab from building, a
drafts folder that cannot be written never stops a save, and a full disk says so in words."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from safenet_core.annotation import sessions
from safenet_core.annotation.drafts import SqliteDrafts
from safenet_core.annotation.sessions import Session
from safenet_core.errors import StoreError
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import EnvEntry, entry_from_env
from workbench.catalog import Catalog
from workbench.controller import AnnotationController


def _entry(task: str, seed: int = 1) -> EnvEntry:
    t = get_task(task)
    return entry_from_env(t.generate(np.random.default_rng(seed), t.levels[0]))


def _fill(ctl: AnnotationController, entry: EnvEntry) -> None:
    """Put the planner's safe trajectory on screen as edits (so a draft is written)."""
    ctl.suggest()
    assert ctl.view.status == "safe", entry.id


@pytest.mark.parametrize("value", ["1e400", "-1e400", str(10**400)])
def test_a_draft_with_a_number_past_the_float_range_is_ignored(tmp_path: Path, value: str) -> None:
    entry = _entry("multirobot")
    session = Session(tmp_path, "s")
    folder = session.dir / "drafts"
    folder.mkdir()
    steps = f"[[[0, {value}]], [[1, 1]]]"  # written as text: json.dumps cannot write 1e400
    draft = '{"envs": {"' + entry.id + '": {"steps": ' + steps + ', "undo": [[]], "redo": []}}}'

    (folder / "ann.json").write_text(draft)
    ctl = AnnotationController(Catalog([entry]), Session(tmp_path, "s"), "ann")  # the tab builds
    assert ctl.restored == 0 and ctl.steps == ctl._initial()


@pytest.mark.parametrize("kind", ["file", "symlink"])
def test_a_drafts_folder_that_cannot_be_written_never_stops_a_save(tmp_path: Path, kind: str) -> None:
    entry = _entry("blockworld")
    session = Session(tmp_path, "s", store="jsonl")  # a folder keeps JSON Lines' drafts (SQLite: below)
    outside = tmp_path / "outside"
    outside.mkdir()
    if kind == "file":
        (session.dir / "drafts").write_text("x")
    else:
        (session.dir / "drafts").symlink_to(outside)
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    _fill(ctl, entry)
    record = ctl.submit()
    assert ctl.last_written and session.drafts.error is not None
    assert [r.record_id for r in Session(tmp_path, "s", store="jsonl").records] == [record.record_id]
    assert list(outside.iterdir()) == []


def test_a_database_that_refuses_drafts_never_stops_a_save(tmp_path: Path) -> None:
    """SQLite keeps drafts in records.sqlite: a write it refuses keeps the draft in memory, says
    why, and the next write after the database is free again stores it."""
    import sqlite3

    entry = _entry("blockworld")
    session = Session(tmp_path, "s")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    drafts = session.drafts.backend
    assert isinstance(drafts, SqliteDrafts)
    drafts._conn().execute("PRAGMA busy_timeout = 50")  # the test need not wait 2 s
    blocker = sqlite3.connect(session.dir / "records.sqlite", isolation_level=None)
    blocker.execute("BEGIN EXCLUSIVE")  # another process holds the database
    try:
        _fill(ctl, entry)
        assert session.drafts.error is not None and "saving still works" in session.drafts.error
        assert session.drafts.get("ann", entry.id) is not None  # kept in memory
    finally:
        blocker.execute("ROLLBACK")
    ctl.undo()  # the next edits store the drafts again
    ctl.redo()
    assert session.drafts.error is None
    other = Session(tmp_path, "s")
    assert other.drafts.get("ann", entry.id) is not None  # in the database, not in memory only
    record = ctl.submit()
    assert ctl.last_written
    assert [r.record_id for r in Session(tmp_path, "s").records] == [record.record_id]


def test_a_full_disk_refuses_the_save_in_words_and_the_retry_lands(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    entry = _entry("blockworld")
    session = Session(tmp_path, "s", store="jsonl")  # os.write is JSON Lines' (SQLite: test_stores)
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    _fill(ctl, entry)
    real_write = os.write

    def full_disk(fd: int, data: Any) -> int:
        real_write(fd, bytes(data[:100]))
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sessions.os, "write", full_disk)
    with pytest.raises(StoreError, match="the disk is full"):
        ctl.submit()
    assert ctl.saved_as() is None and ctl.view.status == "safe"  # the trajectory is still on screen
    monkeypatch.setattr(sessions.os, "write", real_write)
    record = ctl.submit()
    assert ctl.last_written
    lines = session.export_log().decode().splitlines()
    assert [json.loads(x)["record_id"] for x in lines] == [record.record_id]


@pytest.mark.gui
def test_the_tab_says_once_that_drafts_are_not_stored_and_still_saves(tmp_path: Path) -> None:
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "drafts").write_text("a file where the folder should be")
    wb = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t", annotator="alice", store="jsonl"))
    try:
        with FakeViserClient(wb.url) as client:
            tab = wb.app.wait_for_clients(1)[0]
            client.wait_for(lambda t: t.has_html('id="verdict"'), "the tab to build")
            for label in ("Suggest", "Undo", "Redo", "Submit golden"):
                client.set_value(label, True, "GuiButtonMessage")
            client.wait_for(lambda t: t.count("Saved as golden") >= 1, "the save", timeout=60)
            titles = [title for title, _ in tab.notes]
            assert titles.count("Drafts not stored") == 1, tab.notes
            assert len(Session(tmp_path, "t").records) == 1
    finally:
        wb.stop()


@pytest.mark.gui
def test_every_tab_says_while_saves_are_failing_and_when_they_work_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A save the store refuses (here a full disk) puts a lasting line in every tab's progress,
    not only a notification in the tab that pressed; the next save that lands clears it."""
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    wb = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t", annotator="alice"))
    try:
        with FakeViserClient(wb.url) as one, FakeViserClient(wb.url) as two:
            tabs = wb.app.wait_for_clients(2)
            for client in (one, two):
                client.wait_for(lambda t: t.has_html('id="verdict"'), "the tab to build")
            store = wb.app.session._store
            real_write = store.write

            def full_disk(line: bytes, record_id: str) -> None:
                raise StoreError(f"record {record_id} was not saved: the disk is full (nothing was written)")

            monkeypatch.setattr(store, "write", full_disk)
            for label in ("Suggest", "Submit golden"):
                one.set_value(label, True, "GuiButtonMessage")
            for client in (one, two):  # the other tab is told too, and keeps saying it
                client.wait_for(lambda t: t.has_html('id="saves-failing"'), "the failing line", timeout=30)
            assert all("Saves are failing" in [title for title, _ in tab.notes] for tab in tabs)
            assert Session(tmp_path, "t").records == []
            monkeypatch.setattr(store, "write", real_write)
            one.set_value("Submit golden", True, "GuiButtonMessage")
            for client in (one, two):
                client.wait_for(lambda t: not t.has_html('id="saves-failing"'), "the line to go", timeout=30)
            assert all("Saving works again" in [title for title, _ in tab.notes] for tab in tabs)
            assert len(Session(tmp_path, "t").records) == 1
    finally:
        wb.stop()
