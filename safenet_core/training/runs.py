"""Run folders: what a training run writes beside its weights.

A run folder holds::

    run_config.json      the resolved configuration (defaults < --config file < flags)
    data_manifest.json   the data file used: path, rows, SHA-256, and the dataset's manifest.json
    metrics.jsonl        one JSON object per logged step (loss, learning rate, rewards for DPO, …)
    adapter_model.safetensors, adapter_config.json   the LoRA adapter (or model.safetensors and
                         config.json for full fine-tuning), with the tokenizer files
    README.md            the model card, YAML metadata first (base_model, library_name, datasets)
    summary.json         written last: wall time, tokens, parameters, peak memory; marks it complete
    checkpoints/         resumable trainer checkpoints while the run is in progress

Reading a run back (its adapter, base model, config and summary) is
:mod:`safenet_core.models.load`'s job, since evaluation needs it too.
"""

from __future__ import annotations

import json
import resource
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from safenet_core.domains.common import file_sha256
from safenet_core.training.config import TrainConfig

__all__ = ["data_manifest", "is_complete", "peak_memory_mb", "write_model_card"]


def is_complete(run: str | Path) -> bool:
    """Whether a run folder finished (its ``summary.json`` exists)."""
    return (Path(run) / "summary.json").is_file()


def data_manifest(data: str | Path, rows: int) -> dict[str, Any]:
    """What a run trained on: the file, its row count and hash, and the dataset's own manifest."""
    p = Path(data)
    info: dict[str, Any] = {"path": str(p.resolve()), "rows": rows, "sha256": file_sha256(p)}
    m = p.parent / "manifest.json"
    if m.is_file():
        info["dataset_manifest"] = json.loads(m.read_text(encoding="utf-8"))
    return info


def peak_memory_mb() -> float:
    """Peak memory of this process so far in MiB: CUDA allocations on a GPU, else resident set size."""
    if "torch" in sys.modules:
        import torch

        if torch.cuda.is_available():
            return float(torch.cuda.max_memory_allocated()) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def write_model_card(
    run: Path, cfg: TrainConfig, kind: str, base_model: str, summary: dict[str, Any]
) -> None:
    """Write ``README.md``: YAML metadata (base_model, library_name, datasets, tags) and a summary."""
    library = "peft" if cfg.lora_r > 0 else "transformers"
    lines = [
        "---",
        f"base_model: {json.dumps(base_model)}",
        f"library_name: {library}",
        "datasets:",
        f"- {json.dumps(str(Path(cfg.data).resolve()))}",
        "pipeline_tag: text-generation",
        "tags:",
        "- safenet",
        f"- {kind}",
        "- trl",
        *(["- lora"] if cfg.lora_r > 0 else []),
        "---",
        "",
        f"# {cfg.stage or kind}: {Path(run).name}",
        "",
        f"A SafeNet {kind.upper()} run "
        f"({'LoRA rank ' + str(cfg.lora_r) if cfg.lora_r else 'full fine-tuning'})"
        f" of `{base_model}` on `{cfg.data}`, written by `safenet train {kind}` on "
        f"{time.strftime('%Y-%m-%d', time.gmtime())}.",
        "",
        "| | |",
        "|---|---|",
        *(f"| {k} | {v} |" for k, v in asdict(cfg).items()),
        *(f"| {k} | {v} |" for k, v in summary.items() if not isinstance(v, dict | list)),
        "",
        "Evaluate it with `safenet evaluate --model THIS_FOLDER --envs test.jsonl --out DIR`.",
        "",
    ]
    (run / "README.md").write_text("\n".join(lines), encoding="utf-8")
