"""Loading a model folder, a hub model or a run folder, and reading what a run folder says of it.

A *model reference* is a hub id, a folder saved with ``save_pretrained`` (``safenet model init``
writes one), or a run folder of ``safenet train``: full weights, or a peft adapter whose
``adapter_config.json`` names its base model. Training starts from one and evaluation scores one;
both load it here, so neither imports the other.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError, MissingExtraError
from safenet_core.models.deps import require_train_extra

__all__ = [
    "RunInfo",
    "base_model_of",
    "count_parameters",
    "is_adapter",
    "load_model",
    "read_run",
    "resolve_ref",
]

RunInfo = dict[str, Any]


def is_adapter(path: str | Path) -> bool:
    """Whether a folder holds a peft adapter (rather than full weights)."""
    return (Path(path) / "adapter_config.json").is_file()


def base_model_of(path: str | Path) -> str:
    """The base model an adapter folder was trained on (as stored in ``adapter_config.json``).

    Raises:
        ConfigError: The folder is not an adapter, or its config is unreadable.
    """
    p = Path(path) / "adapter_config.json"
    try:
        base = json.loads(p.read_text(encoding="utf-8"))["base_model_name_or_path"]
    except (OSError, KeyError, json.JSONDecodeError) as e:
        raise ConfigError(f"{p}: cannot read the base model of the adapter ({e})") from None
    return str(base)


def read_run(path: str | Path) -> RunInfo:
    """``run_config.json`` and ``summary.json`` of a run folder (empty dicts when absent).

    Evaluation reads a run's stage label, prompt format and chat-template choice from them.
    """
    out: RunInfo = {}
    for key, name in (("config", "run_config.json"), ("summary", "summary.json")):
        f = Path(path) / name
        out[key] = json.loads(f.read_text(encoding="utf-8")) if f.is_file() else {}
    return out


def resolve_ref(ref: str) -> str:
    """A model reference as :func:`load_model` takes it: an existing folder made absolute, else a hub id.

    Raises:
        ConfigError: ``ref`` exists but is not a model folder, run folder or adapter.
    """
    p = Path(ref)
    if p.exists():
        if not p.is_dir() or not ((p / "config.json").is_file() or is_adapter(p)):
            raise ConfigError(f"`--model` {ref} is not a model folder, run folder or adapter")
        # Absolute, because adapters store the base path as given.
        return str(p.resolve())
    return ref


def load_model(ref: str, *, trainable: bool = False, load_in_4bit: bool = False) -> tuple[Any, Any]:
    """Load ``(model, tokenizer)`` from a hub id, a model folder, or an adapter/run folder.

    An adapter folder loads its base model (the path stored in ``adapter_config.json``) and the
    adapter on top. Weights are fp32 on CPU, bf16 on a GPU that supports it.

    Args:
        ref: Hub id or folder.
        trainable: Keep an adapter's weights trainable (to continue training it).
        load_in_4bit: Quantise the base model to 4 bits (QLoRA; CUDA and bitsandbytes).

    Raises:
        ConfigError: The folder is not a model, or 4-bit loading is asked for without CUDA.
    """
    require_train_extra()
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    ref = resolve_ref(ref)
    base_ref = base_model_of(ref) if is_adapter(ref) else ref
    kwargs: dict[str, Any] = {}
    if torch.cuda.is_available():
        kwargs["dtype"] = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    else:
        kwargs["dtype"] = torch.float32
    if load_in_4bit:
        if not torch.cuda.is_available():
            raise ConfigError("`--load-in-4bit` needs a CUDA GPU; drop it on CPU")
        import importlib.util

        if importlib.util.find_spec("bitsandbytes") is None:
            raise MissingExtraError("`--load-in-4bit` needs bitsandbytes: pip install bitsandbytes")
        from transformers import BitsAndBytesConfig

        kwargs["quantization_config"] = BitsAndBytesConfig(
            load_in_4bit=True, bnb_4bit_quant_type="nf4", bnb_4bit_compute_dtype=kwargs["dtype"]
        )
    model: Any
    try:
        model = AutoModelForCausalLM.from_pretrained(base_ref, **kwargs)
        tok = AutoTokenizer.from_pretrained(ref)
    except OSError as e:
        raise ConfigError(f"`--model` {ref}: cannot load ({e})") from None
    if is_adapter(ref):
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, ref, is_trainable=trainable)
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token
    return model, tok


def count_parameters(model: Any) -> tuple[int, int]:
    """``(all, trainable)`` parameter counts of a torch module."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return int(total), int(trainable)
