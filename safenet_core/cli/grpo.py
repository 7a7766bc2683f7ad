"""``safenet train grpo``: online RL from an SFT run, the reward machine as the reward (beyond the paper).

Every option of :class:`~safenet_core.training.grpo.GRPORunConfig` is a flag; ``--config FILE``
(JSON or TOML) sets many at once, and flags override the file. :func:`register_grpo` adds the
command to the ``train`` group's subparsers.
"""

from __future__ import annotations

import argparse
import dataclasses
import textwrap
from typing import Any

from safenet_core.cli._flags import add_config_flags
from safenet_core.cli.args import path_arg
from safenet_core.training.grpo import GRPORunConfig

__all__ = ["register_grpo", "run_grpo"]

_WHAT = "reinforcement learning (GRPO) with the reward machine as the reward, on prompts of sft.jsonl"
_EPILOG = """\
examples:
  safenet train grpo --data data/bw/sft.jsonl --model runs/bw-sft --out runs/bw-grpo --max-steps 200
  safenet train grpo --data data/bw/dpo_envs.jsonl --model runs/bw-sft --out runs/bw-grpo-dpo-envs \\
      --stage sft+grpo --num-generations 4 --batch-size 8 --grad-accum 2
  safenet train grpo --data data/bw/sft.jsonl --model runs/bw-sft --out runs/bw-grpo \\
      --num-generations 8 --batch-size 8 --grad-accum 4 --beta 0.02 --load-in-4bit

Each step samples batch_size × grad_accum answers (num_generations per prompt), scores them with
the prompt's environment (strict: an answer not in the requested format is invalid; invalid <
unsafe < safe) and moves the policy toward the answers above their group's mean. The prompts'
environments come from the *_envs.jsonl files beside --data (or --envs). The run folder holds
run_config.json, data_manifest.json, metrics.jsonl (reward, reward_std, safe_fraction,
unsafe_fraction, invalid_fraction per step), the adapter, README.md (model card) and
summary.json; rerunning the same command resumes from the last checkpoint. The prompt format
follows the SFT run (auto); prompts of --data in another format are written again from their
environments. A group whose answers all score the same (e.g. all invalid) teaches nothing:
start from an SFT run that writes a valid answer at least some of the time."""


def register_grpo(train_sub: Any) -> None:
    """Add the ``grpo`` command to the ``train`` group's subparsers ``train_sub``."""
    c = train_sub.add_parser(
        "grpo",
        help=_WHAT,
        description=textwrap.fill(
            f"{_WHAT[0].upper()}{_WHAT[1:]} or base.jsonl (the answers are ignored) or of environments. "
            "Defaults: LoRA rank 16 on q/k/v/o/gate/up/down (an SFT run's adapter trains on), learning "
            "rate 1e-5, 1 epoch, 8 answers per prompt, batches of 8 answers with 4 accumulation steps (4 "
            "prompts, 32 answers per optimizer step), "
            "temperature 1, no KL term (beta 0), TRL's dapo loss; AdamW (8-bit where bitsandbytes and CUDA "
            "exist).",
            width=88,
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument(
        "--config", type=path_arg, metavar="FILE", help="JSON or TOML file of options (flags override it)"
    )
    add_config_flags(c, GRPORunConfig)
    c.set_defaults(func=run_grpo)


def run_grpo(args: argparse.Namespace) -> int:
    """Resolve the options and run GRPO."""
    from safenet_core.datasets.common import check_out_dir
    from safenet_core.training.grpo import config_from_file_and_flags, train_grpo

    flags = {f.name: getattr(args, f.name) for f in dataclasses.fields(GRPORunConfig)}
    cfg = config_from_file_and_flags(args.config, flags)
    check_out_dir(cfg.out)  # before the model loads: a bad --out is said at once
    train_grpo(cfg)
    return 0
