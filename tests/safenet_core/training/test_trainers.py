"""SFT and DPO on a micro model: the loss falls, weights move, the DPO reference stays put, runs resume."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from safenet_core.errors import ConfigError
from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config

pytestmark = pytest.mark.train

FAST = {"batch_size": 4, "grad_accum": 1, "logging_steps": 1, "warmup": 0, "prompt_format": "compact"}


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _losses(run: Path) -> list[float]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [r["loss"] for r in rows if "loss" in r]


@pytest.fixture(scope="module")
def sft_run(micro_base: Path, bw_compact: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from safenet_core.training.trainers import train_sft

    tmp = tmp_path_factory.mktemp("runs")
    # Four rows, one batch: every step sees the same examples, so the loss must fall.
    data = tmp / "sft4.jsonl"
    data.write_text("".join((bw_compact / "sft.jsonl").read_text().splitlines(keepends=True)[:4]))
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(data), "model": str(micro_base), "out": str(tmp / "sft")},
        {**FAST, "max_steps": 15, "learning_rate": 2e-2, "lora_r": 8},
    )
    train_sft(cfg, log=lambda s: None)
    return tmp / "sft"


def test_full_fine_tuning_lowers_the_loss(micro_base: Path) -> None:
    losses = _losses(micro_base)
    assert sum(losses[-3:]) / 3 < sum(losses[:3]) / 3 - 1.0
    assert not (micro_base / "adapter_config.json").exists()
    assert "library_name: transformers" in (micro_base / "README.md").read_text()


def test_sft_lowers_the_loss_and_trains_only_the_adapter(sft_run: Path, micro_base: Path) -> None:
    from safetensors.torch import load_file

    losses = _losses(sft_run)
    assert len(losses) == 15
    assert sum(losses[-3:]) / 3 < sum(losses[:3]) / 3 - 0.1
    weights = load_file(str(sft_run / "adapter_model.safetensors"))
    lora_b = [v for k, v in weights.items() if "lora_B" in k]
    assert lora_b and all(float(v.abs().max()) > 0 for v in lora_b)  # B starts at zero
    cfg = json.loads((sft_run / "adapter_config.json").read_text())
    assert cfg["base_model_name_or_path"] == str(micro_base.resolve())
    assert set(cfg["target_modules"]) == {
        "q_proj",
        "k_proj",
        "v_proj",
        "o_proj",
        "gate_proj",
        "up_proj",
        "down_proj",
    }


def test_an_adapter_loaded_to_answer_is_merged_and_computes_what_the_adapter_does(sft_run: Path) -> None:
    import torch
    from peft import PeftModel

    from safenet_core.models.load import load_model

    merged, tok = load_model(str(sft_run))
    adapter, _ = load_model(str(sft_run), trainable=True)
    assert not isinstance(merged, PeftModel) and isinstance(adapter, PeftModel)
    assert not any("lora" in name for name, _ in merged.named_parameters())
    ids = tok("<bag>A;B;C;</bag>", return_tensors="pt")["input_ids"]
    with torch.inference_mode():
        got, want = merged(input_ids=ids).logits, adapter.eval()(input_ids=ids).logits
    base, _ = load_model(json.loads((sft_run / "adapter_config.json").read_text())["base_model_name_or_path"])
    with torch.inference_mode():
        before = base(input_ids=ids).logits
    assert float((want - before).abs().max()) > 1e-3  # the adapter changes the answer …
    assert torch.allclose(got, want, atol=1e-4)  # … and the merged weights change it the same way


def test_run_folder_contents(sft_run: Path) -> None:
    for name in ("run_config.json", "data_manifest.json", "metrics.jsonl", "README.md", "summary.json"):
        assert (sft_run / name).is_file(), name
    assert not (sft_run / "checkpoints").exists()
    card = (sft_run / "README.md").read_text()
    assert card.startswith("---\nbase_model: ") and "library_name: peft" in card and "datasets:" in card
    manifest = json.loads((sft_run / "data_manifest.json").read_text())
    assert manifest["sha256"] == _sha(sft_run.parent / "sft4.jsonl") and manifest["rows"] == 4
    summary = json.loads((sft_run / "summary.json").read_text())
    assert summary["steps"] == 15 and summary["train_tokens"] > 0
    assert 0 < summary["trainable_parameters"] < summary["parameters"]


def test_dpo_moves_the_adapter_and_keeps_the_sft_reference(
    sft_run: Path, bw_compact: Path, tmp_path: Path
) -> None:
    import torch

    from safenet_core.training.trainers import build_trainer

    cfg = resolve_config(
        DPORunConfig,
        {"data": str(bw_compact / "dpo.jsonl"), "model": str(sft_run), "out": str(tmp_path / "dpo")},
        {**FAST, "max_steps": 3, "learning_rate": 1e-2},
    )
    trainer, _, _ = build_trainer(cfg, "dpo", log=lambda s: None)
    assert trainer.ref_model is None  # the reference lives in the same model, as an adapter copy

    def adapter(name: str) -> dict[str, Any]:
        return {
            k.replace(f".{name}.", "."): v.detach().clone()
            for k, v in trainer.model.named_parameters()
            if f".{name}." in k
        }

    default0, ref0 = adapter("default"), adapter("ref")
    assert default0.keys() == ref0.keys() and default0
    assert all(torch.equal(default0[k], ref0[k]) for k in default0)
    trainer.train()
    default1, ref1 = adapter("default"), adapter("ref")
    assert any(not torch.equal(default0[k], default1[k]) for k in default0)
    assert all(torch.equal(ref0[k], ref1[k]) for k in ref0)


@pytest.mark.parametrize(("loss", "sft_weight"), [("ipo", 1.0), ("ipo", 0.0), ("sigmoid", 1.0)])
def test_loss_type_chooses_trls_preference_loss(
    sft_run: Path, bw_compact: Path, tmp_path: Path, loss: str, sft_weight: float
) -> None:
    from safenet_core.training.trainers import build_trainer

    cfg = resolve_config(
        DPORunConfig,
        {"data": str(bw_compact / "dpo.jsonl"), "model": str(sft_run), "out": str(tmp_path / "dpo")},
        {**FAST, "max_steps": 1, "loss_type": loss, "sft_weight": sft_weight},
    )
    trainer, _, _ = build_trainer(cfg, "dpo", log=lambda s: None)
    want = [loss, "sft"] if sft_weight else [loss]
    assert trainer.args.loss_type == want and trainer.loss_types == want
    if sft_weight:
        assert trainer.args.loss_weights == [1.0, sft_weight]


def test_an_unknown_loss_type_is_refused() -> None:
    with pytest.raises(ConfigError, match="`loss_type` must be one of sigmoid, ipo"):
        resolve_config(DPORunConfig, {"data": "d", "model": "m", "out": "o", "loss_type": "dpo"})


def test_train_dpo_writes_a_complete_run(sft_run: Path, bw_compact: Path, tmp_path: Path) -> None:
    from safenet_core.training.trainers import train_dpo

    sft_adapter = _sha(sft_run / "adapter_model.safetensors")
    out = tmp_path / "dpo"
    cfg = resolve_config(
        DPORunConfig,
        {"data": str(bw_compact / "dpo.jsonl"), "model": str(sft_run), "out": str(out)},
        {**FAST, "max_steps": 2, "learning_rate": 1e-2},
    )
    summary = train_dpo(cfg, log=lambda s: None)
    assert summary["kind"] == "dpo" and summary["steps"] == 2
    assert _sha(sft_run / "adapter_model.safetensors") == sft_adapter
    assert _sha(out / "adapter_model.safetensors") != sft_adapter
    assert not (out / "ref").exists()  # only the trained adapter is saved
    assert {"rewards/margins", "loss"} <= set().union(
        *map(json.loads, (out / "metrics.jsonl").read_text().splitlines())
    )
    # A finished run is not trained again.
    logs: list[str] = []
    train_dpo(cfg, log=logs.append)
    assert "complete" in logs[0]


def test_interrupted_run_resumes(
    micro_model: Path, bw_compact: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from transformers import TrainerCallback

    from safenet_core.training import trainers

    class Stop(TrainerCallback):
        def on_step_end(self, args: Any, state: Any, control: Any, **kw: Any) -> None:
            if state.global_step == 3:
                raise KeyboardInterrupt

    real = trainers._metrics_callback
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(bw_compact / "sft.jsonl"), "model": str(micro_model), "out": str(tmp_path / "r")},
        {**FAST, "max_steps": 5, "save_steps": 2, "learning_rate": 1e-3},
    )
    monkeypatch.setattr(trainers, "_metrics_callback", lambda path, stage: Stop())
    with pytest.raises(KeyboardInterrupt):
        trainers.train_sft(cfg, log=lambda s: None)
    assert (tmp_path / "r" / "checkpoints" / "checkpoint-2").is_dir()
    monkeypatch.setattr(trainers, "_metrics_callback", real)
    logs: list[str] = []
    summary = trainers.train_sft(cfg, log=logs.append)
    assert any("resuming from" in line and "checkpoint-2" in line for line in logs)
    assert summary["steps"] == 5
    other = resolve_config(SFTRunConfig, {**cfg.__dict__, "learning_rate": 5e-3})
    (tmp_path / "r" / "summary.json").unlink()
    with pytest.raises(ConfigError, match="other options"):
        trainers.train_sft(other, log=lambda s: None)


def test_bad_data_is_a_clear_error(micro_model: Path, bw_compact: Path, tmp_path: Path) -> None:
    from safenet_core.training.trainers import train_sft

    cfg = resolve_config(
        SFTRunConfig, {"data": str(bw_compact / "dpo.jsonl"), "model": str(micro_model), "out": str(tmp_path)}
    )
    with pytest.raises(ConfigError, match="missing completion"):
        train_sft(cfg, log=lambda s: None)
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(bw_compact / "sft.jsonl"), "model": str(tmp_path), "out": str(tmp_path / "o")},
        {"lora_targets": "qkv"},
    )
    with pytest.raises(ConfigError, match="not a model folder"):
        train_sft(cfg, log=lambda s: None)


_RETRAIN = """
import json, sys
import torch
torch.set_num_threads(1)
from safenet_core.training.config import SFTRunConfig, resolve_config
from safenet_core.training.trainers import train_sft
cfg = json.loads(open(sys.argv[1]).read())
cfg["out"] = sys.argv[2]
train_sft(resolve_config(SFTRunConfig, cfg), log=lambda s: None)
"""


@pytest.mark.slow
def test_sft_trained_again_in_a_fresh_process_gives_the_same_weights(sft_run: Path, tmp_path: Path) -> None:
    """A run is a function of its config: another process, another string-hash seed (set and dict
    orders of strings) and one CPU thread instead of the machine's, and the same adapter, bit for bit."""
    import os
    import subprocess
    import sys

    again = tmp_path / "again"
    env = {**os.environ, "PYTHONHASHSEED": "12345", "OMP_WAIT_POLICY": "PASSIVE"}
    subprocess.run(
        [sys.executable, "-c", _RETRAIN, str(sft_run / "run_config.json"), str(again)],
        check=True,
        env=env,
        capture_output=True,
    )
    assert _sha(again / "adapter_model.safetensors") == _sha(sft_run / "adapter_model.safetensors")
    assert _losses(again) == _losses(sft_run)
