"""The model, train, evaluate and reproduce commands: parsers, help text and errors."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from safenet_core.cli import evaluate, model, reproduce, train
from safenet_core.errors import ConfigError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="safenet")
    sub = p.add_subparsers()
    for mod in (model, train, evaluate, reproduce):
        mod.register(sub)
    return p


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["model", "init"], "tokenizer built from the"),
        (["train", "sft"], "LoRA rank 16"),
        (["train", "dpo"], "learning rate 8e-8"),
        (["train", "shield-sft"], "sampled with the runtime STL shield"),
        (["train", "shield-sft"], "safenet evaluate --model runs/bw-sft --model runs/bw-shield-sft"),
        (["evaluate"], "best-of-k"),
        (["reproduce"], "resumes"),
    ],
)
def test_help_teaches(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        _parser().parse_args([*argv, "--help"])
    assert e.value.code == 0
    assert needle in " ".join(capsys.readouterr().out.split())


def test_train_flags_and_config_file_resolve(tmp_path: Path) -> None:
    cfg_file = tmp_path / "c.json"
    cfg_file.write_text(json.dumps({"epochs": 2, "lora_r": 4, "data": "d.jsonl"}))
    args = _parser().parse_args(
        [
            "train",
            "dpo",
            "--config",
            str(cfg_file),
            "--model",
            "m",
            "--out",
            "o",
            "--lora-r",
            "8",
            "--beta",
            "0.1",
        ]
    )
    resolved = train._resolve(args, train.DPORunConfig)
    assert (resolved.epochs, resolved.lora_r, resolved.beta, resolved.data) == (2.0, 8, 0.1, "d.jsonl")
    assert resolved.learning_rate == 8e-8


def test_train_without_data_is_an_error() -> None:
    args = _parser().parse_args(["train", "sft", "--model", "m", "--out", "o"])
    with pytest.raises(ConfigError, match="`--data` is required"):
        args.func(args)


def test_evaluate_checks_labels_and_lora_ranks(tmp_path: Path) -> None:
    args = _parser().parse_args(
        [
            "evaluate",
            "--model",
            "a",
            "--label",
            "x",
            "--label",
            "y",
            "--envs",
            "e.jsonl",
            "--out",
            str(tmp_path),
        ]
    )
    with pytest.raises(ConfigError, match="one `--label` per `--model`"):
        args.func(args)
    args = _parser().parse_args(["reproduce", "--task", "all", "--out", str(tmp_path), "--lora-ranks", "4,x"])
    with pytest.raises(ConfigError, match="`--lora-ranks`"):
        args.func(args)


def test_evaluate_baselines_only(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    from safenet_core.datasets import build
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.tasks.blockworld import BLOCKWORLD

    build(BLOCKWORLD, BlockWorldDataConfig(n_sft=2, n_dpo=2, n_test=5), tmp_path / "d")
    args = _parser().parse_args(
        ["evaluate", "--envs", str(tmp_path / "d" / "test.jsonl"), "--out", str(tmp_path / "e")]
    )
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "planner" in out and "100.0 % [" in out  # R_safe with its 95 % interval
    rows = (tmp_path / "e" / "plans.jsonl").read_text().splitlines()
    assert len(rows) == 10


def test_reproduce_takes_a_list_of_tasks_and_names_a_wrong_one(capsys: pytest.CaptureFixture[str]) -> None:
    """`all` now includes multi-robot; the paper's two tasks are asked for by name."""
    args = _parser().parse_args(["reproduce", "--task", "blockworld,pathplanning", "--out", "o"])
    assert args.task == "blockworld,pathplanning"
    for bad, needle in (("blockworld,chess", "'chess' is not a task"), ("blockworld,,", "empty task name")):
        with pytest.raises(SystemExit):
            _parser().parse_args(["reproduce", "--task", bad, "--out", "o"])
        assert needle in capsys.readouterr().err


def test_reproduce_runs_the_listed_tasks_only(tmp_path: Path) -> None:
    from safenet_core.reproduce import reproduce as run

    with pytest.raises(ConfigError, match=r"must be one of .* got 'chess'"):
        run("blockworld,chess", "micro", tmp_path)
    assert not (tmp_path / "blockworld").exists()  # refused before any work
