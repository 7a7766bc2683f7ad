"""Drafts live where the log is: a folder for JSON Lines, a table for SQLite and PostgreSQL."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest

from safenet_core.annotation import drafts as drafts_mod
from safenet_core.annotation.drafts import FolderDrafts, PostgresDrafts, SqliteDrafts
from safenet_core.annotation.sessions import Session
from safenet_core.errors import ConfigError


def _draft(*steps: str) -> dict[str, Any]:
    return {"steps": list(steps), "undo": [[]], "redo": []}


@pytest.mark.parametrize("store", ["jsonl", "sqlite"])
def test_two_processes_editing_one_annotators_drafts_keep_both(tmp_path: Path, store: str) -> None:
    """Two servers on one session, one annotator's tabs on different environments: each write
    keeps the other's drafts (a per-process copy of the whole set wrote the other's away)."""
    a = Session(tmp_path, "s", check=False, store=store)
    b = Session(tmp_path, "s", check=False, store=store)
    a.drafts.put("alice", "bw-1", _draft("A"))
    assert b.drafts.get("alice", "bw-1") == _draft("A")  # b reads what a wrote
    b.drafts.put("alice", "bw-2", _draft("B"))
    a.drafts.put("alice", "bw-1", _draft("A", "C"))
    a.drafts.set_filters("alice", {"task": "blockworld"})
    for s in (a, b, Session(tmp_path, "s", check=False, store=store)):
        got = s.drafts.load("alice")
        assert got["envs"] == {"bw-1": _draft("A", "C"), "bw-2": _draft("B")}
        assert got["filters"] == {"task": "blockworld"}
    b.drafts.put("alice", "bw-2", None)
    assert a.drafts.get("alice", "bw-2") is None and a.drafts.error is None and b.drafts.error is None


def test_sqlite_keeps_drafts_in_its_database_and_moves_the_old_files_in(tmp_path: Path) -> None:
    folder = tmp_path / "s" / "drafts"
    folder.mkdir(parents=True)
    old = {"envs": {"bw-1": _draft("A")}, "filters": {"task": "pathplanning"}}
    (folder / "alice.json").write_text(json.dumps(old))
    s = Session(tmp_path, "s", check=False)
    assert isinstance(s.drafts.backend, SqliteDrafts)
    assert s.drafts.load("alice") == old
    assert not (folder / "alice.json").exists() and (folder / "alice.json.moved").exists()
    s.drafts.put("alice", "bw-1", None)  # dropped in the table: the old file never brings it back
    again = Session(tmp_path, "s", check=False)
    assert again.drafts.get("alice", "bw-1") is None
    assert again.drafts.load("alice")["filters"] == {"task": "pathplanning"}
    with sqlite3.connect(tmp_path / "s" / "records.sqlite") as db:
        keys = [k for (k,) in db.execute("SELECT key FROM drafts WHERE annotator = 'alice'")]
    assert keys == ["filters"]
    assert list(folder.iterdir()) == [folder / "alice.json.moved"]  # nothing new written as a file


def test_a_jsonl_session_keeps_its_drafts_folder(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    assert isinstance(s.drafts.backend, FolderDrafts) and not s.drafts.shared
    s.drafts.put("alice", "bw-1", _draft("A"))
    obj = json.loads((tmp_path / "s" / "drafts" / "alice.json").read_text())
    assert obj == {"envs": {"bw-1": _draft("A")}}


def test_a_bad_annotator_name_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False)
    with pytest.raises(ConfigError, match="annotator"):
        s.drafts.put("../x", "bw-1", _draft("A"))
    s.drafts.put("alice", "bw-1", _draft("A"))
    with sqlite3.connect(tmp_path / "s" / "records.sqlite") as db:
        assert db.execute("SELECT annotator FROM drafts").fetchall() == [("alice",)]


def test_a_body_that_is_not_json_is_no_draft(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False)
    s.drafts.put("alice", "bw-1", _draft("A"))
    with sqlite3.connect(tmp_path / "s" / "records.sqlite") as db:
        db.execute("UPDATE drafts SET body = '{not json' WHERE key = 'env:bw-1'")
    assert s.drafts.get("alice", "bw-1") is None and s.drafts.load("alice") == {"envs": {}}


def test_postgresql_drafts_and_resume_position_reach_another_server(tmp_path: Path, pg_url: str) -> None:
    """Two servers (two machines: two session folders) on one database: the annotator's drafts,
    filters and environment follow them from one to the other."""
    one = Session(tmp_path / "one", "s", check=False, store=pg_url)
    two = Session(tmp_path / "two", "s", check=False, store=pg_url)
    assert isinstance(one.drafts.backend, PostgresDrafts) and one.drafts.shared
    one.drafts.put("alice", "bw-1", _draft("A"))
    one.drafts.set_filters("alice", {"level": 3})
    assert one.set_current("alice", "bw-1")
    assert two.drafts.get("alice", "bw-1") == _draft("A")
    assert two.drafts.load("alice")["filters"] == {"level": 3}
    assert two.current("alice") == "bw-1"
    two.drafts.put("alice", "bw-2", _draft("B"))
    assert two.set_current("alice", "bw-2") and one.current("alice") == "bw-2"
    assert sorted(one.drafts.load("alice")["envs"]) == ["bw-1", "bw-2"]
    assert not (tmp_path / "one" / "s" / "drafts").exists()  # nothing kept per server
    assert one.meta()["current"] == {}  # the position is the database's, not a server's file
    one.close()
    two.close()


def test_postgresql_drafts_while_the_database_is_down_stay_in_memory_and_are_stored_after(
    tmp_path: Path, pg_server: Any, pg_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    if pg_server.folder is None:
        pytest.skip("SAFENET_TEST_POSTGRES names a server this test cannot restart")
    monkeypatch.setattr(drafts_mod, "_RETRY_SECONDS", 0.2)
    s = Session(tmp_path, "s", check=False, store=pg_url)
    s.drafts.put("alice", "bw-1", _draft("A"))
    # Drafts commit without waiting for the disk (synchronous_commit off): a crash of the server
    # within PostgreSQL's WAL writer delay (200 ms) may lose the last edits, never a record.
    time.sleep(1.0)
    pg_server.stop("immediate")
    try:
        start = time.monotonic()
        for i in range(20):  # edits while the database is down stay fast
            s.drafts.put("alice", "bw-2", _draft("B", str(i)))
        assert time.monotonic() - start < 10
        assert s.drafts.error is not None and "saving still works" in s.drafts.error
        assert s.drafts.get("alice", "bw-2") == _draft("B", "19")  # kept in memory
    finally:
        pg_server.start()
    time.sleep(0.3)
    s.drafts.put("alice", "bw-3", _draft("C"))  # the first write after: it stores the others too
    assert s.drafts.error is None
    other = Session(tmp_path / "other", "s", check=False, store=pg_url)
    assert other.drafts.load("alice")["envs"] == {
        "bw-1": _draft("A"),
        "bw-2": _draft("B", "19"),
        "bw-3": _draft("C"),
    }
