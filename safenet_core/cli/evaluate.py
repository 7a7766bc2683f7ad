"""``safenet evaluate``: the safe rate of models on test environments (paper V-B, Table I)."""

from __future__ import annotations

import argparse
import textwrap
from typing import Any

from safenet_core.cli.args import ascii_int, finite_float, non_empty_path, path_arg
from safenet_core.datasets.common import check_out_dir
from safenet_core.errors import ConfigError

__all__ = ["register", "run_evaluate"]


def register(sub: Any) -> None:
    """Add the ``evaluate`` command to ``sub``."""
    from safenet_core.evaluation.evaluate import DECODES
    from safenet_core.scoring.formats import PROMPT_FORMATS

    p = sub.add_parser(
        "evaluate",
        help="generate plans with models and report #safe/#unsafe/#invalid and R_safe",
        description=textwrap.fill(
            "Answer every test environment with each model (batched Hugging Face generate, left "
            "padding), classify each answer with its task's parser and reward machine, and write "
            "plans.jsonl ({env_id, source, output}, the workbench's replay format), report.json, report.md "
            "(a table like the paper's Table I, plus each model's cost) and PNG figures. The 'random' "
            "(well-formed random plans) and 'planner' (symbolic oracle) rows are always added for scale. "
            "--decode best-of-k samples k answers and keeps the first the reward machine calls safe, else "
            "the highest-reward one. --decode shielded measures how much safety the model learned by itself: "
            "its intervention rate (report.json costs, per level) is the share of choices the shield had "
            "to overrule.",
            width=88,
        ),
        epilog=(
            "examples:\n"
            "  safenet evaluate --model runs/bw-sft --model runs/bw-dpo \\\n"
            "      --envs data/bw/test.jsonl --out eval/bw\n"
            "  safenet evaluate --model runs/pp-dpo --envs data/pp/test_small.jsonl \\\n"
            "      --envs data/pp/test_medium.jsonl --decode greedy --decode best-of-k --k 8 --out eval/pp\n"
            "  safenet evaluate --model runs/bw-sft --envs data/bw/test.jsonl \\\n"
            "      --decode greedy --decode shielded --out eval/bw-shield   # + intervention rate\n"
            "  safenet evaluate --envs data/bw/test.jsonl --out eval/baselines   # baselines only"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        action="append",
        type=path_arg,
        default=[],
        metavar="RUN_OR_MODEL",
        help="a run folder, model folder or hub id; repeat for several models",
    )
    p.add_argument(
        "--label", action="append", default=[], help="name of each --model in the report, in order"
    )
    p.add_argument(
        "--envs",
        action="append",
        required=True,
        type=path_arg,
        metavar="FILE",
        help="test environments; repeat per level",
    )
    p.add_argument("--out", type=non_empty_path, required=True, metavar="DIR", help="folder to write")
    p.add_argument(
        "--decode",
        action="append",
        choices=DECODES,
        help="decoding; repeat for several (default greedy). 'constrained' allows only well-formed "
        "answers in exactly the format the prompt asked for (any tokenizer: each token is read as "
        "text; answers that reach their token cap are reported as cut); 'shielded' also allows "
        "only choices from which the specification can still be satisfied (the runtime STL shield: "
        "every answer on a feasible environment is safe), choosing among them by the model's "
        "probabilities, and reports the intervention rate (the share of choices where the model's "
        "top token was blocked); the -best-of-k forms sample k such answers",
    )
    p.add_argument("--k", type=ascii_int(1), default=8, help="samples per prompt for best-of-k (default 8)")
    p.add_argument(
        "--temperature",
        type=finite_float,
        default=1.0,
        help="sampling temperature for best-of-k (default 1.0)",
    )
    p.add_argument(
        "--batch-size", type=ascii_int(1), default=32, help="prompts per generate call (default 32)"
    )
    p.add_argument(
        "--max-new-tokens",
        type=ascii_int(1),
        help="longest answer in tokens (default: per level, its longest well-formed answer and a margin)",
    )
    p.add_argument("--limit", type=ascii_int(1), help="at most N environments per file")
    p.add_argument(
        "--prompt-format",
        choices=PROMPT_FORMATS,
        help="prompt format (default: the run's; compact for a `safenet model init` folder, which has "
        "the task tokenizer; else paper)",
    )
    p.add_argument(
        "--chat",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="wrap each prompt as the user turn of the tokenizer's chat template (default: as the run "
        "was trained, else when the tokenizer has a template of its own, as instruct models do)",
    )
    p.add_argument("--no-baselines", action="store_true", help="leave out the random and planner rows")
    p.add_argument(
        "--seed", type=ascii_int(0), default=0, help="seed of sampling and the random baseline (default 0)"
    )
    p.set_defaults(func=run_evaluate)


def run_evaluate(args: argparse.Namespace) -> int:
    """Evaluate the models and print the table."""
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate
    from safenet_core.evaluation.report import score_rows
    from safenet_core.models.deps import require_train_extra
    from safenet_core.progress import quiet
    from safenet_core.scoring import render_table

    if args.label and len(args.label) != len(args.model):
        raise ConfigError(f"give one `--label` per `--model` ({len(args.model)}), got {len(args.label)}")
    if args.k < 1 or args.batch_size < 1:
        raise ConfigError("`--k` and `--batch-size` must be positive")
    # Before any work: the figures need matplotlib, the models torch and transformers.
    require_train_extra("matplotlib", *(("torch", "transformers") if args.model else ()))
    check_out_dir(args.out)
    labels = args.label or [None] * len(args.model)
    specs = [
        ModelSpec(m, label=lb, prompt_format=args.prompt_format)
        for m, lb in zip(args.model, labels, strict=True)
    ]
    cfg = EvalConfig(
        decode=tuple(dict.fromkeys(args.decode or ["greedy"])),
        k=args.k,
        temperature=args.temperature,
        batch_size=args.batch_size,
        max_new_tokens=args.max_new_tokens,
        limit=args.limit,
        seed=args.seed,
        chat=args.chat,
        baselines=not args.no_baselines,
    )
    report = evaluate(specs, args.envs, args.out, cfg, log=quiet, progress=True)
    print(render_table(score_rows(report)))
    print(f"wrote {args.out}/plans.jsonl, report.json, report.md, {', '.join(report['figures'])}")
    return 0
