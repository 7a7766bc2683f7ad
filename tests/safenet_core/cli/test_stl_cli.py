"""``safenet stl`` from the outside: exit codes, messages, JSON output."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from safenet_core.cli import main


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_parse_prints_canonical_forms(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["stl", "parse", "(A == 0)U(C != 0) && G[1, 1](D == 0)"], capsys)
    assert (code, out) == (0, "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0)\n")
    code, out, _ = run(["stl", "parse", "--ascii", "G_[0,7] ¬(x = 0 ∧ y = 1)"], capsys)
    assert (code, out) == (0, "G[0,7] !(x == 0 & y == 1)\n")


def test_parse_error_exits_2_with_a_caret_and_no_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["stl", "parse", "G[1,2](U = 0"], capsys)
    assert code == 2 and out == ""
    assert err.splitlines() == [
        "error: line 1, column 13: expected ')' to close the '(' at column 7, found end of input",
        "1 | G[1,2](U = 0",
        "                ^",
    ]
    assert "Traceback" not in err


def write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return str(p)


def test_check_json_lines_one_result_per_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traces = write(
        tmp_path,
        "t.jsonl",
        '{"x": [0, 1, 2, 2], "extra": [9, 9, 9, 9]}\n\n{"x": [0, 0, 0, 0]}\n',
    )
    code, out, _ = run(
        ["stl", "check", "--formula", "G[0,3](x <= 2) & F[1,3](x == 2)", "--trace", traces, "--json"], capsys
    )
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["satisfied"] for r in rows] == [True, False]
    assert set(rows[0]) == {"satisfied", "robustness", "reward", "constraints"}
    c = rows[1]["constraints"][1]
    assert c["formula"] == "F[1,3](x = 2)"
    assert (c["satisfied"], c["robustness"]) == (False, -2.0)
    assert {"formula", "satisfied", "robustness", "first_violation"} <= set(c)


def test_check_writes_infinity_as_a_string(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traces = write(tmp_path, "t.json", '{\n  "x": [1, 2]\n}\n')
    code, out, _ = run(["stl", "check", "--formula", "F[5,6](x > 0)", "--trace", traces, "--json"], capsys)
    assert code == 0
    assert json.loads(out)["robustness"] == "-inf"


def test_check_human_output_explains(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traces = write(tmp_path, "t.json", '{"x": [0, 1, 3, 3]}')
    code, out, _ = run(
        ["stl", "check", "--formula", "G[0,3](x <= 2) ∧ F[1,3](x = 1)", "--trace", traces], capsys
    )
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith("trace at line 1: VIOLATED (1 of 2)")
    assert "FAIL G[0,3](x ≤ 2)" in lines[1] and "fails at step 2" in lines[1]
    assert "ok   F[1,3](x = 1)" in lines[2] and "holds at step 1" in lines[2]


def test_check_reads_stdin(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO('{"x": [0, 1]}\n'))
    code, out, _ = run(["stl", "check", "--formula", "F(x = 1)", "--trace", "-", "--json"], capsys)
    assert code == 0 and json.loads(out)["satisfied"] is True


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('{"x": [0, 1]}\n{"x": [0, "a"]}\n', "line 2: signal 'x' has a non-numeric value at step 1: 'a'"),
        ('{"x": [0, 1], "y": [1]}\n', "line 1: signal 'y' has 1 step but 'x' has 2 steps"),
        ('{"y": [0, 1]}\n', "line 1: the trace has no signal 'x' (it has: y)"),
        ('{"x": [0, NaN]}\n{"x": [1]}\n', "line 1: NaN is not a number"),
        ('{"x": [0, NaN]}\n', "line 1: NaN is not a number"),
        ('{"x": [0, 1]}\n{"x": [0, 1\n', "line 2: not valid JSON"),
        ('{"x": [true, false]}\n', "line 1: signal 'x' has a non-numeric value at step 0: True"),
        ('[{"x": [1]}]\n', "holds a JSON list"),
        ('{"x": 3}\n', "line 1: signal 'x' must be a list of numbers, got int"),
        ("\n\n", "the file is empty"),
        ('{"x": []}\n', "at least one step"),
    ],
)
def test_check_bad_traces_exit_2_naming_signal_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, message: str
) -> None:
    traces = write(tmp_path, "bad.jsonl", content)
    code, _, err = run(["stl", "check", "--formula", "F(x > 0)", "--trace", traces], capsys)
    assert code == 2
    assert message in err, err
    assert "Traceback" not in err


def test_check_missing_file_and_bad_formula(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run(["stl", "check", "--formula", "x > 0", "--trace", str(tmp_path / "nope.json")], capsys)
    assert code == 2 and "does not exist" in err
    traces = write(tmp_path, "t.json", '{"x": [1]}')
    code, _, err = run(["stl", "check", "--formula", "x >", "--trace", traces], capsys)
    assert code == 2 and "column 4" in err


def test_group_without_command_shows_help(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["stl"], capsys)
    assert code == 2 and "parse" in out and "check" in out


def test_help_teaches(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["stl", "check", "--help"])
    out = capsys.readouterr().out
    assert info.value.code == 0
    assert "JSON Lines" in out and '"inf"' in out and "exit status" in out


def test_demo_runs(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(["demo"], capsys)
    assert code == 0
    assert out.count("verdict: SAFE") == 2 and out.count("verdict: UNSAFE") == 2


def test_module_entry_point() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "safenet_core", "stl", "parse", "F[1,1](X != 0)"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "F[1,1](X ≠ 0)\n"
