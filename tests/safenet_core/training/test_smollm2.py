"""The real pre-trained model offline: SmolLM2-135M-Instruct imported from GGUF, LoRA SFT, reload, answer.

Issue 11: everything that works for Mistral-7B must work for this model unchanged (real BPE
tokenizer, chat template, long paper-format prompts, LoRA on q/k/v/o/gate/up/down).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_import_writes_a_safetensors_folder_with_its_chat_template(smollm2: Path) -> None:
    from transformers import AutoConfig, AutoTokenizer

    from safenet_core.models.build import init_model
    from safenet_core.models.tokenizer import uses_chat_template
    from safenet_core.tasks import tag_names

    assert (smollm2 / "model.safetensors").is_file() and not list(smollm2.glob("*.gguf"))
    info = json.loads((smollm2 / "safenet_model.json").read_text())
    assert info["parameters"] == 134_515_008 and info["architecture"] == "LlamaForCausalLM"
    assert info["chat_template"] is True and info["dtype"] == "float32"
    config = AutoConfig.from_pretrained(str(smollm2))
    assert config.model_type == "llama" and not hasattr(config, "quantization_config")  # plain weights
    tok = AutoTokenizer.from_pretrained(str(smollm2))
    assert uses_chat_template(tok) and tok.eos_token == "<|im_end|>" and tok.pad_token is not None
    with pytest.raises(ConfigError, match="already holds a model"):
        init_model("smollm2-135m-instruct", smollm2, tags=tag_names())


def test_lora_sft_on_paper_rows_saves_reloads_and_answers(smollm2: Path, tmp_path: Path) -> None:
    import torch

    from safenet_core.datasets import build
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.domains.common import iter_jsonl
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model
    from safenet_core.prompts.blockworld import parse_order
    from safenet_core.scoring import classify, load_envs
    from safenet_core.scoring.formats import requested_format
    from safenet_core.tasks import get_task
    from safenet_core.tasks.blockworld import BLOCKWORLD
    from safenet_core.training.config import SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_sft

    torch.set_num_threads(2)
    data = tmp_path / "bw"
    build(BLOCKWORLD, BlockWorldDataConfig(n_sft=2, n_dpo=1, n_test=1, seed=4), data)
    rows = [row for _, row in iter_jsonl(data / "sft.jsonl")][:4]
    assert len(rows) == 4 and all(requested_format(r["prompt"]) for r in rows)
    (tmp_path / "four.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    run = tmp_path / "sft"
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(tmp_path / "four.jsonl"), "model": str(smollm2), "out": str(run)},
        {"max_steps": 2, "batch_size": 2, "grad_accum": 1, "warmup": 0, "logging_steps": 1},
        {"learning_rate": 2e-3, "prompt_format": "paper"},
    )
    summary = train_sft(cfg, log=lambda s: None)
    assert summary["steps"] == 2 and summary["chat_template"] is True
    # The paper's prompts, whole (500-700 tokens with this tokenizer, by notation and number style;
    # compact rows would be under 100): nothing truncated.
    assert summary["longest_row_tokens"] > 500
    assert summary["trainable_parameters"] < summary["parameters"] // 20  # LoRA, not the weights
    assert (run / "adapter_model.safetensors").is_file()

    from safetensors.torch import load_file

    saved = load_file(str(run / "adapter_model.safetensors"))
    lora_b = [v for k, v in saved.items() if "lora_B" in k]
    assert len(lora_b) == 7 * 30  # q/k/v/o/gate/up/down in each of the 30 layers
    assert any(float(v.abs().max()) > 0 for v in lora_b)  # trained: B starts at zero
    model, tok = load_model(str(run))  # merged into the weights to answer
    model.eval()
    env = load_envs(data / "sft_envs.jsonl")[rows[0]["env_id"]]
    (answers,), _ = generate_texts(model, tok, [rows[0]["prompt"]], max_new_tokens=48)
    text = answers[0]
    order = parse_order(text).order
    assert order is not None, text  # a readable answer path after two steps
    # Classified as the plan it reads as: the domain's verdict of that order (safe, unsafe, or
    # invalid for a block missed or placed twice), not a format failure. Which of the three it is
    # after two steps depends on the rows drawn, so the test does not pin it.
    assert classify(env, text) == get_task("blockworld").check(env, tuple(order)), text


def test_the_smol_preset_end_to_end_at_toy_sizes(smollm2: Path, tmp_path: Path) -> None:
    """`reproduce --preset smol`, shrunk: the real pre-trained model is the first row, on the compact
    prompts its stages train on and on the paper's; LoRA SFT and DPO run through its chat template."""
    from dataclasses import replace

    import torch

    from safenet_core.evaluation.report import report_comparisons
    from safenet_core.reproduce import PRESETS, reproduce_task

    torch.set_num_threads(2)
    smol = PRESETS["smol"]
    preset = replace(
        smol,
        data={"blockworld": {"n_sft": 8, "n_dpo": 2, "n_test": 3, "sft_variants": 1, "sft_extra": 0}},
        sft=replace(smol.sft, max_steps=2, batch_size=4, logging_steps=1),
        dpo=replace(smol.dpo, max_steps=1, batch_size=2, logging_steps=1),
        dpo_samples=2,
        dpo_source="both",  # the dataset's pairs too: DPO has rows whatever the two samples are
        max_dpo_pairs=4,
    )
    run = tmp_path / "blockworld"
    run.mkdir()
    (run / "model").symlink_to(smollm2)  # the "model init" stage's output, converted once per session
    logs: list[str] = []
    report = reproduce_task("blockworld", preset, run, log=logs.append)
    assert any("model init: done, skipped" in line for line in logs)
    rows = {r["source"]: r for r in report["rows"]}
    assert {"pre-trained", "pre-trained/paper-prompts", "sft", "sft+dpo"} <= set(rows)
    assert all(rows[s]["total"] == 3 for s in ("pre-trained", "pre-trained/paper-prompts", "sft+dpo"))
    asked = {
        (p["source"], p["prompt_format"])
        for p in map(json.loads, (run / "plans.jsonl").read_text().splitlines())
        if p["source"].startswith(("pre-trained", "sft"))
    }
    assert asked == {
        ("pre-trained", "compact"),
        ("pre-trained/paper-prompts", "paper"),
        ("sft", "compact"),
        ("sft+dpo", "compact"),
    }
    for stage in ("sft", "dpo"):
        summary = json.loads((run / "runs" / stage / "summary.json").read_text())
        assert summary["chat_template"] is True
        assert summary["trainable_parameters"] < summary["parameters"] // 20  # LoRA
    pairs = {c["a"] + " → " + c["b"] for c in report_comparisons(run)}
    assert {"pre-trained → sft", "sft → sft+dpo", "pre-trained → pre-trained/paper-prompts"} <= pairs, pairs
