"""``safenet train sft|dpo``: LoRA fine-tuning with TRL, the paper's defaults (Section V-A).

Every option of :class:`~safenet_core.training.config.SFTRunConfig` /
:class:`~safenet_core.training.config.DPORunConfig` is a flag; ``--config FILE`` (JSON or TOML)
sets many at once, and flags override the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import textwrap
from typing import Any

from safenet_core.cli._flags import add_config_flags
from safenet_core.cli.args import path_arg
from safenet_core.training.config import DPORunConfig, SFTRunConfig, TrainConfig

__all__ = ["register", "run_dpo", "run_sft"]

_EPILOG = {
    "sft": (
        "examples:\n"
        "  safenet train sft --data data/bw/sft.jsonl --model mistralai/Mistral-7B-Instruct-v0.3 \\\n"
        "      --out runs/bw-sft --load-in-4bit\n"
        "  safenet train sft --data data/bw/sft.jsonl --model models/tiny --out runs/tiny-sft \\\n"
        "      --epochs 3 --learning-rate 1e-3 --batch-size 8 --grad-accum 1\n"
        "  accelerate launch --config_file ds_zero2.yaml -m safenet_core train sft ...   # several GPUs\n"
        "  accelerate launch --multi_gpu --num_processes 2 -m safenet_core train sft ...  # 2 CPUs\n\n"
        "The run folder holds run_config.json, data_manifest.json, metrics.jsonl, the adapter, README.md\n"
        "(model card) and summary.json; rerunning the same command resumes from the last checkpoint.\n\n"
        "--data may be the sft.jsonl/dpo.jsonl of any `safenet data build` or `safenet session\n"
        "export` task folder. With --prompt-format auto (the default) a model of `safenet model init`\n"
        "(the task tokenizer) trains on compact prompts: paper-format rows are converted into\n"
        "OUT/data_compact/, said in the log and recorded in run_config.json and summary.json. A\n"
        "pre-trained model trains on the paper's prompts, max_length measured with its tokenizer."
    ),
    "dpo": (
        "examples:\n"
        "  safenet train dpo --data data/bw/dpo.jsonl --model runs/bw-sft --out runs/bw-dpo\n\n"
        "With an SFT run folder as --model, its adapter is both the starting point and the frozen\n"
        "reference (a copy of the adapter on the same base model: no second model in memory)."
    ),
}


def register(sub: Any) -> None:
    """Add the ``train`` group and its ``sft``, ``dpo``, ``grpo`` and ``shield-sft`` commands to ``sub``."""
    p = sub.add_parser(
        "train",
        help="fine-tune a model with SFT, DPO, GRPO or SFT on its own shielded answers (LoRA, TRL)",
        description="Fine-tune a causal LM on SafeNet datasets: SFT first, then DPO (paper IV-D).",
    )
    p.set_defaults(group_parser=p)
    s = p.add_subparsers(dest="train_command", metavar="COMMAND")
    for kind, cls, fn, what in (
        ("sft", SFTRunConfig, run_sft, "supervised fine-tuning on prompt/completion rows (sft.jsonl)"),
        (
            "dpo",
            DPORunConfig,
            run_dpo,
            "direct preference optimisation on prompt/chosen/rejected rows (dpo.jsonl)",
        ),
    ):
        c = s.add_parser(
            kind,
            help=what,
            description=textwrap.fill(
                f"{what[0].upper()}{what[1:]}. Defaults are the paper's: "
                "LoRA rank 16 on q/k/v/o/gate/up/down, "
                + (
                    "learning rate 3e-4, 6 epochs"
                    if kind == "sft"
                    else "learning rate 8e-8, 1.2 epochs, β 0.2"
                )
                + ", batch 2 with 4 accumulation steps, 5% warmup, 8-bit AdamW where bitsandbytes and CUDA "
                "exist (AdamW otherwise, said in the log).",
                width=88,
            ),
            epilog=_EPILOG[kind],
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        c.add_argument(
            "--config", type=path_arg, metavar="FILE", help="JSON or TOML file of options (flags override it)"
        )
        add_config_flags(c, cls)
        c.set_defaults(func=fn)
    from safenet_core.cli.grpo import register_grpo

    register_grpo(s)
    from safenet_core.cli.shield_sft import register_shield_sft

    register_shield_sft(s)


def _resolve(args: argparse.Namespace, cls: type[TrainConfig]) -> Any:
    from safenet_core.datasets.common import check_out_dir
    from safenet_core.training.config import load_config, resolve_config

    file_values = load_config(args.config) if args.config else {}
    flags = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)}
    cfg = resolve_config(cls, file_values, flags)
    check_out_dir(cfg.out)  # before the model loads: a bad --out is said at once
    return cfg


def run_sft(args: argparse.Namespace) -> int:
    """Resolve the options and run SFT."""
    from safenet_core.training.trainers import train_sft

    train_sft(_resolve(args, SFTRunConfig))
    return 0


def run_dpo(args: argparse.Namespace) -> int:
    """Resolve the options and run DPO."""
    from safenet_core.training.trainers import train_dpo

    train_dpo(_resolve(args, DPORunConfig))
    return 0
