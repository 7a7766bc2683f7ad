"""Sessions on disk: names, append + fsync, torn lines, resume, concurrency, agreement, SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from session_support import record

from safenet_core.annotation.sessions import Record, Session, validate_name
from safenet_core.errors import ConfigError


def _record(
    env_id: str = "bw-1", annotator: str = "alice", trajectory: tuple[str, ...] = ("A", "B")
) -> Record:
    return record(env_id=env_id, annotator=annotator, trajectory=trajectory)


@pytest.mark.parametrize("name", ["", "..", "../x", "/abs", "a/b", "a\\b", ".hidden", "x" * 65, "a..b", "é"])
def test_bad_names_are_refused(name: str) -> None:
    with pytest.raises(ConfigError, match="not allowed"):
        validate_name(name)


def test_good_names_pass() -> None:
    for name in ("round1", "bw-2024.06", "A_b-c"):
        assert validate_name(name) == name


def test_append_is_durable_and_reloads(tmp_path: Path) -> None:
    s = Session(tmp_path, "s1", check=False, store="jsonl")
    r = s.append(_record())
    assert json.loads(s.log_path.read_text())["record_id"] == r.record_id
    again = Session(tmp_path, "s1", check=False, store="jsonl")
    assert [x.record_id for x in again.records] == [r.record_id] and again.warnings == []
    meta = json.loads((tmp_path / "s1" / "session.json").read_text())
    assert meta["name"] == "s1" and "version" in meta


def test_missing_session_is_an_error_when_not_creating(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no session"):
        Session(tmp_path, "nope", create=False, store="jsonl")


def test_torn_last_line_is_reported_skipped_and_cut(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    a, b = s.append(_record()), s.append(_record(env_id="bw-2"))
    with s.log_path.open("ab") as f:
        f.write(b'{"record_id": "half", "kind": "gol')
    again = Session(tmp_path, "s", check=False, store="jsonl")
    assert [r.record_id for r in again.records] == [a.record_id, b.record_id]
    assert len(again.warnings) == 1 and "incomplete" in again.warnings[0] and ":3:" in again.warnings[0]
    assert (tmp_path / "s" / "records.jsonl.torn").read_bytes().startswith(b'{"record_id": "half"')
    c = again.append(_record(env_id="bw-3"))  # the next append starts on a clean line
    assert [r.record_id for r in Session(tmp_path, "s", check=False, store="jsonl").records] == [
        a.record_id,
        b.record_id,
        c.record_id,
    ]


def test_bad_middle_lines_are_skipped_with_a_warning(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.append(_record())
    with s.log_path.open("a") as f:
        f.write('{"not": "a record"}\n')
    s.append(_record())
    again = Session(tmp_path, "s", check=False, store="jsonl")
    assert len(again.records) == 2 and "line 2" not in again.warnings[0] and ":2:" in again.warnings[0]


def test_resume_position_per_annotator(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.set_current("alice", "bw-1")
    s.set_current("bob", "pp-2")
    again = Session(tmp_path, "s", check=False, store="jsonl")
    assert (
        again.current("alice") == "bw-1" and again.current("bob") == "pp-2" and again.current("eve") is None
    )


def test_many_threads_append_without_loss_or_interleaving(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    n_threads, per = 8, 25

    def work(k: int) -> None:
        for i in range(per):
            s.append(_record(env_id=f"bw-{k}-{i}", annotator=f"a{k}", trajectory=tuple("ABCDEFGHI") * 20))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    lines = s.log_path.read_text().splitlines()
    assert len(lines) == n_threads * per
    assert len({json.loads(line)["env_id"] for line in lines}) == n_threads * per
    assert Session(tmp_path, "s", check=False, store="jsonl").warnings == []


def test_agreement_between_annotators(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.append(_record(annotator="alice", trajectory=("A", "B")))
    s.append(_record(annotator="bob", trajectory=("A", "B")))
    s.append(_record(annotator="carol", trajectory=("B", "A")))
    s.append(_record(annotator="alice", trajectory=("B", "A")))  # same annotator: not a pair
    g = s.agreement("bw-1")
    assert g.annotators == ("alice", "bob", "carol") and g.records == 4
    assert (g.identical, g.pairs) == (2, 5) and g.rate == pytest.approx(0.4)
    assert s.agreement("bw-none").rate is None


# The UI's own code path: the controller's submit (re-check, record, append + fsync), then what the
# browser would be told. Only viser is left out.
_WRITER = textwrap.dedent(
    """
    import sys
    from workbench.catalog import demo_catalog
    from workbench.controller import AnnotationController
    from safenet_core.annotation.sessions import Session
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, Session(sys.argv[1], "crash", store="jsonl"), "alice")
    i = 0
    while True:
        ctl.set_annotator(f"a{i}")  # saving is idempotent per annotator: a new one each round
        ctl.open(catalog.ids()[i % len(catalog)])
        ctl.suggest()
        record = ctl.submit()
        assert ctl.last_written
        print(f"confirmed {i} {record.record_id}", flush=True)
        i += 1
    """
)


@pytest.mark.slow
def test_sigkill_mid_session_loses_no_confirmed_record(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(tmp_path)], stdout=subprocess.PIPE, text=True, bufsize=1
    )
    assert proc.stdout is not None
    confirmed: list[str] = []
    deadline = time.monotonic() + 60
    while len(confirmed) < 40 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("confirmed"):
            confirmed.append(line.split()[2])
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    # Read whatever else the writer had confirmed before the kill landed.
    confirmed += [line.split()[2] for line in proc.stdout.read().splitlines() if line.startswith("confirmed")]
    assert len(confirmed) >= 40
    restarted = Session(tmp_path, "crash", store="jsonl")
    ids = [r.record_id for r in restarted.records]
    assert ids[: len(confirmed)] == confirmed  # every confirmed record, in order, nothing before lost
    assert len(ids) <= len(confirmed) + 1  # at most the one being written when the kill landed
    assert all(w.startswith(str(restarted.log_path)) for w in restarted.warnings)
    # A torn tail, if the kill cut a write, was cut off: the log now ends on a newline.
    data = restarted.log_path.read_bytes()
    assert data.endswith(b"\n")


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("seconds", -5, r"`seconds` must be between 0 and"),
        ("seconds", 1e300, r"`seconds` must be between 0 and"),
        ("saved_at", 1e300, r"`saved_at` must be between 0 and"),
        ("saved_at", -1.0, r"`saved_at` must be between 0 and"),
        ("started_at", 1e300, r"`started_at` must be between 0 and"),
        ("record_id", "r" * (1 << 20), r"`record_id` must be 1 to 256 characters, got 1,048,576"),
        ("record_id", "", r"`record_id` must be 1 to 256 characters, got 0"),
        ("env_id", "e" * 257, r"`env_id` must be 1 to 256 characters"),
    ],
)
def test_record_from_json_holds_the_core_limits(key: str, value: object, message: str) -> None:
    obj = _record().to_json()
    assert Record.from_json(obj).saved_at == 2.0  # the record itself is within every limit
    obj[key] = value
    with pytest.raises(ConfigError, match=message):
        Record.from_json(obj)


def test_a_session_log_skips_a_record_past_the_limits(tmp_path: Path) -> None:
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.append(_record())
    bad = {**_record().to_json(), "seconds": -5}
    with s.log_path.open("a") as f:
        f.write(json.dumps(bad) + "\n")
    again = Session(tmp_path, "s", check=False, store="jsonl")
    assert len(again.records) == 1
    assert any("`seconds` must be between 0" in w for w in again.warnings)


def test_lines_the_fast_parser_refuses_are_read_as_json_reads_them(tmp_path: Path) -> None:
    """The log is read by pydantic's parser with ``json`` behind it: a line only ``json`` takes
    (a lone surrogate escape, nesting past 200) is kept with the same values, and a line neither
    takes is skipped with the same warning as before."""
    s = Session(tmp_path, "s", check=False, store="jsonl")
    s.append(_record())
    deep: object = "leaf"
    for _ in range(300):
        deep = [deep]
    lone = {**_record(env_id="bw-2").to_json(), "record_id": "lone", "note": "\ud800 half a pair"}
    nested = {**_record(env_id="bw-3").to_json(), "record_id": "deep"}
    nested["provenance"] = {"origin": "hand", "x": deep}
    with s.log_path.open("a") as f:
        f.write(json.dumps(lone) + "\n" + json.dumps(nested) + "\n")
    with s.log_path.open("ab") as f:
        f.write(b"\xef\xbb\xbf" + json.dumps(_record(env_id="bw-4").to_json()).encode() + b"\n")
        f.write(b'{"record_id": "x"}trailing\n')
        f.write(b'{"note": "\xff"}\n')
    again = Session(tmp_path, "s", check=False, store="jsonl")
    by_id = {r.record_id: r for r in again.records}
    assert by_id["lone"].note == "\ud800 half a pair"
    assert by_id["deep"].provenance == nested["provenance"]
    assert len(by_id) == 3
    assert [w.split(": ", 1)[0].rsplit(":", 1)[1] for w in again.warnings] == ["4", "5", "6"]
    assert "skipped a bad record (Unexpected UTF-8 BOM" in again.warnings[0]
    assert "Extra data" in again.warnings[1] and "can't decode byte 0xff" in again.warnings[2]
