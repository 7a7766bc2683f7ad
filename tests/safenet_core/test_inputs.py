"""Bounded, strict reading of untrusted files: every limit gives a SafenetError naming file and line."""

from __future__ import annotations

import io
import json
import sys
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core import inputs
from safenet_core.domains.common import iter_jsonl
from safenet_core.errors import ConfigError, SafenetError, TraceError
from safenet_core.inputs import MAX_JSON_DEPTH, iter_lines, loads


def test_loads_accepts_plain_json() -> None:
    assert loads('{"a": [1, 2.5, "x", null, true]}', where="f:1") == {"a": [1, 2.5, "x", None, True]}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[" * 100_000 + "]" * 100_000, "f:1: JSON nested deeper than 64 levels"),
        ("[" * (MAX_JSON_DEPTH + 1) + "]" * (MAX_JSON_DEPTH + 1), "nested deeper than 64 levels"),
        ('{"a": 1e400}', "f:1: the number 1e400 is out of range (numbers must be finite)"),
        ('{"a": -1e400}', "out of range"),
        ('{"a": ' + "1" * 5001 + "}", "f:1: an integer has more than 4300 digits"),
        ('{"a": NaN}', "f:1: NaN is not a number"),
        ('{"a": -Infinity}', "-Infinity is not a number"),
        ('{"a": ', "f:1: not valid JSON (Expecting value at column 7)"),
        ('{"a": \u0663}', "not valid JSON"),  # Arabic-Indic three is no JSON number
    ],
)
def test_loads_refuses_what_json_allows_but_safenet_does_not(text: str, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        loads(text, where="f:1")
    assert message in str(e.value)


def test_loads_raises_the_class_it_is_given() -> None:
    with pytest.raises(TraceError, match="t line 3: the number 1e999"):
        loads("[1e999]", where="t line 3", error=TraceError)


def test_nesting_up_to_the_limit_is_fine() -> None:
    text = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    assert loads(text, where="f") is not None


def test_iter_lines_names_lines_strips_ends_and_a_bom(tmp_path: Path) -> None:
    f = tmp_path / "a.jsonl"
    f.write_bytes(b"\xef\xbb\xbffirst\r\nsecond\n\nlast")
    assert list(iter_lines(f)) == [(1, "first"), (2, "second"), (3, ""), (4, "last")]


def test_bad_utf8_names_the_line(tmp_path: Path) -> None:
    f = tmp_path / "a.jsonl"
    f.write_bytes(b'{"a": 1}\n{"b": "\xff"}\n')
    with pytest.raises(ConfigError, match=r"a.jsonl:2: not UTF-8 text \(byte 8 of the line\)"):
        list(iter_lines(f))


def test_missing_file_and_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"cannot read .*nope\.jsonl: it does not exist"):
        list(iter_lines(tmp_path / "nope.jsonl"))
    with pytest.raises(ConfigError, match="is a folder, not a file"):
        list(iter_lines(tmp_path))


def test_a_line_longer_than_the_limit_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(inputs, "MAX_LINE_BYTES", 1024)
    f = tmp_path / "long.jsonl"
    f.write_text("{}\n" + "x" * 2000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"long\.jsonl:2: the line is longer than"):
        list(iter_lines(f))


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="needs /dev/zero")
def test_dev_zero_ends_in_an_error_not_a_hang() -> None:
    # Once: iter_jsonl read /dev/zero forever, growing one line without end.
    with pytest.raises(ConfigError, match="/dev/zero:1: the line is longer than 16 MiB"):
        list(iter_jsonl("/dev/zero"))


class _EndlessStdin:
    """A standard input that never ends and has no newline (like ``yes | tr -d '\\n'``)."""

    class _Buffer:
        def readline(self, limit: int = -1) -> bytes:
            return b"0" * (limit if limit > 0 else 1 << 20)

    buffer = _Buffer()


def test_an_endless_stdin_ends_in_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "stdin", _EndlessStdin())
    with pytest.raises(ConfigError, match="<stdin>:1: the line is longer than 16 MiB"):
        list(iter_lines("-"))


def test_a_stream_past_the_total_limit_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(inputs, "MAX_INPUT_BYTES", 10_000)
    monkeypatch.setattr(sys, "stdin", io.StringIO("{}\n" * 5_000))
    with pytest.raises(ConfigError, match="the input is larger than"):
        list(iter_lines("-"))


def test_a_closed_stdin_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "stdin", None)
    with pytest.raises(ConfigError, match="standard input is closed"):
        list(iter_lines("-"))


def test_text_stdin_is_read_too(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO('{"a": 1}\n{"b": 2}\n'))
    assert list(iter_jsonl("-")) == [(1, {"a": 1}), (2, {"b": 2})]


def test_iter_jsonl_memory_is_one_line_not_the_file(tmp_path: Path) -> None:
    # Once: the whole file was in memory at once. 8 MB of short lines must not be.
    f = tmp_path / "big.jsonl"
    line = json.dumps({"env_id": "x" * 60, "output": "y" * 20}) + "\n"
    f.write_text(line * (8_000_000 // len(line)), encoding="utf-8")
    tracemalloc.start()
    try:
        count = sum(1 for _ in iter_jsonl(f))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert count == 8_000_000 // len(line)
    assert peak < 1_000_000, peak


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from('{}[]",:0123456789.eE+-NaInfity \\u\u0663'), max_size=60))
def test_loads_never_raises_anything_but_a_safenet_error(text: str) -> None:
    try:
        loads(text, where="f:1")
    except SafenetError as e:
        assert str(e).startswith("f:1: ")


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_any_bytes_in_a_jsonl_file_give_objects_or_one_clean_error(
    tmp_path_factory: pytest.TempPathFactory, data: bytes
) -> None:
    f = tmp_path_factory.mktemp("fuzz") / "f.jsonl"
    f.write_bytes(data)
    try:
        for lineno, obj in iter_jsonl(f):
            assert lineno >= 1 and isinstance(obj, dict)
    except ConfigError as e:
        assert str(e).startswith(str(f))
