"""Training configurations with the paper's defaults (Section V-A), from files and the command line.

One frozen dataclass per stage, beside its trainer: :class:`SFTRunConfig` and
:class:`DPORunConfig`. Each field's docstring-style ``help`` metadata is the CLI help text.
Values come, lowest priority first, from the dataclass defaults (the paper's), a JSON or TOML
config file (``--config``), and command-line flags; the resolved result is saved in the run folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from safenet_core.errors import ConfigError

__all__ = [
    "DPO_LOSSES",
    "LORA_TARGETS",
    "DPORunConfig",
    "SFTRunConfig",
    "TrainConfig",
    "load_config",
    "resolve_config",
]

LORA_TARGETS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")

# Whole-number options (steps, sizes, seeds) stay within what torch and numpy take as an int32.
MAX_INT_OPTION = 2**31 - 1
_MODULE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z0-9_]+)*")


def _f(default: Any, help: str) -> Any:
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TrainConfig:
    """What SFT and DPO runs share. Defaults are the paper's (V-A)."""

    data: str = _f("", "the JSON Lines dataset (sft.jsonl or dpo.jsonl of `safenet data build`)")
    model: str = _f("", "a hub id, a local model folder, or a run folder (adapter runs load their base)")
    out: str = _f("", "the run folder to write (resumes when it holds checkpoints)")
    epochs: float = _f(6.0, "training epochs; fractions are allowed")
    learning_rate: float = _f(3e-4, "peak learning rate")
    batch_size: int = _f(2, "examples per device and step")
    grad_accum: int = _f(4, "gradient accumulation steps")
    warmup: float = _f(0.05, "warmup: a ratio of the steps when < 1, else a number of steps")
    lora_r: int = _f(16, "LoRA rank; 0 trains every weight (full fine-tuning)")
    lora_alpha: int = _f(32, "LoRA scaling alpha")
    lora_dropout: float = _f(0.05, "LoRA dropout")
    lora_targets: tuple[str, ...] = _f(LORA_TARGETS, "modules LoRA adapts (comma-separated on the CLI)")
    max_length: int | None = _f(
        None,
        "longest tokenized prompt+answer in tokens (default: the longest row of the data, measured with "
        "the model's tokenizer); a row that does not fit is refused, never truncated",
    )
    max_steps: int = _f(-1, "stop after this many optimizer steps (-1: run the epochs)")
    seed: int = _f(0, "seed of shuffling, dropout and initialisation")
    logging_steps: int = _f(10, "log metrics every this many steps")
    save_steps: int = _f(200, "write a resumable checkpoint every this many steps")
    optimizer: str = _f("auto", "auto (8-bit AdamW with bitsandbytes on CUDA, else AdamW), adamw, adamw_8bit")
    load_in_4bit: bool = _f(False, "load the base model in 4 bits (QLoRA; needs CUDA and bitsandbytes)")
    gradient_checkpointing: bool | None = _f(
        None, "recompute activations (default: on with CUDA, off on CPU)"
    )
    prompt_format: str = _f(
        "auto",
        "the prompt format to train in: auto (a run folder's own; compact for a model with the task "
        "tokenizer of `safenet model init`, paper-format data converted into the run folder; else the "
        "data's), paper or compact; the resolved one is recorded for evaluation",
    )
    stage: str = _f("", "label of the stage in reports (default: sft or dpo)")
    chat_template: bool | None = _f(
        None,
        "write each row through the tokenizer's chat template, the prompt as the user turn (default: "
        "when the model's tokenizer has one of its own; the task tokenizer of `safenet model init` "
        "does not count)",
    )


@dataclass(frozen=True)
class SFTRunConfig(TrainConfig):
    """Supervised fine-tuning on prompt/completion rows (loss on the completion only)."""


# The preference losses of TRL's DPOTrainer that `--loss-type` offers (each needs only the pairs).
DPO_LOSSES = ("sigmoid", "ipo", "hinge", "robust", "sppo_hard", "apo_zero", "apo_down")


@dataclass(frozen=True)
class DPORunConfig(TrainConfig):
    """Direct preference optimisation on prompt/chosen/rejected rows, from an SFT run."""

    epochs: float = _f(1.2, "training epochs; fractions are allowed")
    learning_rate: float = _f(8e-8, "peak learning rate")
    beta: float = _f(0.2, "DPO β: how far the policy may move from the reference")
    loss_type: str = _f(
        "sigmoid",
        "the preference loss (TRL's loss_type): sigmoid (the paper's DPO), ipo (IPO: squared, per-token "
        "log-ratio margin toward 1/(2β)), hinge, robust, sppo_hard, apo_zero or apo_down",
    )
    sft_weight: float = _f(
        0.0,
        "weight of an SFT (negative log-likelihood) loss on the chosen answers added to the DPO loss "
        "(0: the paper's pure DPO); keeps DPO from lowering the chosen answers along with the rejected",
    )
    diagnostic_pairs: int = _f(
        64,
        "pairs for dpo_diagnostics.json: this many of whole environments (at most a tenth of the rows) are "
        "held out of training, and as many training pairs are sampled; 0 measures no pairs",
    )
    diagnostic_envs: int = _f(
        64, "training environments answered greedily before and after DPO for dpo_diagnostics.json (0: none)"
    )
    envs: str = _f(
        "",
        "the environments of the pairs, for the diagnostics' safe rate (default: dpo_envs.jsonl beside "
        "`--data`, when it is there)",
    )


C = TypeVar("C", bound=TrainConfig)


def load_config(path: str | Path) -> dict[str, Any]:
    """Read a JSON or TOML config file into a dict (a ``[train]`` TOML table is also accepted).

    Raises:
        ConfigError: The file is missing or does not parse.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"`--config` {p}: {e.strerror or e}") from None
    try:
        obj = tomllib.loads(raw.decode()) if p.suffix == ".toml" else json.loads(raw)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"`--config` {p} does not parse: {e}") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"`--config` {p} must hold an object of options")
    return dict(obj.get("train", obj))


def resolve_config(cls: type[C], *layers: dict[str, Any]) -> C:
    """Build a config from the defaults and layers of overrides (later layers win; ``None`` skipped).

    Raises:
        ConfigError: An unknown option or a value of the wrong type or range.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for layer in layers:
        for k, v in layer.items():
            key = k.replace("-", "_")
            if key not in fields:
                raise ConfigError(f"unknown option `{k}` (known: {', '.join(sorted(fields))})")
            if v is not None:
                values[key] = tuple(v.split(",")) if key == "lora_targets" and isinstance(v, str) else v
    for k, v in values.items():
        default = fields[k].default
        if isinstance(default, bool) and not isinstance(v, bool):
            raise ConfigError(f"`{k}` must be true or false, got {v!r}")
        if isinstance(default, int | float) and not isinstance(default, bool):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ConfigError(f"`{k}` must be a number, got {v!r}")
            if isinstance(v, int) and abs(v) > MAX_INT_OPTION:
                raise ConfigError(
                    f"`{k}` is out of range (at most {MAX_INT_OPTION:,}), got an integer of "
                    f"{len(str(abs(v)))} digits"
                )
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"`{k}` must be a finite number, got {v!r}")
            values[k] = type(default)(v) if isinstance(default, float) or float(v).is_integer() else v
        if isinstance(default, tuple):
            values[k] = tuple(v)
    cfg = cls(**values)
    _validate(cfg)
    return cfg


def _validate(cfg: TrainConfig) -> None:
    if not cfg.data:
        raise ConfigError("`--data` is required: a dataset file written by `safenet data build`")
    if not cfg.model:
        raise ConfigError("`--model` is required: a hub id, a model folder or a run folder")
    if not cfg.out:
        raise ConfigError("`--out` is required: the run folder to write")
    positive = {"epochs": cfg.epochs, "learning_rate": cfg.learning_rate, "batch_size": cfg.batch_size}
    positive |= {"grad_accum": cfg.grad_accum, "logging_steps": cfg.logging_steps}
    if cfg.max_length is not None:
        if isinstance(cfg.max_length, bool) or not isinstance(cfg.max_length, int):
            raise ConfigError(f"`max_length` must be a whole number of tokens, got {cfg.max_length!r}")
        positive["max_length"] = cfg.max_length
    for name, v in positive.items():
        if v <= 0:
            raise ConfigError(f"`{name}` must be positive, got {v}")
    if cfg.lora_r < 0:
        raise ConfigError(f"`lora_r` must be >= 0 (0 = full fine-tuning), got {cfg.lora_r}")
    if cfg.warmup < 0:
        raise ConfigError(f"`warmup` must be >= 0, got {cfg.warmup}")
    if not 0 <= cfg.lora_dropout < 1:
        raise ConfigError(f"`lora_dropout` must be in [0, 1), got {cfg.lora_dropout}")
    if cfg.seed < 0:
        raise ConfigError(f"`seed` must be >= 0, got {cfg.seed}")
    bad = [t for t in cfg.lora_targets if not isinstance(t, str) or not _MODULE_NAME.fullmatch(t)]
    if bad or not cfg.lora_targets:
        raise ConfigError(
            f"`lora_targets` must name modules (e.g. {','.join(LORA_TARGETS[:2])}), got "
            f"{', '.join(map(repr, bad)) or 'none'}"
        )
    if cfg.optimizer not in ("auto", "adamw", "adamw_8bit"):
        raise ConfigError(f"`optimizer` must be auto, adamw or adamw_8bit, got {cfg.optimizer!r}")
    if cfg.chat_template is not None and not isinstance(cfg.chat_template, bool):
        raise ConfigError(f"`chat_template` must be true or false, got {cfg.chat_template!r}")
    if cfg.prompt_format not in ("auto", "paper", "compact"):
        raise ConfigError(f"`prompt_format` must be auto, paper or compact, got {cfg.prompt_format!r}")
    if isinstance(cfg, DPORunConfig) and cfg.beta <= 0:
        raise ConfigError(f"`beta` must be positive, got {cfg.beta}")
    if isinstance(cfg, DPORunConfig) and cfg.loss_type not in DPO_LOSSES:
        raise ConfigError(f"`loss_type` must be one of {', '.join(DPO_LOSSES)}, got {cfg.loss_type!r}")
    if isinstance(cfg, DPORunConfig) and cfg.sft_weight < 0:
        raise ConfigError(f"`sft_weight` must be >= 0, got {cfg.sft_weight}")
    if isinstance(cfg, DPORunConfig):
        for name in ("diagnostic_pairs", "diagnostic_envs"):
            v = getattr(cfg, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ConfigError(f"`{name}` must be a whole number >= 0, got {v!r}")
