"""The open's snapshot (``index.snapshot``): an open from it holds exactly what a full read of
the log holds, parses none of the lines it covers, and nothing a full read would refuse slips
through: an edited or deleted line, an edited, cut, foreign or stale snapshot, one that holds
more than plain data."""

from __future__ import annotations

import itertools
import json
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from session_support import checked_record, planner_goldens

from safenet_core.annotation import sessions, snapshot, verdicts
from safenet_core.annotation.sessions import Session
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import entry_from_env


@pytest.fixture(autouse=True)
def _every_open_writes_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Small logs get a snapshot too (the default waits for 2,000 lines not covered)."""
    monkeypatch.setattr(snapshot, "MIN_NEW_LINES", 1)


def _busy_session(root: Path, store: str = "sqlite") -> Session:
    """Goldens of three annotators, a negative, a copy, retractions, reviews (one that changes
    its mind, one of a record later retracted), a flag, and a bad line in the middle of the log."""
    s = planner_goldens(root, "s", {"pathplanning": 4, "blockworld": 3}) if store == "sqlite" else None
    if s is None:
        s = Session(root, "s", store=store)
        for t, name in enumerate(("pathplanning", "blockworld")):
            task = get_task(name)
            rng = np.random.default_rng([3, t])
            for _ in range(4 if t == 0 else 3):
                s.append(checked_record(entry_from_env(task.generate(rng, task.levels[0]))))
    alice = list(s.records)
    for r in alice[:5]:
        s.append(checked_record(_entry(r), annotator="bob", seconds=7.5))
    pp = next(r for r in alice if r.task == "pathplanning")
    s.append(_negative(next(r for r in alice if r.task == "blockworld"), "carol"))
    s.append(
        checked_record(
            _entry(pp),
            annotator="dave",
            provenance={"origin": "copied", "copied_from": pp.record_id, "copied_from_annotator": "alice"},
        )
    )
    _bad_line(s)
    s.review(alice[0].record_id, "bob", "accept")
    s.review(alice[0].record_id, "carol", "reject", "the path hugs the obstacle")
    s.review(alice[1].record_id, "bob", "reject", "too long")
    s.retract(alice[1].record_id, "alice", "redone")
    s.retract(alice[2].record_id, "alice")
    s.flag(alice[3].env_id, alice[3].task, "carol", "two goals look alike", dict(alice[3].env))
    return s


def _negative(golden: sessions.Record, annotator: str) -> sessions.Record:
    """A complete, unsafe order of the golden's blocks (the first of their orders that is)."""
    entry = _entry(golden)
    for order in itertools.permutations(golden.trajectory):
        r = checked_record(entry, order, annotator=annotator)
        if r.status == "unsafe":
            return r
    raise AssertionError(f"every order of {golden.env_id}'s blocks is safe")


def _entry(r: sessions.Record) -> Any:
    from safenet_core.tasks.entries import entry_from_json

    return entry_from_json(r.env)


def _bad_line(s: Session) -> None:
    """A line no open accepts, written behind the session's back (a golden without a trajectory)."""
    line = json.dumps({"record_id": "bad-1", "kind": "golden", "env_id": "x", "task": "blockworld"})
    if s.store == "sqlite":
        with sqlite3.connect(s.log_path) as db:
            db.execute("INSERT INTO log (record_id, line) VALUES (?, ?)", ("bad-1", line.encode()))
    else:
        with s.log_path.open("a") as f:
            f.write(line + "\n")


def _state(s: Session) -> dict[str, Any]:
    """Everything a reader of the session sees."""
    envs = sorted({r.env_id for r in s.log})
    return {
        "records": s.records,
        "log": s.log,
        "team": s.team(),
        "reviews": s.reviews(),
        "agreement": [s.agreement(e) for e in envs],
        "by_env": [s.records_of(e) for e in envs],
        "flagged": s.flagged(),
        "annotated": s.annotated(),
        "queues": [s.review_queue(who) for who in ("alice", "bob", "carol", "dave")],
        "warnings": s.warnings,
    }


def _full_read(root: Path) -> dict[str, Any]:
    """The state of a read-only open without the snapshot (put back after)."""
    path = root / "s" / snapshot.SNAPSHOT_NAME
    kept = path.read_bytes()
    path.unlink()
    try:
        return _state(Session(root, "s", read_only=True))
    finally:
        path.write_bytes(kept)


def _counting_parses(monkeypatch: pytest.MonkeyPatch) -> list[bytes]:
    seen: list[bytes] = []
    real = sessions._load_line

    def parse(raw: bytes) -> Any:
        seen.append(raw)
        return real(raw)

    monkeypatch.setattr(sessions, "_load_line", parse)
    return seen


@pytest.mark.parametrize("store", ["sqlite", "jsonl"])
def test_an_open_from_the_snapshot_holds_what_a_full_read_holds_and_parses_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, store: str
) -> None:
    s = _busy_session(tmp_path, store)
    s.close()
    Session(tmp_path, "s").close()  # writes the snapshot
    assert (tmp_path / "s" / snapshot.SNAPSHOT_NAME).is_file()
    expected = _full_read(tmp_path)
    assert any("bad-1" in w or "skipped a bad record" in w for w in expected["warnings"])
    parsed = _counting_parses(monkeypatch)
    got = Session(tmp_path, "s", read_only=True)
    assert parsed == [] and got.rechecked == 0 and got.from_snapshot == len(expected["log"]) + 1
    assert _state(got) == expected


def test_records_written_after_the_snapshot_are_read_and_checked_as_usual(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = _busy_session(tmp_path)
    s.close()
    Session(tmp_path, "s").close()
    later = Session(tmp_path, "s")
    first = later.records[0]
    later.append(checked_record(_entry(first), annotator="erin"))
    later.retract(later.records[1].record_id, later.records[1].annotator)
    later.close()
    expected = _full_read(tmp_path)
    parsed = _counting_parses(monkeypatch)
    got = Session(tmp_path, "s", read_only=True)
    assert len(parsed) == 2, "only the two lines written after the snapshot are parsed"
    assert _state(got) == expected


def _forge_first_line(s: Session) -> str:
    """The first golden made unsafe (its path cut to one cell), status still 'safe', in the store."""
    obj = json.loads(s.export_log().decode().splitlines()[0])
    obj["trajectory"] = obj["trajectory"][:1]
    with sqlite3.connect(s.log_path) as db:
        db.execute("UPDATE log SET line = ? WHERE seq = 1", (json.dumps(obj).encode(),))
    return str(obj["record_id"])


def test_a_line_edited_behind_the_stores_back_is_read_and_refused(tmp_path: Path) -> None:
    s = planner_goldens(tmp_path, "s", {"pathplanning": 4})
    Session(tmp_path, "s").close()
    forged = _forge_first_line(s)
    again = Session(tmp_path, "s", read_only=True)
    assert len(again.records) == 3 and forged not in {r.record_id for r in again.records}
    assert forged in again.warnings[0] and "not finished" in again.warnings[0]


def test_a_deleted_row_is_seen_past_the_snapshot(tmp_path: Path) -> None:
    s = planner_goldens(tmp_path, "s", {"pathplanning": 4})
    Session(tmp_path, "s").close()
    with sqlite3.connect(s.log_path) as db:
        db.execute("DELETE FROM log WHERE seq = 2")
    again = Session(tmp_path, "s", read_only=True)
    assert len(again.records) == 3 and any("missing" in w or "gap" in w for w in again.warnings)


def _reopened_records(root: Path) -> list[str]:
    return [r.status for r in Session(root, "s", read_only=True).records]


def test_an_edited_cut_or_foreign_snapshot_is_ignored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = planner_goldens(tmp_path, "s", {"pathplanning": 4})
    s.close()
    Session(tmp_path, "s").close()
    path = tmp_path / "s" / snapshot.SNAPSHOT_NAME
    good = path.read_bytes()
    assert b"safe" in good
    parsed = _counting_parses(monkeypatch)
    # A record's status changed in the payload (the bytes 'safe' -> 'bad!'): the HMAC fails.
    path.write_bytes(good.replace(b"safe", b"bad!", 1))
    assert _reopened_records(tmp_path) == ["safe"] * 4 and len(parsed) == 4
    for cut in (good[:20], good[: len(good) // 2], b""):
        path.write_bytes(cut)
        assert _reopened_records(tmp_path) == ["safe"] * 4
    path.write_bytes(good)
    parsed.clear()
    assert _reopened_records(tmp_path) == ["safe"] * 4 and parsed == []
    monkeypatch.setenv("SAFENET_CACHE_DIR", str(tmp_path / "other-machine"))  # another machine's key
    assert _reopened_records(tmp_path) == ["safe"] * 4 and len(parsed) == 4


def test_a_changed_checker_reads_the_whole_log_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    planner_goldens(tmp_path, "s", {"pathplanning": 4}).close()
    Session(tmp_path, "s").close()
    parsed = _counting_parses(monkeypatch)
    monkeypatch.setattr(verdicts, "checker_fingerprint", lambda: b"a changed reward machine")
    assert Session(tmp_path, "s").rechecked == 4 and len(parsed) == 4
    parsed.clear()
    assert Session(tmp_path, "s", read_only=True).rechecked == 0 and parsed == []


def test_a_verified_snapshot_that_holds_an_object_is_still_refused(tmp_path: Path) -> None:
    """Only plain data is unpickled, even from a payload with this machine's HMAC."""
    s = planner_goldens(tmp_path, "s", {"pathplanning": 2})
    lines = s._store.load()
    snapshot.write(s.dir, lines, [(Path("/etc"),)], [])
    assert (s.dir / snapshot.SNAPSHOT_NAME).is_file()
    assert snapshot.read(s.dir, lines) is None
    assert len(Session(tmp_path, "s", read_only=True).records) == 2


def _goldens_without_a_snapshot(root: Path) -> Path:
    """Three goldens in a closed session with no snapshot; the snapshot's path."""
    planner_goldens(root, "s", {"pathplanning": 3}).close()
    path = root / "s" / snapshot.SNAPSHOT_NAME
    path.unlink(missing_ok=True)
    return path


def test_a_read_only_open_never_writes_one_and_small_logs_get_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _goldens_without_a_snapshot(tmp_path)
    Session(tmp_path, "s", read_only=True).close()
    assert not path.exists()
    monkeypatch.setattr(snapshot, "MIN_NEW_LINES", 2000)
    Session(tmp_path, "s").close()
    assert not path.exists()


def test_no_machine_key_means_no_snapshot_and_a_full_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _goldens_without_a_snapshot(tmp_path)
    monkeypatch.setattr(verdicts, "machine_key", lambda: None)
    s = Session(tmp_path, "s")
    assert s.rechecked == 3 and len(s.records) == 3
    assert not path.exists()


def test_equal_plans_and_cells_are_one_object_after_a_read_and_after_the_snapshot(tmp_path: Path) -> None:
    """Annotators who agree hold one trajectory tuple, and paths one tuple per cell (memory, and
    the cycle collector's first pass over a loaded log)."""
    s = planner_goldens(tmp_path, "s", {"pathplanning": 2})
    for r in list(s.records):
        s.append(checked_record(_entry(r), annotator="bob"))
    s.close()
    for _ in range(2):  # a full read (it writes the snapshot), then an open from the snapshot
        again = Session(tmp_path, "s")
        by_env: dict[str, list[sessions.Record]] = {}
        for r in again.records:
            by_env.setdefault(r.env_id, []).append(r)
        for alice, bob in by_env.values():
            assert alice.trajectory == bob.trajectory and alice.trajectory is bob.trajectory
        cells = [c for r in again.records for c in r.trajectory]
        assert len({id(c) for c in cells}) == len(set(cells)) < len(cells)
        again.close()
    assert again.from_snapshot == 4


def test_no_snapshot_is_written_onto_a_nearly_full_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The log's next saves need the room more than a cache does."""
    path = _goldens_without_a_snapshot(tmp_path)
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(
        snapshot.shutil, "disk_usage", lambda _: usage._replace(free=snapshot.KEEP_FREE_BYTES + 1000)
    )
    assert len(Session(tmp_path, "s").records) == 3
    assert not path.exists() and not list(path.parent.glob("*.tmp"))
    monkeypatch.undo()
    monkeypatch.setattr(snapshot, "MIN_NEW_LINES", 1)
    Session(tmp_path, "s").close()
    assert path.is_file()
