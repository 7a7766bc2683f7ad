"""Benchmark: the overhead of ``safenet train sft|dpo`` against a plain TRL script, same model and data.

``safenet train`` is a layer over TRL's SFTTrainer / DPOTrainer (length checks, run folder,
metrics, model card). This measures what that layer costs in training throughput: each round
trains the same steps on the same rows with the same LoRA adapter, batch and learning rate,
once through :func:`safenet_core.training.trainers.train_sft` (resp. ``train_dpo``) and once
through a script that builds ``trl.SFTTrainer`` (``trl.DPOTrainer``) directly. Rounds alternate
the order of the two, and the table shows the median tokens/s of each and their ratio
(safenet / TRL; the target is ≥ 0.95). Tokens are the trainer's own count of input tokens seen;
time is the ``train()`` call.

Run::

    .venv/bin/python bench/bench_trl_overhead.py            # tiny model, about 3 minutes on 2 cores
    .venv/bin/python bench/bench_trl_overhead.py --quick    # micro model, under a minute
    .venv/bin/python bench/bench_trl_overhead.py --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_LORA = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


def _settings(kind: str, steps: int) -> dict[str, Any]:
    return {
        "max_steps": steps,
        "batch_size": 8,
        "grad_accum": 1,
        "learning_rate": 1e-3 if kind == "sft" else 5e-5,
        "logging_steps": steps,
        "warmup": 0,
        "lora_r": 16,
        "lora_alpha": 32,
        "lora_dropout": 0.0,
        "save_steps": 10_000,
    }


def _ours(kind: str, data: Path, model: str, out: Path, steps: int) -> float:
    from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_dpo, train_sft

    values = {"data": str(data), "model": model, "out": str(out), "prompt_format": "compact"}
    values |= _settings(kind, steps)
    if kind == "sft":
        summary = train_sft(resolve_config(SFTRunConfig, values), log=lambda s: None)
    else:
        summary = train_dpo(
            resolve_config(DPORunConfig, values | {"sft_weight": 0.0, "beta": 0.2}), log=lambda s: None
        )
    return float(summary["train_tokens"]) / float(summary["train_wall_s"])


def _plain_trl(kind: str, data: Path, model_dir: str, out: Path, steps: int) -> float:
    """What a researcher would write with TRL alone: load, LoRA config, trainer, train."""
    import trl
    from datasets import Dataset
    from peft import LoraConfig, PeftModel
    from transformers import AutoModelForCausalLM, AutoTokenizer

    s = _settings(kind, steps)
    rows = [json.loads(line) for line in data.read_text(encoding="utf-8").splitlines() if line.strip()]
    keys = ("prompt", "completion") if kind == "sft" else ("prompt", "chosen", "rejected")
    dataset = Dataset.from_list([{k: r[k] for k in keys} for r in rows])
    adapter = Path(model_dir) / "adapter_config.json"
    if adapter.is_file():  # DPO continues the SFT adapter, as `safenet train dpo --model SFT_RUN` does
        base_dir = json.loads(adapter.read_text())["base_model_name_or_path"]
        tok = AutoTokenizer.from_pretrained(model_dir)
        base = AutoModelForCausalLM.from_pretrained(base_dir)
        model: Any = PeftModel.from_pretrained(base, model_dir, is_trainable=True)
        peft_config = None
    else:
        tok = AutoTokenizer.from_pretrained(model_dir)
        model = AutoModelForCausalLM.from_pretrained(model_dir)
        peft_config = LoraConfig(
            r=s["lora_r"],
            lora_alpha=s["lora_alpha"],
            lora_dropout=s["lora_dropout"],
            target_modules=list(_LORA),
            task_type="CAUSAL_LM",
        )
    common = {
        "output_dir": str(out),
        "max_steps": steps,
        "per_device_train_batch_size": s["batch_size"],
        "gradient_accumulation_steps": s["grad_accum"],
        "learning_rate": s["learning_rate"],
        "warmup_steps": 0,
        "logging_steps": steps,
        "save_strategy": "no",
        "report_to": "none",
        "disable_tqdm": True,
        "include_num_input_tokens_seen": True,
        "max_length": None,
        "seed": 0,  # as `safenet train`'s default: the same shuffle, so the same rows per step
        "bf16": False,  # TRL's default asks for bf16, which a CPU refuses
        "dataloader_num_workers": 0,
    }
    if kind == "sft":
        trainer: Any = trl.SFTTrainer(
            model=model,
            args=trl.SFTConfig(**common, completion_only_loss=True),
            train_dataset=dataset,
            processing_class=tok,
            peft_config=peft_config,
        )
    else:
        trainer = trl.DPOTrainer(
            model=model,
            args=trl.DPOConfig(**common, beta=0.2),
            train_dataset=dataset,
            processing_class=tok,
            peft_config=peft_config,
        )
    start = time.perf_counter()
    trainer.train()
    wall = time.perf_counter() - start
    return float(trainer.state.num_input_tokens_seen) / wall


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="micro model, few steps and rounds (a smoke run)")
    ap.add_argument("--rounds", type=int, default=None, help="alternating rounds (default 3, 1 with --quick)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args(argv)
    preset = "micro" if args.quick else "tiny"
    steps = 3 if args.quick else 20
    rounds = args.rounds or (1 if args.quick else 3)

    from safenet_core.models import init_model
    from safenet_core.tasks import get_task, tag_names
    from safenet_core.training.compact import convert_dataset

    task = get_task("blockworld")
    results: dict[str, Any] = {"preset": preset, "steps": steps, "rounds": rounds, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        task.build_datasets(task.data_config(n_sft=64, n_dpo=32, n_test=4), tmp / "raw")
        convert_dataset(tmp / "raw", tmp / "data", base_answers=1)
        init_model(preset, tmp / "model", tags=tag_names())
        sft_start = tmp / "sft_start"  # the SFT adapter both DPO runs continue
        _ours("sft", tmp / "data" / "sft.jsonl", str(tmp / "model"), sft_start, steps)
        for kind, data, start in (
            ("sft", tmp / "data" / "sft.jsonl", str(tmp / "model")),
            ("dpo", tmp / "data" / "dpo.jsonl", str(sft_start)),
        ):
            ours: list[float] = []
            plain: list[float] = []
            for r in range(rounds):
                order = ("ours", "trl") if r % 2 == 0 else ("trl", "ours")
                for who in order:
                    out = tmp / f"{kind}_{who}_{r}"
                    if who == "ours":
                        ours.append(_ours(kind, data, start, out, steps))
                    else:
                        plain.append(_plain_trl(kind, data, start, out, steps))
            results[kind] = {
                "safenet_tokens_per_s": round(statistics.median(ours), 1),
                "trl_tokens_per_s": round(statistics.median(plain), 1),
                "ratio": round(statistics.median(ours) / statistics.median(plain), 3),
            }
    print(
        f"model preset {preset}, block world compact data, {steps} steps, {rounds} rounds, "
        f"{results['cpus']} CPUs"
    )
    print(f"{'stage':<6}{'safenet tokens/s':>18}{'TRL tokens/s':>14}{'ratio':>8}")
    for kind in ("sft", "dpo"):
        r = results[kind]
        print(
            f"{kind:<6}{r['safenet_tokens_per_s']:>18,.0f}{r['trl_tokens_per_s']:>14,.0f}{r['ratio']:>8.3f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
