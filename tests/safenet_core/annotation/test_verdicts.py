"""The verdict cache: a second open re-checks nothing it passed before, and nothing a re-check
would refuse slips through (an edited line, a forged cache row, another machine's cache, a
changed checker, a corrupt cache file)."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import pytest
from session_support import planner_goldens

from safenet_core.annotation import verdicts
from safenet_core.annotation.sessions import Session


def _session(root: Path, n: int = 6) -> Session:
    """Six planner goldens on path-planning environments, written through the session."""
    return planner_goldens(root, "s", {"pathplanning": n})


def _forge_first_line(s: Session) -> str:
    """Make the first golden unsafe (its path stops before the goal), keeping status 'safe',
    behind the store's back (the SQLite row, or the JSON Lines file's first line)."""
    lines = s.export_log().decode().splitlines()
    obj = json.loads(lines[0])
    obj["trajectory"] = obj["trajectory"][:1]
    if s.store == "sqlite":
        with sqlite3.connect(s.log_path) as db:
            db.execute("UPDATE log SET line = ? WHERE seq = 1", (json.dumps(obj).encode(),))
    else:
        lines[0] = json.dumps(obj)
        s.log_path.write_text("\n".join(lines) + "\n")
    return str(obj["record_id"])


def test_a_second_open_rechecks_nothing_it_passed(tmp_path: Path) -> None:
    first = _session(tmp_path)
    assert Session(tmp_path, "s").rechecked == 6  # the first open checks every record
    again = Session(tmp_path, "s")
    assert again.rechecked == 0 and len(again.records) == 6 and again.warnings == []
    assert (first.dir / verdicts.CACHE_NAME).exists()


def test_an_edited_line_is_rechecked_and_refused(tmp_path: Path) -> None:
    s = _session(tmp_path)
    Session(tmp_path, "s")
    forged = _forge_first_line(s)
    again = Session(tmp_path, "s")
    assert again.rechecked == 1 and len(again.records) == 5
    assert forged in again.warnings[0] and "not finished" in again.warnings[0]


def test_a_cache_row_written_behind_the_stores_back_is_not_trusted(tmp_path: Path) -> None:
    """Keys are HMACs with this machine's secret: a row made without it matches nothing."""
    s = _session(tmp_path)
    Session(tmp_path, "s")
    _forge_first_line(s)
    line = s.export_log().split(b"\n")[0]
    db = sqlite3.connect(s.dir / verdicts.CACHE_NAME)
    with db:
        for guess in (
            hashlib.sha256(line).digest(),
            hashlib.sha256(verdicts.checker_fingerprint() + line).digest(),
        ):
            db.execute("INSERT INTO passed (key) VALUES (?)", (guess,))
    db.close()
    assert len(Session(tmp_path, "s").records) == 5


def test_another_machines_cache_and_a_new_checker_recheck_everything(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _session(tmp_path)
    Session(tmp_path, "s")
    monkeypatch.setenv("SAFENET_CACHE_DIR", str(tmp_path / "other-machine"))
    assert Session(tmp_path, "s").rechecked == 6
    monkeypatch.setattr(verdicts, "checker_fingerprint", lambda: b"a changed reward machine")
    assert Session(tmp_path, "s").rechecked == 6
    assert Session(tmp_path, "s").rechecked == 0


def test_a_corrupt_cache_means_a_full_recheck_never_an_error(tmp_path: Path) -> None:
    s = _session(tmp_path)
    (s.dir / verdicts.CACHE_NAME).write_bytes(b"not a database" * 100)
    again = Session(tmp_path, "s")
    assert again.rechecked == 6 and len(again.records) == 6


def test_a_read_only_open_uses_the_cache_but_never_creates_it(tmp_path: Path) -> None:
    s = _session(tmp_path)
    reader = Session(tmp_path, "s", read_only=True)
    assert reader.rechecked == 6 and not (s.dir / verdicts.CACHE_NAME).exists()
    Session(tmp_path, "s")
    assert Session(tmp_path, "s", read_only=True).rechecked == 0
