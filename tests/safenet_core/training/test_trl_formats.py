"""Datasets written by `safenet data build` pass TRL's own preparation (format checks and tokenization)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config

pytestmark = pytest.mark.train


@pytest.mark.parametrize("fixture", ["bw_raw", "pp_raw", "bw_compact"])
def test_sft_and_dpo_files_prepare_in_trl(
    fixture: str, micro_model: Path, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    from trl.data_utils import is_conversational

    from safenet_core.training.trainers import build_trainer

    data: Path = request.getfixturevalue(fixture)
    for kind, cls, columns in (
        ("sft", SFTRunConfig, {"input_ids", "labels"}),
        ("dpo", DPORunConfig, {"prompt_ids", "chosen_ids", "rejected_ids"}),
    ):
        first = json.loads((data / f"{kind}.jsonl").read_text().splitlines()[0])
        assert not is_conversational(first)
        cfg = resolve_config(
            cls,
            {"data": str(data / f"{kind}.jsonl"), "model": str(micro_model), "out": str(tmp_path / kind)},
            {"max_length": 4096},
        )
        trainer, tok, info = build_trainer(cfg, kind, log=lambda s: None)
        ds = trainer.train_dataset
        assert len(ds) == info["rows"]
        names = set(ds.column_names)
        assert columns <= names, names
        ids = ds[0]["input_ids"] if kind == "sft" else ds[0]["prompt_ids"] + ds[0]["chosen_ids"]
        assert tok.unk_token_id not in ids  # the task vocabulary covers the paper's prompts
        if kind == "sft":
            labels = ds[0]["labels"]
            assert ids[-1] == tok.eos_token_id and labels[-1] == tok.eos_token_id
            assert labels[0] == -100  # loss on the completion only


def test_conversational_rows_use_the_chat_template(micro_model: Path, tmp_path: Path) -> None:
    from trl.data_utils import is_conversational

    from safenet_core.datasets import build
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.tasks.blockworld import BLOCKWORLD
    from safenet_core.training.trainers import build_trainer

    build(BLOCKWORLD, BlockWorldDataConfig(n_sft=3, n_dpo=3, n_test=3, chat=True), tmp_path / "chat")
    row = json.loads((tmp_path / "chat" / "sft.jsonl").read_text().splitlines()[0])
    assert is_conversational(row)
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(tmp_path / "chat" / "sft.jsonl"), "model": str(micro_model), "out": str(tmp_path / "o")},
        # The paper's conversations as they are (auto would convert them to compact strings).
        {"max_length": 4096, "prompt_format": "paper"},
    )
    trainer, tok, _ = build_trainer(cfg, "sft", log=lambda s: None)
    ids = trainer.train_dataset[0]["input_ids"]
    assert tok.convert_tokens_to_ids("<|assistant|>") in ids
