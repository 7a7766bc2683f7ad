"""Small causal language models built locally from a config (Llama architecture), for CPU runs.

``safenet model init --preset tiny --out DIR`` writes a randomly initialised Llama model and the
task tokenizer (:mod:`safenet_core.training.tokenizer`) with ``save_pretrained``, so every later
step loads it exactly like a hub model (``AutoModelForCausalLM.from_pretrained(DIR)``). Such a
model knows nothing yet; :mod:`safenet_core.reproduce` gives it the paper's "pre-trained" role by
a base stage trained only on the answer format.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.training.deps import require_train_extra

__all__ = ["MODEL_PRESETS", "ModelPreset", "count_parameters", "init_model"]


@dataclass(frozen=True)
class ModelPreset:
    """Sizes of a small Llama model.

    Attributes:
        hidden_size: Width of the residual stream.
        num_hidden_layers: Transformer blocks.
        num_attention_heads: Query heads.
        num_key_value_heads: Key/value heads (grouped-query attention when fewer than query heads).
        intermediate_size: Width of the gated MLP (the ``gate/up/down_proj`` LoRA targets).
        max_position_embeddings: Longest sequence (RoPE positions).
    """

    hidden_size: int
    num_hidden_layers: int
    num_attention_heads: int
    num_key_value_heads: int
    intermediate_size: int
    max_position_embeddings: int = 2048


MODEL_PRESETS: dict[str, ModelPreset] = {
    # For tests and CI: trains a few steps in seconds.
    "micro": ModelPreset(32, 2, 2, 2, 64, 1024),
    # The CPU reproduction: ~0.97M parameters (with the task vocabulary), both tasks in 30 minutes on 2 cores.
    "tiny": ModelPreset(128, 4, 4, 4, 352, 1024),
    # A larger local model for machines with a GPU but no hub access.
    "small": ModelPreset(512, 8, 8, 8, 1408, 4096),
}


def count_parameters(model: Any) -> tuple[int, int]:
    """``(all, trainable)`` parameter counts of a torch module."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return int(total), int(trainable)


def init_model(preset: str | ModelPreset, out: str | Path, *, seed: int = 0) -> dict[str, Any]:
    """Build a random Llama model and the task tokenizer and save both in ``out``.

    Args:
        preset: A name in :data:`MODEL_PRESETS` or explicit sizes.
        out: Folder to write (created; must not already hold a model).
        seed: Seed of the weight initialisation.

    Returns:
        What was built: preset sizes, vocabulary size and parameter count.

    Raises:
        ConfigError: Unknown preset, or ``out`` already holds a model.
    """
    if isinstance(preset, str):
        if preset not in MODEL_PRESETS:
            raise ConfigError(f"`--preset` must be one of {', '.join(MODEL_PRESETS)}, got {preset!r}")
        name, sizes = preset, MODEL_PRESETS[preset]
    else:
        name, sizes = "custom", preset
    out = Path(out)
    if (out / "config.json").exists():
        raise ConfigError(f"`--out` {out} already holds a model; choose another folder or delete it")
    require_train_extra()
    import torch
    from transformers import LlamaConfig, LlamaForCausalLM

    from safenet_core.training.tokenizer import build_tokenizer

    tok = build_tokenizer(model_max_length=sizes.max_position_embeddings)
    config = LlamaConfig(
        vocab_size=len(tok),
        hidden_size=sizes.hidden_size,
        num_hidden_layers=sizes.num_hidden_layers,
        num_attention_heads=sizes.num_attention_heads,
        num_key_value_heads=sizes.num_key_value_heads,
        intermediate_size=sizes.intermediate_size,
        max_position_embeddings=sizes.max_position_embeddings,
        bos_token_id=tok.bos_token_id,
        eos_token_id=tok.eos_token_id,
        pad_token_id=tok.pad_token_id,
        tie_word_embeddings=True,
    )
    torch.manual_seed(seed)
    model = LlamaForCausalLM(config)
    model.generation_config.pad_token_id = tok.pad_token_id
    model.generation_config.eos_token_id = tok.eos_token_id
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(str(out))
    tok.save_pretrained(str(out))
    total, _ = count_parameters(model)
    info = {"preset": name, "sizes": asdict(sizes), "vocab_size": len(tok), "parameters": total, "seed": seed}
    (out / "safenet_model.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    return info
