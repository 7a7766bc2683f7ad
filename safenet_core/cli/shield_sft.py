"""``safenet train shield-sft``: SFT on a model's own answers sampled under the runtime STL shield.

Beyond the paper (issue 24 item 5; expert iteration / rejection-sampling fine-tuning): the model
(usually an SFT run) answers each environment ``--samples`` times with the shield on, the
distinct answers the reward machine calls safe (exactly in the requested format) are kept as
prompt/completion rows (``OUT/shield_samples.jsonl``, counts in
``OUT/shield_samples.summary.json``), and the model is fine-tuned on them into ``OUT``. Every
option of :class:`~safenet_core.training.config.SFTRunConfig` but ``--data`` is a flag.
"""

from __future__ import annotations

import argparse
import dataclasses
import textwrap
from pathlib import Path
from typing import Any

from safenet_core.cli._flags import add_config_flags
from safenet_core.cli.args import ascii_int, finite_float, path_arg
from safenet_core.training.config import SFTRunConfig

__all__ = ["SAMPLES_FILE", "TRAIN_FILE", "register_shield_sft", "run_shield_sft"]

#: The shielded samples' file in the run folder.
SAMPLES_FILE = "shield_samples.jsonl"
#: The training rows when corrected answers are repeated (``--repeat-corrected``).
TRAIN_FILE = "shield_samples.train.jsonl"

_WHAT = "SFT on the model's own safe answers, sampled with the runtime STL shield"
_EPILOG = """\
examples:
  safenet train shield-sft --envs data/bw/dpo_envs.jsonl --model runs/bw-sft --out runs/bw-shield-sft
  safenet train shield-sft --envs data/pp/dpo_envs.jsonl --model runs/pp-sft --out runs/pp-shield-sft \\
      --samples 8 --temperature 1.0 --lora-r 0 --learning-rate 5e-4 --epochs 1 --batch-size 16

Then evaluate greedy *without* the shield, and shielded (its intervention rate after), beside the
model it started from:
  safenet evaluate --model runs/bw-sft --model runs/bw-shield-sft --envs data/bw/test.jsonl \\
      --decode greedy --decode shielded --out runs/eval-shield-sft

The model answers each environment of --envs (files of `safenet data build`: dpo_envs.jsonl, the
environments SFT did not see) --samples times under the shield (sampled at --temperature among
the tokens the shield allows). Every shielded answer should be safe; the reward machine checks
each, and one it does not call safe is counted (not_safe) and not kept, as is an answer its cap
cut. The distinct safe answers are OUT/shield_samples.jsonl (prompt, completion, env_id) and
their counts OUT/shield_samples.summary.json (with the share of sampled choices the shield
overruled); then SFT from --model on them, into OUT. Rerunning the same command resumes: the
sampling by chunks of 256 environments, the training from its last checkpoint. The prompt format
follows the model (auto: a run folder's own, compact for the task tokenizer). Tasks without a
shield are refused by name."""


def register_shield_sft(train_sub: Any) -> None:
    """Add the ``shield-sft`` command to the ``train`` group's subparsers ``train_sub``."""
    c = train_sub.add_parser(
        "shield-sft",
        help=_WHAT + " (beyond the paper)",
        description=textwrap.fill(
            f"{_WHAT} (expert iteration; beyond the paper). Sampling: 4 answers per environment at "
            "temperature 1. Training: SFT's options and defaults (LoRA rank 16, learning rate 3e-4, 6 "
            "epochs, …); an SFT run's adapter trains on, --lora-r 0 trains every weight.",
            width=88,
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument(
        "--envs",
        type=path_arg,
        action="append",
        metavar="ENVS.jsonl",
        help="environments to sample (repeatable; e.g. dpo_envs.jsonl of `safenet data build`) (required)",
    )
    c.add_argument(
        "--samples",
        type=ascii_int(),
        default=4,
        metavar="K",
        help="shielded answers per environment (default 4; 1: the greedy answer under the shield)",
    )
    c.add_argument("--temperature", type=finite_float, default=1.0, help="sampling temperature (default 1.0)")
    c.add_argument(
        "--sample-batch",
        type=ascii_int(),
        default=64,
        metavar="N",
        help="sequences per generate call while sampling (default 64)",
    )
    c.add_argument(
        "--repeat-corrected",
        type=ascii_int(),
        default=1,
        metavar="N",
        help="train on each answer the shield corrected N times (default 1: every answer once); the "
        "training rows are then OUT/shield_samples.train.jsonl",
    )
    c.add_argument(
        "--config", type=path_arg, metavar="FILE", help="JSON or TOML file of SFT options (flags override it)"
    )
    add_config_flags(c, SFTRunConfig, skip=("data",))
    c.set_defaults(func=run_shield_sft)


def run_shield_sft(args: argparse.Namespace) -> int:
    """Sample under the shield (or resume), then SFT on the safe samples."""
    from safenet_core.datasets.common import check_out_dir
    from safenet_core.errors import ConfigError
    from safenet_core.training.config import load_config, resolve_config

    if not args.envs:
        raise ConfigError("`--envs` is required: the environments to sample (e.g. data/bw/dpo_envs.jsonl)")
    if not 1 <= args.samples <= 1024:
        raise ConfigError(f"`--samples` must be 1 to 1024, got {args.samples}")
    if not 1 <= args.sample_batch <= 65536:
        raise ConfigError(f"`--sample-batch` must be 1 to 65536, got {args.sample_batch}")
    if not args.temperature > 0:
        raise ConfigError(f"`--temperature` must be above 0, got {args.temperature}")
    if not 1 <= args.repeat_corrected <= 100:
        raise ConfigError(f"`--repeat-corrected` must be 1 to 100, got {args.repeat_corrected}")
    file_values = load_config(args.config) if args.config else {}
    flags = {f.name: getattr(args, f.name, None) for f in dataclasses.fields(SFTRunConfig)}
    if not flags.get("out") and not file_values.get("out"):
        raise ConfigError("`--out` is required: the run folder to write")
    out = Path(flags.get("out") or file_values["out"])
    train_rows = out / (SAMPLES_FILE if args.repeat_corrected == 1 else TRAIN_FILE)
    flags["data"] = str(train_rows)
    if not flags.get("stage") and not file_values.get("stage"):
        flags["stage"] = "sft+shield-sft"
    cfg = resolve_config(SFTRunConfig, file_values, flags)
    check_out_dir(cfg.out)  # before the model loads: a bad --out is said at once
    from safenet_core.models.load import load_tokenizer, resolve_ref
    from safenet_core.scoring import load_envs
    from safenet_core.training.data import target_format
    from safenet_core.training.shield_sft import collect_shielded, repeat_corrected
    from safenet_core.training.trainers import train_sft

    envs = [e for f in args.envs for e in load_envs(f).values()]
    samples = out / SAMPLES_FILE
    if samples.is_file():
        print(f"shielded samples: {samples} exists, sampling skipped")
    else:
        ref = resolve_ref(cfg.model)
        fmt, why = target_format(cfg.prompt_format, ref, load_tokenizer(ref), None)
        print(f"shielded samples: {len(envs)} environments × {args.samples}, prompt format {fmt} ({why})")
        out.mkdir(parents=True, exist_ok=True)
        collect_shielded(
            cfg.model,
            envs,
            samples,
            k=args.samples,
            temperature=args.temperature,
            batch_size=args.sample_batch,
            prompt_format=fmt,
            seed=cfg.seed,
        )
    if args.repeat_corrected > 1:
        made = repeat_corrected(samples, train_rows, args.repeat_corrected)
        print(
            f"training rows: {made['rows']} in {train_rows.name}, each of the {made['corrected']} answers "
            f"the shield corrected {args.repeat_corrected} times"
        )
    train_sft(cfg)
    return 0
