"""A session's log in either store (JSON Lines, SQLite): the same records, the same rules, the
move from one to the other without losing a line, and several writers on one session."""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from session_support import checked_record, record

from safenet_core.annotation import stores
from safenet_core.annotation.sessions import Record, Session
from safenet_core.errors import ConfigError, StoreError
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import entry_from_env

STORES = ("jsonl", "sqlite")


@pytest.fixture(params=["jsonl", "sqlite", "postgresql"])
def store(request: pytest.FixtureRequest) -> str:
    """Each store's ``--store`` value (PostgreSQL: a fresh database, see tests/conftest.py)."""
    if request.param == "postgresql":
        return str(request.getfixturevalue("pg_url"))
    return str(request.param)


def _ids(s: Session) -> list[str]:
    return [r.record_id for r in s.records]


def _entries(n: int) -> list[Any]:
    task = get_task("blockworld")
    rng = np.random.default_rng(5)
    return [entry_from_env(task.generate(rng, task.levels[0])) for _ in range(n)]


def test_every_kind_of_record_round_trips_through_the_store(tmp_path: Path, store: str) -> None:
    s = Session(tmp_path, "s", check=False, store=store)
    a = s.append(record(annotator="alice"))
    b = s.append(record(env_id="bw-2", annotator="alice"))
    s.retract(a.record_id, "alice", "wrong")
    s.review(b.record_id, "bob", "reject", "too high")
    s.flag("bw-3", "blockworld", "carol", "ambiguous", {})
    s.close()
    again = Session(tmp_path, "s", check=False, store=None if store in STORES else store)
    assert again.store == store.split(":")[0] and again.warnings == []
    assert _ids(again) == [b.record_id]
    assert [r.kind for r in again.log] == ["golden", "golden", "retraction", "review", "flag"]
    assert again.review_of(b.record_id).decision == "reject"  # type: ignore[union-attr]
    assert again.flagged() == {"bw-3"}


def test_both_stores_export_the_same_json_lines(tmp_path: Path) -> None:
    """JSON Lines stays the interchange format: the same records give the same bytes from either store."""
    made = [record(env_id=f"bw-{i}", note="é \u2028 ok") for i in range(5)]
    dumps = []
    for store in STORES:
        s = Session(tmp_path / store, "s", check=False, store=store)
        for r in made:
            s.append(r)
        dumps.append(s.export_log())
    assert dumps[0] == dumps[1] == (tmp_path / "jsonl" / "s" / "records.jsonl").read_bytes()
    assert [Record.from_json(json.loads(line)) for line in dumps[1].splitlines()] == made


def test_a_json_lines_session_moves_into_sqlite_without_losing_a_line(tmp_path: Path) -> None:
    """Bad lines and a torn tail included: every complete line becomes a row, in order; the old
    file stays beside it; the torn tail is kept apart as on any open."""
    old = Session(tmp_path, "s", check=False, store="jsonl")
    kept = [old.append(record(env_id=f"bw-{i}")) for i in range(3)]
    with old.log_path.open("ab") as f:
        f.write(b'{"not": "a record"}\n')
        f.write((json.dumps(record(env_id="bw-9").to_json()) + "\n").encode())
        f.write(b'{"record_id": "torn", "ki')
    before = old.log_path.read_bytes()
    moved = Session(tmp_path, "s", check=False, store="sqlite")
    assert moved.store == "sqlite"
    assert any("moved into records.sqlite (5 lines)" in w for w in moved.warnings)
    assert any("row 4: skipped a bad record" in w for w in moved.warnings)
    assert len(moved.records) == 4 and _ids(moved)[:3] == [r.record_id for r in kept]
    folder = tmp_path / "s"
    assert not (folder / "records.jsonl").exists()
    assert (folder / "records.jsonl.migrated").read_bytes() == before[: before.rfind(b"\n") + 1]
    assert (folder / "records.jsonl.torn").read_bytes() == b'{"record_id": "torn", "ki\n'
    assert moved.export_log() == before[: before.rfind(b"\n") + 1]
    moved.close()
    # Reopened with no store named, it is the database; JSON Lines is refused in words.
    assert Session(tmp_path, "s", check=False).store == "sqlite"
    with pytest.raises(ConfigError, match="stored in SQLite"):
        Session(tmp_path, "s", check=False, store="jsonl")


def test_a_read_only_open_moves_nothing(tmp_path: Path) -> None:
    Session(tmp_path, "s", check=False, store="jsonl").append(record())
    reader = Session(tmp_path, "s", check=False, store="sqlite", read_only=True)
    assert reader.store == "jsonl" and len(reader.records) == 1
    assert sorted(p.name for p in (tmp_path / "s").iterdir()) == ["records.jsonl", "session.json"]


def test_a_move_cut_between_its_renames_is_finished_or_left_alone(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.append(record())
    folder = tmp_path / "s"
    data = (folder / "records.jsonl").read_bytes()
    Session(tmp_path, "s", check=False, store="sqlite").close()
    # The crash: the database is in place, the old file was not renamed yet.
    (folder / "records.jsonl.migrated").rename(folder / "records.jsonl")
    again = Session(tmp_path, "s", check=False)
    assert again.warnings == [] and len(again.records) == 1
    assert not (folder / "records.jsonl").exists()
    # A file that differs from what was moved is never read, and never renamed.
    (folder / "records.jsonl").write_bytes(data + data.replace(b"bw-1", b"bw-7"))
    third = Session(tmp_path, "s", check=False)
    assert len(third.records) == 1
    assert any("differs from what was moved" in w for w in third.warnings)
    assert (folder / "records.jsonl").exists()


def test_a_json_lines_writer_refuses_once_another_process_moved_the_session(tmp_path: Path) -> None:
    """The server that still has the session open as JSON Lines cannot write past the move."""
    live = Session(tmp_path, "s", check=False, store="jsonl")
    live.append(record())
    Session(tmp_path, "s", check=False, store="sqlite").close()
    with pytest.raises(StoreError, match="moved into SQLite"):
        live.append(record(env_id="bw-2"))
    assert not (tmp_path / "s" / "records.jsonl").exists()
    assert len(Session(tmp_path, "s", check=False).records) == 1


def test_a_save_first_catches_up_with_another_writer(tmp_path: Path, store: str) -> None:
    """Two servers on one session: each sees the other's records (refresh, and before every
    save), so the same save is not written twice and a retracted record cannot be reviewed."""
    a = Session(tmp_path, "s", check=False, store=store)
    b = Session(tmp_path, "s", check=False, store=store)
    heard: list[str] = []
    b.on_change(lambda r: heard.append(r.record_id))
    first = a.append(record(annotator="alice"))
    assert not b.records
    assert [r.record_id for r in b.refresh()] == [first.record_id] == heard
    assert b.refresh() == []  # nothing new: nothing read
    # The same save from the other server is the saved record, not a second line.
    same, written = b.save(record(annotator="alice"))
    assert (same.record_id, written) == (first.record_id, False)
    # A retraction a writes is seen by b's next save, which is then refused.
    target = a.append(record(env_id="bw-2", annotator="alice"))
    b.refresh()
    a.retract(target.record_id, "alice")
    with pytest.raises(ConfigError, match="not an active record"):
        b.review(target.record_id, "bob", "accept")
    assert len(Session(tmp_path, "s", check=False, store=store).log) == 3


def test_two_processes_saving_at_once_lose_and_duplicate_nothing(tmp_path: Path, store: str) -> None:
    """Two processes, 60 saves each, half of them the same saves: every save is in the log once."""
    Session(tmp_path, "s", check=False, store=store).close()
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parents[2] / "_support")!r})
        from session_support import record
        from safenet_core.annotation.sessions import Session
        import time
        from pathlib import Path
        s = Session({str(tmp_path)!r}, "s", check=False, store={store!r})
        me = sys.argv[1]
        # Both have the session open before either saves, so neither read the other's records
        # on open (a second process that started after the first had finished would have).
        (Path({str(tmp_path)!r}) / f"ready-{{me}}").touch()
        end = time.monotonic() + 60
        while len(list(Path({str(tmp_path)!r}).glob("ready-*"))) < 2 and time.monotonic() < end:
            time.sleep(0.01)
        for i in range(60):
            shared = i % 2 == 0  # both processes save these: one of them wins
            env = f"bw-shared-{{i}}" if shared else f"bw-{{me}}-{{i}}"
            s.save(record(env_id=env, annotator="alice" if shared else me))
        """
    )
    procs = [subprocess.Popen([sys.executable, "-c", script, who]) for who in ("p1", "p2")]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    s = Session(tmp_path, "s", check=False, store=store)
    assert s.warnings == []
    envs = [r.env_id for r in s.records]
    assert len(envs) == len(set(envs)) == 30 + 30 + 30


def test_a_forged_row_is_re_checked_and_refused(tmp_path: Path) -> None:
    """A row edited behind the store's back is another line: the verdict cache does not know it,
    the reward machine re-checks it, and an unsafe plan stored as a golden is skipped."""
    entry = _entries(1)[0]
    s = Session(tmp_path, "s", store="sqlite")
    good = s.append(checked_record(entry))
    s.close()
    assert Session(tmp_path, "s").rechecked == 1 and Session(tmp_path, "s").rechecked == 0  # cached
    forged = {**good.to_json(), "trajectory": list(reversed(good.to_json()["trajectory"]))}
    assert entry.check(forged["trajectory"]).status != "safe"
    with sqlite3.connect(tmp_path / "s" / "records.sqlite") as db:
        db.execute("UPDATE log SET line = ?", (json.dumps(forged).encode(),))
    reopened = Session(tmp_path, "s")
    assert reopened.records == [] and reopened.rechecked == 1
    assert any(f"row 1: skipped record {good.record_id}" in w for w in reopened.warnings)


def test_a_deleted_row_is_reported(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="sqlite")
    made = [s.append(record(env_id=f"bw-{i}")) for i in range(4)]
    s.close()
    with sqlite3.connect(tmp_path / "s" / "records.sqlite") as db:
        db.execute("DELETE FROM log WHERE seq IN (2, 3)")
    again = Session(tmp_path, "s", check=False)
    assert _ids(again) == [made[0].record_id, made[3].record_id]
    assert any("rows 2..3 are missing" in w for w in again.warnings)


def test_a_full_database_refuses_the_save_and_keeps_the_log(tmp_path: Path) -> None:
    """SQLITE_FULL (the database may not grow: a full disk to SQLite) rolls the save back."""
    s = Session(tmp_path, "s", check=False, store="sqlite")
    first = s.append(record())
    db = sqlite3.connect(tmp_path / "s" / "records.sqlite")
    pages = db.execute("PRAGMA page_count").fetchone()[0]
    db.close()
    s._store._db.execute(f"PRAGMA max_page_count = {pages}")  # type: ignore[attr-defined]
    with pytest.raises(StoreError, match="the disk is full"):
        for i in range(200):
            s.append(record(env_id=f"bw-{i}", note="n" * 3000))
    survivors = _ids(s)
    assert "the disk is full" in (s.health() or "")  # said until a save lands
    s._store._db.execute("PRAGMA max_page_count = 1073741823")  # type: ignore[attr-defined]
    after = s.append(record(env_id="bw-after"))
    assert s.health() is None
    s.close()
    again = Session(tmp_path, "s", check=False)
    assert _ids(again) == [*survivors, after.record_id] and survivors[0] == first.record_id
    assert again.warnings == []


def test_an_unknown_store_is_refused_in_words(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="`--store` must be one of jsonl, sqlite"):
        Session(tmp_path, "s", store="mongodb")


def test_the_migrated_file_hash_is_what_was_copied(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.append(record())
    data = s.log_path.read_bytes()
    Session(tmp_path, "s", check=False, store="sqlite").close()
    with sqlite3.connect(tmp_path / "s" / stores.SQLITE_NAME) as db:
        (value,) = db.execute("SELECT value FROM store WHERE key = 'migrated_from_sha256'").fetchone()
    assert value == hashlib.sha256(data).hexdigest()


def test_a_restarted_database_fails_the_save_in_words_then_saving_resumes(
    tmp_path: Path, pg_server: Any, pg_url: str
) -> None:
    """The database server goes down mid-session: the save says so and writes nothing; once it
    is back, the next save reconnects; every confirmed record is there."""
    s = Session(tmp_path, "s", check=False, store=pg_url)
    confirmed = [s.append(record(env_id=f"bw-{i}")).record_id for i in range(3)]
    if pg_server.folder is None:
        pytest.skip("SAFENET_TEST_POSTGRES names a server this test cannot restart")
    pg_server.stop("immediate")
    try:
        with pytest.raises(StoreError) as down:
            s.append(record(env_id="bw-down"))
        # The connection the server dropped refuses this save; a later one finds no server.
        assert re.search(r"refused the save|is unreachable", str(down.value))
        with pytest.raises(StoreError, match=r"is unreachable"):
            s.append(record(env_id="bw-down-again"))
        assert s.refresh() == []  # a poll while the database is down is quiet
        assert "is unreachable" in (s.health() or "")  # and it knows saves are failing
    finally:
        pg_server.start()
    assert s.refresh() == [] and s.health() is None  # the poll finds it back before any save
    confirmed.append(s.append(record(env_id="bw-back")).record_id)
    again = Session(tmp_path, "s", check=False, store=pg_url, read_only=True)
    assert _ids(again) == confirmed and again.warnings == []


def test_a_postgresql_session_is_read_only_where_asked_and_names_no_password(
    tmp_path: Path, pg_url: str
) -> None:
    with pytest.raises(ConfigError, match="no session 'nope'"):
        Session(tmp_path, "nope", store=pg_url, read_only=True)
    assert not (tmp_path / "nope").exists()
    secret = pg_url.replace("postgres@", "postgres:hunter2@")
    with pytest.raises(ConfigError) as refused:
        Session(tmp_path, "nope", store=secret, read_only=True)
    assert "hunter2" not in str(refused.value) and "postgres:***@" in str(refused.value)
    with pytest.raises(ConfigError, match="postgresql:// URL"):
        Session(tmp_path, "s", store="mysql://x:hunter2@h/db")


def test_a_deleted_postgresql_row_is_reported(tmp_path: Path, pg_url: str) -> None:
    import psycopg

    s = Session(tmp_path, "s", check=False, store=pg_url)
    made = [s.append(record(env_id=f"bw-{i}")) for i in range(3)]
    s.close()
    with psycopg.connect(pg_url, autocommit=True) as db:
        db.execute("DELETE FROM safenet_log WHERE seq = 2")
    again = Session(tmp_path, "s", check=False, store=pg_url)
    assert _ids(again) == [made[0].record_id, made[2].record_id]
    assert any(w.startswith(f"{pg_url}#s: rows 2..2 are missing") for w in again.warnings)
    assert again.location == f"{pg_url}#s"


def test_a_poll_waiting_on_the_store_never_holds_up_a_save(
    tmp_path: Path, store: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The workbench polls from its own thread; a database slow to answer that poll (a remote
    server, a restart) must not make a save or a tab's read wait for it."""
    import threading

    s = Session(tmp_path, "s", check=False, store=store)
    real = s._store.changed
    entered, release = threading.Event(), threading.Event()

    def slow() -> bool:
        entered.set()
        release.wait(30)  # the poll is stuck in the store until the test lets it go
        return real()

    monkeypatch.setattr(s._store, "changed", slow)
    poll = threading.Thread(target=s.refresh)
    poll.start()
    assert entered.wait(10)
    saved = s.append(record())  # before the fix it waited for the poll (30 s), then went on
    assert [r.record_id for r in s.records] == [saved.record_id]
    assert poll.is_alive()  # the save did not wait: the poll is still in the store
    release.set()
    poll.join(30)


def test_a_multi_robot_plan_given_as_lists_is_saved_once_and_found(tmp_path: Path, store: str) -> None:
    """A record built in Python with a task's plan as lists (a multi-robot plan: one list of cells
    per robot) is stored in the task's own form: before, it was written and then failed to index
    (an unhashable key), so a save the caller was told had failed was in the log."""
    task = get_task("multirobot")
    entry = entry_from_env(task.generate(np.random.default_rng(0), task.levels[0]))
    made = checked_record(entry)
    assert any(isinstance(step, list) for step in made.trajectory)
    s = Session(tmp_path, "s", store=store)
    saved = s.append(made)
    assert saved.trajectory == tuple(task.plan_from_json(made.to_json()["trajectory"]))
    assert s.saved_as(entry.id, made.annotator, saved.trajectory) == saved
    again, written = s.save(checked_record(entry, record_id="another"))
    assert (again.record_id, written) == (saved.record_id, False)
    reopened = Session(tmp_path, "s", store=None if store in STORES else store)
    assert [r.record_id for r in reopened.records] == [saved.record_id] and reopened.warnings == []


def test_an_unreadable_trajectory_is_refused_before_it_is_written(tmp_path: Path, store: str) -> None:
    """Before, ``append`` wrote it, and the next open skipped it as a bad record."""
    s = Session(tmp_path, "s", check=False, store=store)
    with pytest.raises(ConfigError, match="must be one block letter, got '10'"):
        s.append(record(trajectory=("A", "10")))
    assert s.export_log() == b"" and s.records == []
