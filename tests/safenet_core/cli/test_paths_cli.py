"""Bad paths, numbers and bytes in value options: ``error: …`` naming the option, exit 2 (issue 29 item 7).

Each case was a traceback found by ``bench/probe_cli.py``: a 300-character name (ENAMETOOLONG,
raised even by ``Path.exists()``), an output folder that is a file, lies under a file or is
``/proc/self``, ``evaluate`` without matplotlib (said only after the work), training numbers
such as 10⁴⁰⁰, ``nan`` and ``-1``, and an argument that is not UTF-8.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

from safenet_core.cli import main
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError
from safenet_core.prompts.blockworld import EXAMPLE_ENV as BW_ENV

LONG = "a" * 300


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as e:
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def assert_clean(code: int, err: str, needle: str) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert needle in err, err


@pytest.fixture
def envs(tmp_path: Path) -> str:
    p = tmp_path / "envs.jsonl"
    p.write_text(dumps(BW_ENV.model_dump(mode="json")) + "\n")
    return str(p)


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["stl", "check", "--formula", "x = 0", "--trace", "{long}"], "--trace"),
        (["plans", "score", "--envs", "{long}", "--plans", "{envs}"], "--envs"),
        (["plans", "compare", "--envs", "{long}", "--plans", "{envs}"], "--envs"),
        (["plans", "solve", "--envs", "{long}", "--out", "{tmp}/o.jsonl"], "--envs"),
        (["session", "list", "--sessions-dir", "{long}"], "--sessions-dir"),
        (["session", "export", "--session", "s", "--out", "{long}"], "--out"),
        (["data", "build", "--task", "blockworld", "--out", "{long}"], "--out"),
        (["model", "init", "--out", "{long}"], "--out"),
        (["model", "import", "--gguf", "{long}", "--out", "{tmp}/m"], "--gguf"),
        (["evaluate", "--envs", "{long}", "--out", "{tmp}/e"], "--envs"),
        (["evaluate", "--envs", "{envs}", "--out", "{long}"], "--out"),
        (["evaluate", "--model", "{long}", "--envs", "{envs}", "--out", "{tmp}/e"], "--model"),
        (["reproduce", "--task", "blockworld", "--out", "{long}"], "--out"),
        (["train", "sft", "--data", "{long}", "--model", "m", "--out", "{tmp}/r"], "--data"),
        (["workbench", "--sessions-dir", "{long}"], "--sessions-dir"),
    ],
)
def test_a_name_too_long_is_refused_by_its_option(
    argv: list[str], flag: str, tmp_path: Path, envs: str, capsys: pytest.CaptureFixture[str]
) -> None:
    long = str(tmp_path / LONG)
    filled = [a.format(long=long, envs=envs, tmp=tmp_path) for a in argv]
    code, _, err = run(filled, capsys)
    assert_clean(code, err, f"argument {flag}: the name 'aaaaaaaaaaaaaaaaaaaaaaaa…' in the path is 300 bytes")
    assert not any(p.name == LONG for p in tmp_path.iterdir())


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda t: _file(t), "exists and is not a folder"),
        (lambda t: _file(t) + "/sub", "lies under a file, not a folder"),
        (lambda t: "/proc/self", "cannot write into `--out` folder /proc/self"),
    ],
)
@pytest.mark.parametrize("command", ["evaluate", "session export", "data build", "reproduce", "train"])
def test_an_output_folder_that_cannot_be_one_is_refused_before_any_work(
    make: Any,
    needle: str,
    command: str,
    tmp_path: Path,
    envs: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    if not Path("/proc/self").is_dir() and "proc" in needle:
        pytest.skip("no /proc here")
    out = make(tmp_path)
    argv = {
        "evaluate": ["evaluate", "--envs", envs, "--no-baselines", "--model", str(tmp_path)],
        "session export": ["session", "export", "--session", "s", "--sessions-dir", str(tmp_path / "ss")],
        "data build": [
            "data",
            "build",
            "--task",
            "blockworld",
            "--n-sft",
            "1",
            "--n-dpo",
            "1",
            "--n-test",
            "1",
        ],
        "reproduce": ["reproduce", "--task", "blockworld", "--preset", "micro"],
        "train": ["train", "sft", "--data", envs, "--model", str(tmp_path / "no-model")],
    }[command]
    if command == "session export":
        from safenet_core.annotation.sessions import Session

        Session(tmp_path / "ss", "s")
    code, _, err = run([*argv, "--out", out], capsys)
    assert_clean(code, err, needle)


def _file(tmp_path: Path) -> str:
    p = tmp_path / "a-file"
    p.write_text("x\n")
    return str(p)


def test_evaluate_names_its_missing_extra_before_running(
    tmp_path: Path, envs: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name, *a)
    )
    out = tmp_path / "eval"
    code, _, err = run(["evaluate", "--envs", envs, "--out", str(out)], capsys)
    assert_clean(code, err, "matplotlib not installed")
    assert "pip install 'safenet[train]'" in err
    assert not out.exists()  # nothing ran: no plans.jsonl written first


def test_an_argument_that_is_not_utf8_is_refused_by_name(
    tmp_path: Path, envs: str, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = str(tmp_path / "out-\udcff")  # how Python hands over the byte 0xff of a file name
    for argv in (
        ["plans", "solve", "--envs", envs, "--out", bad],
        ["plans", "solve", "--envs", envs, f"--out={bad}"],
    ):
        code, _, err = run(argv, capsys)
        assert_clean(code, err, "argument --out: not UTF-8 text")
    code, _, err = run(
        ["plans", "solve", "--envs", envs, "--out", str(tmp_path / "o"), "--source", "\udcff"], capsys
    )
    assert_clean(code, err, "argument --source: not UTF-8 text")
    assert list(tmp_path.iterdir()) == [Path(envs)]


def test_the_last_safety_net_names_the_file_and_reason(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import safenet_core.cli.stl as stl

    def broken(args: Any) -> int:
        raise PermissionError(13, "Permission denied", "/some/file")

    monkeypatch.setattr(stl, "_run_parse", broken)
    code, _, err = run(["stl", "parse", "x = 0"], capsys)
    assert_clean(code, err, "error: cannot use /some/file: Permission denied")


@pytest.mark.parametrize(
    ("flag", "value", "needle"),
    [
        ("--batch-size", "1" + "0" * 400, "argument --batch-size: expected an integer in ASCII digits"),
        ("--learning-rate", "nan", "argument --learning-rate: must be a finite number, got 'nan'"),
        ("--warmup", "inf", "argument --warmup: must be a finite number, got 'inf'"),
        ("--lora-dropout", "1.5", "`lora_dropout` must be in [0, 1), got 1.5"),
        ("--seed", "-1", "`seed` must be >= 0, got -1"),
        ("--lora-targets", "", "`lora_targets` must name modules"),
        ("--lora-targets", "0", "`lora_targets` must name modules (e.g. q_proj,k_proj), got '0'"),
    ],
)
@pytest.mark.parametrize("kind", ["sft", "dpo", "grpo"])
def test_training_numbers_are_checked_before_the_model_loads(
    kind: str, flag: str, value: str, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        "train",
        kind,
        "--data",
        "d.jsonl",
        "--model",
        "m",
        "--out",
        str(tmp_path / "r"),
        f"{flag}={value}",
    ]
    code, _, err = run(argv, capsys)
    assert_clean(code, err, needle)
    assert not (tmp_path / "r").exists()


def test_a_config_file_is_held_to_the_same_ranges() -> None:
    from safenet_core.training.config import SFTRunConfig, resolve_config

    base = {"data": "d", "model": "m", "out": "o"}
    for values, needle in (
        ({"batch_size": 10**400}, "`batch_size` is out of range"),
        ({"learning_rate": float("nan")}, "`learning_rate` must be a finite number"),
        ({"seed": -1}, "`seed` must be >= 0"),
    ):
        with pytest.raises(ConfigError, match=needle.replace("(", r"\(")):
            resolve_config(SFTRunConfig, base, values)
