"""``safenet session import`` and ``migrate``: a records.jsonl into a session (each record
re-checked), a JSON Lines session into SQLite; ``session list`` names each session's store."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from session_support import checked_record

from safenet_core.annotation.sessions import Session
from safenet_core.cli import main
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import entry_from_env


def _export(tmp_path: Path, n: int = 3) -> tuple[Path, Session]:
    task = get_task("pathplanning")
    rng = np.random.default_rng(11)
    s = Session(tmp_path / "a", "site-a", store="jsonl")  # a session from before SQLite
    for _ in range(n):
        s.append(checked_record(entry_from_env(task.generate(rng, task.levels[0]))))
    out = tmp_path / "site-a.jsonl"
    out.write_bytes(s.export_log())
    return out, s


def test_import_rechecks_every_record_and_refuses_what_the_rules_refuse(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    file, source = _export(tmp_path)
    lines = file.read_text().splitlines()
    forged = json.loads(lines[0])
    forged["record_id"] = "forged"
    forged["trajectory"] = forged["trajectory"][:1]  # incomplete, yet still called a golden
    file.write_text("\n".join([*lines, lines[1], json.dumps(forged)]) + "\n")
    where = ["--sessions-dir", str(tmp_path / "s")]
    args = ["session", "import", "--session", "merged", "--file", str(file), *where]
    assert main([*args, "--store", "sqlite"]) == 0
    out = capsys.readouterr().out
    assert "imported 3 of 5 records into session 'merged' (sqlite); 2 refused" in out
    assert "entry 4" in out and "entry 5 (record forged)" in out
    merged = Session(tmp_path / "s", "merged")
    assert merged.store == "sqlite"
    assert [r.record_id for r in merged.records] == [r.record_id for r in source.records]
    assert all(r.provenance.get("verified", False) is False for r in merged.records if r.provenance)
    # Imported again: every record is already there, nothing is written.
    assert main(args) == 0
    assert "imported 0 of 5 records" in capsys.readouterr().out
    assert len(Session(tmp_path / "s", "merged").log) == 3


def test_a_malformed_file_imports_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    file, _ = _export(tmp_path, 2)
    file.write_text(file.read_text() + '{"record_id": 7}\n')
    args = ["session", "import", "--session", "m", "--file", str(file), "--sessions-dir", str(tmp_path / "s")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "site-a.jsonl:3: a record lacks kind" in err and "(nothing was imported)" in err
    assert not (tmp_path / "s" / "m").exists()


def test_migrate_then_list(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, source = _export(tmp_path)
    root = str(tmp_path / "a")
    assert main(["session", "migrate", "--session", "site-a", "--sessions-dir", root]) == 0
    out = capsys.readouterr().out
    assert "moved into records.sqlite (3 lines)" in out and "3 records in" in out
    assert main(["session", "migrate", "--session", "site-a", "--sessions-dir", root]) == 0
    assert "already in SQLite" in capsys.readouterr().out
    assert main(["session", "list", "--sessions-dir", root]) == 0
    assert "site-a: 3 records (3 golden, 0 negative; 0 retracted" in capsys.readouterr().out
    assert Session(tmp_path / "a", "site-a").records == source.records
    assert main(["session", "migrate", "--session", "nope", "--sessions-dir", root]) == 2
    assert "error: no session 'nope'" in capsys.readouterr().err


def test_import_list_and_export_a_postgresql_session(
    tmp_path: Path, pg_url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    file, source = _export(tmp_path)
    where = ["--sessions-dir", str(tmp_path / "s"), "--store", pg_url]
    assert main(["session", "import", "--session", "team", "--file", str(file), *where]) == 0
    assert "imported 3 of 3 records into session 'team' (postgresql)" in capsys.readouterr().out
    assert main(["session", "list", *where]) == 0
    assert "team: 3 records (3 golden, 0 negative; 0 retracted" in capsys.readouterr().out
    out = tmp_path / "x"
    assert main(["session", "export", "--session", "team", "--out", str(out), *where]) == 0
    assert (out / "records.jsonl").read_bytes() == file.read_bytes()
    assert (out / "pathplanning" / "sft.jsonl").stat().st_size > 0
    assert [r.record_id for r in Session(tmp_path / "elsewhere", "team", store=pg_url).records] == [
        r.record_id for r in source.records
    ]
