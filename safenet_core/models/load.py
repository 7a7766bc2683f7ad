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
    "is_task_tokenizer",
    "load_model",
    "load_tokenizer",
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


def _unfinished_run(p: Path, ref: str) -> str:
    """Why a run folder without ``summary.json`` cannot be loaded, and the command that resumes it."""
    try:
        config = json.loads((p / "run_config.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        config = {}
    # GRPO's options have a beta too; only GRPO samples a group of answers per prompt.
    kind = "grpo" if "num_generations" in config else "dpo" if "beta" in config else "sft"
    found = (p / "checkpoints").glob("checkpoint-*") if (p / "checkpoints").is_dir() else ()
    # By step, not by name: checkpoint-120 comes after checkpoint-80.
    checkpoints = sorted(
        (c for c in found if c.name.removeprefix("checkpoint-").isdigit()),
        key=lambda c: int(c.name.removeprefix("checkpoint-")),
    )
    has_weights = (p / "config.json").is_file() or is_adapter(p)
    state = (
        "its weights are saved but summary.json is missing"
        if has_weights
        else "no summary.json and no weights"
        + (f"; its last checkpoint is {checkpoints[-1].name}" if checkpoints else "; no checkpoint yet")
    )
    flags = " ".join(
        f"--{k.replace('_', '-')} {config[k]}" for k in ("data", "model") if isinstance(config.get(k), str)
    )
    return (
        f"`--model` {ref} is a run folder whose training did not finish: {state}; rerun "
        f"`safenet train {kind} {flags or '...'} --out {ref}` (with its other options) to resume it"
    )


def resolve_ref(ref: str) -> str:
    """A model reference as :func:`load_model` takes it: an existing folder made absolute, else a hub id.

    A run folder counts only once its training finished (``summary.json``, written last, exists).

    Raises:
        ConfigError: ``ref`` exists but is not a model folder, run folder or adapter, or it is a
            run folder whose training did not finish (the message says how to resume it).
    """
    p = Path(ref)
    if p.exists():
        if p.is_dir() and (p / "run_config.json").is_file() and not (p / "summary.json").is_file():
            raise ConfigError(_unfinished_run(p, ref))
        if not p.is_dir() or not ((p / "config.json").is_file() or is_adapter(p)):
            raise ConfigError(f"`--model` {ref} is not a model folder, run folder or adapter")
        # Absolute, because adapters store the base path as given.
        return str(p.resolve())
    return ref


def load_model(ref: str, *, trainable: bool = False, load_in_4bit: bool = False) -> tuple[Any, Any]:
    """Load ``(model, tokenizer)`` from a hub id, a model folder, or an adapter/run folder.

    An adapter folder loads its base model (the path stored in ``adapter_config.json``) and the
    adapter on top; unless it is to train on, the adapter is merged into the weights, which
    computes the same function and generated 1.3–1.4× faster here (SmolLM2, LoRA rank 16 on all
    seven projections). Weights are fp32 on CPU, bf16 on a GPU that supports it.

    Args:
        ref: Hub id or folder.
        trainable: Keep an adapter's weights trainable (to continue training it).
        load_in_4bit: Quantise the base model to 4 bits (QLoRA; CUDA and bitsandbytes).

    Raises:
        ConfigError: The folder is not a model, or 4-bit loading is asked for without CUDA.
    """
    require_train_extra()
    import torch
    from transformers import AutoModelForCausalLM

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
    except OSError as e:
        raise ConfigError(f"`--model` {ref}: cannot load ({e})") from None
    tok = load_tokenizer(ref)
    if is_adapter(ref):
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, ref, is_trainable=trainable)
        if not trainable and not load_in_4bit:  # merging into 4-bit weights would round them
            model = model.merge_and_unload()
    return model, tok


def load_tokenizer(ref: str) -> Any:
    """The tokenizer of a model reference (a run folder keeps its own copy), without the weights.

    Args:
        ref: Hub id or folder, as :func:`resolve_ref` returns it.

    Raises:
        ConfigError: It cannot be loaded.
    """
    require_train_extra("transformers")
    from transformers import AutoTokenizer

    try:
        tok = AutoTokenizer.from_pretrained(ref)
    except (OSError, ValueError) as e:  # ValueError: a folder without tokenizer files
        where = "" if Path(ref).exists() else " (no such folder; as a hub id)"
        raise ConfigError(f"`--model` {ref}{where}: cannot load its tokenizer ({e})") from None
    if tok.pad_token is None:
        tok.pad_token = tok.eos_token
    return tok


def is_task_tokenizer(tokenizer: Any) -> bool:
    """Whether a tokenizer is the task tokenizer of ``safenet model init`` (built for compact prompts).

    It is when its vocabulary is :func:`~safenet_core.models.tokenizer.vocabulary` of its tags; a
    pre-trained model's BPE tokenizer never is.

    Args:
        tokenizer: A Hugging Face tokenizer.
    """
    from safenet_core.models.tokenizer import is_task_vocabulary

    return is_task_vocabulary(tokenizer.get_vocab())


def count_parameters(model: Any) -> tuple[int, int]:
    """``(all, trainable)`` parameter counts of a torch module."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return int(total), int(trainable)
