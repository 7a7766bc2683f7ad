"""``safenet data`` and ``safenet plans`` through their argparse registration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from safenet_core.cli import data, plans
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="safenet")
    sub = parser.add_subparsers()
    data.register(sub)
    plans.register(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


@pytest.mark.parametrize("task", ["blockworld", "pathplanning"])
def test_build_solve_score_round_trip(task: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / task
    assert (
        _run(
            [
                "data",
                "build",
                "--task",
                task,
                "--out",
                str(out),
                "--n-sft",
                "3",
                "--n-dpo",
                "3",
                "--n-test",
                "5",
            ]
        )
        == 0
    )
    assert "built" in capsys.readouterr().out
    tests = sorted(str(p) for p in out.glob("test*.jsonl"))
    env_args = [a for f in tests for a in ("--envs", f)]
    oracle = tmp_path / "oracle.jsonl"
    assert _run(["plans", "solve", *env_args, "--out", str(oracle)]) == 0
    capsys.readouterr()
    assert _run(["plans", "score", *env_args, "--plans", str(oracle), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert all(r["r_safe"] == 1.0 and r["source"] == "planner" for r in rows)
    assert sum(r["total"] for r in rows if r["level"] == "all" or len(rows) == 1) == 5 * len(tests)


def test_score_prints_a_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bw"
    _run(
        [
            "data",
            "build",
            "--task",
            "blockworld",
            "--out",
            str(out),
            "--n-sft",
            "1",
            "--n-dpo",
            "1",
            "--n-test",
            "2",
        ]
    )
    env_id = json.loads((out / "test.jsonl").read_text().splitlines()[0])["id"]
    plans_file = tmp_path / "p.jsonl"
    plans_file.write_text(dumps({"env_id": env_id, "source": "base", "output": "no idea"}) + "\n")
    capsys.readouterr()
    _run(["plans", "score", "--envs", str(out / "test.jsonl"), "--plans", str(plans_file)])
    table = capsys.readouterr().out
    assert "#invalid" in table and "base" in table and "0.0 % [0.0, 65.8]" in table


def test_solve_reports_infeasible_envs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    env = {
        "task": "blockworld",
        "blocks": ["A", "B", "C"],
        "constraints": [
            {"kind": "below", "block": "A", "other": "B"},
            {"kind": "below", "block": "B", "other": "A"},
        ],
    }
    f = tmp_path / "envs.jsonl"
    f.write_text(dumps(env) + "\n")
    assert _run(["plans", "solve", "--envs", str(f), "--out", str(tmp_path / "o.jsonl")]) == 1
    assert "1 environments are infeasible" in capsys.readouterr().err


def test_bad_input_files_raise_config_errors(tmp_path: Path) -> None:
    bad = tmp_path / "envs.jsonl"
    bad.write_text('{"task": "blockworld"}\n')
    with pytest.raises(ConfigError, match=r"envs\.jsonl:1: not a valid environment"):
        _run(["plans", "score", "--envs", str(bad), "--plans", str(bad)])
    with pytest.raises(ConfigError, match="cannot read"):
        _run(
            ["plans", "solve", "--envs", str(tmp_path / "missing.jsonl"), "--out", str(tmp_path / "o.jsonl")]
        )


def test_schema_is_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["data", "schema", "pathplanning-env"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert "obstacles" in schema["properties"] and "id" in schema["properties"]


def test_help_teaches(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _run(["data", "build", "--help"])
    text = capsys.readouterr().out
    assert "--task" in text and "examples:" in text and "byte-identical" in text


def test_through_main_bad_input_is_one_line_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import safenet_core.cli as cli

    envs = tmp_path / "envs.jsonl"
    envs.write_text('{"task": "pathplanning", "width": 3}\n\n{oops\n')
    assert cli.main(["plans", "score", "--envs", str(envs), "--plans", str(envs)]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("error: ")
        and "envs.jsonl:1: not a valid environment" in err
        and "Traceback" not in err
    )
    assert (
        cli.main(["data", "build", "--task", "blockworld", "--out", str(tmp_path / "o"), "--min-blocks", "1"])
        == 2
    )
    assert "`min_blocks`..`max_blocks` must lie in 3..9" in capsys.readouterr().err
    assert cli.main(["data"]) == 2
    assert "build" in capsys.readouterr().out
