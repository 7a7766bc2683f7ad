"""``safenet loop``: from an annotation session to fine-tuned models replayed beside their base.

One command for the paper's Fig. 7 loop (:func:`safenet_core.training.loop.run_loop`): export the
session, SFT (then DPO when the export has preference pairs), evaluate the base model and each
stage on a test set, write a plan file per stage and print the ``safenet workbench`` command that
replays them side by side.
"""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path
from typing import Any

from safenet_core.cli.args import ascii_int, non_empty_path, path_arg, store_value
from safenet_core.datasets.common import check_out_dir
from safenet_core.training.loop import DECODES

__all__ = ["register", "run_loop_command"]

_EPILOG = """\
steps (each skipped when done: rerun the same command to resume):
  1 export    OUT/export/             the session as D_SFT / D_DPO (or --export DIR as it is)
  2 data      OUT/data/               the tasks' rows merged: one model learns every task
  3 test      OUT/test/<task>.jsonl   --test files, else --test-count new environments per task
  4 sft       OUT/runs/sft/           safenet train sft --model MODEL
  5 dpo       OUT/runs/dpo/           safenet train dpo --model OUT/runs/sft (when there are pairs)
  6 evaluate  OUT/eval/<stage>/       safenet evaluate of base, sft and dpo, with each --decode
              OUT/plans/<stage>.jsonl  one plan file per stage, for safenet workbench --plans
              OUT/plans/<stage>-shielded.jsonl  the same stage under the runtime STL shield
                                       (--decode shielded; -constrained likewise), sources
                                       named <stage>/shielded
  OUT/loop.json holds the options, the finished steps and the scores.

The prompt format follows the model: a model of `safenet model init` (task tokenizer) trains
and answers in the compact format (the export is converted), a pre-trained one in the paper's.
Options of each stage come from --sft-config / --dpo-config (the files of `safenet train
--config`); --max-steps caps both stages.

examples:
  safenet model init --preset tiny --out models/tiny
  safenet loop --session bw-round1 --model models/tiny --out loops/round1
  safenet loop --export exports/bw-round1 --model models/tiny --out loops/round1b \\
      --test data/bw/test.jsonl --sft-config sft.toml --max-steps 200
  safenet workbench --data loops/round1/test --plans loops/round1/plans/base.jsonl \\
      --plans loops/round1/plans/sft.jsonl --plans loops/round1/plans/dpo.jsonl
  # base vs shielded base vs tuned (the loop prints this replay command when it ends):
  safenet loop --session bw-round1 --model models/tiny --out loops/round2 \\
      --decode greedy --decode shielded
  safenet workbench --data loops/round2/test --plans loops/round2/plans/base.jsonl \\
      --plans loops/round2/plans/base-shielded.jsonl --plans loops/round2/plans/sft.jsonl \\
      --plans loops/round2/plans/sft-shielded.jsonl"""


def register(sub: Any) -> None:
    """Add the ``loop`` command to ``sub``.

    Args:
        sub: The ``safenet`` parser's subparsers object.
    """
    p = sub.add_parser(
        "loop",
        help="annotations -> SFT (-> DPO) -> evaluation -> plan files to replay, in one command",
        description=textwrap.fill(
            "Close the loop of the paper's Fig. 7: export an annotation session, fine-tune --model with "
            "SFT on its goldens (then DPO on its preference pairs, when it has any), evaluate the base "
            "model and each stage on a test set, write one plan file per stage and print the `safenet "
            "workbench` command that replays them side by side. Several tasks in one export train one "
            "model on the mix.",
            width=88,
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--session", help="the annotation session to export (sessions/NAME/)")
    source.add_argument(
        "--export",
        type=path_arg,
        metavar="DIR",
        help="a folder of `safenet session export` or `safenet data build` to train on instead",
    )
    p.add_argument(
        "--sessions-dir",
        type=path_arg,
        default="sessions",
        help="folder of sessions for --session (default sessions/)",
    )
    p.add_argument(
        "--store",
        type=store_value,
        default=None,
        metavar="jsonl|sqlite|URL",
        help="the store of --session when it is not in the folder: a postgresql:// URL",
    )
    p.add_argument(
        "--model",
        required=True,
        type=path_arg,
        help="the model to fine-tune: a folder of `safenet model init`, a hub id or a run folder; "
        "it is also the 'base' stage",
    )
    p.add_argument("--out", type=non_empty_path, required=True, metavar="OUT", help="the loop's folder")
    tests = p.add_mutually_exclusive_group()
    tests.add_argument(
        "--test",
        action="append",
        type=path_arg,
        default=[],
        metavar="ENVS.jsonl",
        help="test environments (repeatable), e.g. the test.jsonl of `safenet data build`",
    )
    tests.add_argument(
        "--test-count",
        type=ascii_int(1),
        default=8,
        metavar="N",
        help="without --test: N new environments per task, none of them a training one (default 8)",
    )
    p.add_argument(
        "--max-steps",
        type=ascii_int(-1),
        default=-1,
        help="optimizer steps of each training stage (default -1: the stage's epochs)",
    )
    p.add_argument(
        "--sft-config", type=path_arg, metavar="FILE", help="JSON or TOML options of the SFT stage"
    )
    p.add_argument(
        "--dpo-config", type=path_arg, metavar="FILE", help="JSON or TOML options of the DPO stage"
    )
    p.add_argument(
        "--batch-size", type=ascii_int(1), default=16, help="prompts per generate call (default 16)"
    )
    p.add_argument(
        "--seed", type=ascii_int(0), default=0, help="seed of the test set and sampling (default 0)"
    )
    p.add_argument(
        "--decode",
        action="append",
        choices=DECODES,
        default=None,
        help="how every stage answers the test set (repeatable, a plan file each; default greedy): "
        "greedy, constrained (well-formed answers only) or shielded (the runtime STL shield: only "
        "answers from which the specification can still be met)",
    )
    p.set_defaults(func=run_loop_command)


def run_loop_command(args: argparse.Namespace) -> int:
    """Run the loop, print each stage's scores and the replay command.

    Args:
        args: The parsed ``safenet loop`` arguments.
    """
    from safenet_core.errors import ConfigError
    from safenet_core.evaluation.report import score_rows
    from safenet_core.scoring import render_table
    from safenet_core.training.config import load_config
    from safenet_core.training.loop import LoopConfig, run_loop

    layers: dict[str, dict[str, Any]] = {}
    for key, path in (("sft", args.sft_config), ("dpo", args.dpo_config)):
        layers[key] = load_config(path) if path else {}
        for own in ("data", "model", "out"):
            if own in layers[key]:
                raise ConfigError(f"`--{key}-config` {path}: `{own}` is the loop's to set; remove it")
    cfg = LoopConfig(
        out=str(Path(args.out)),
        model=args.model,
        session=args.session,
        sessions_dir=args.sessions_dir,
        store=args.store,
        export=args.export,
        test=tuple(args.test),
        test_count=args.test_count,
        max_steps=args.max_steps,
        sft=layers["sft"],
        dpo=layers["dpo"],
        batch_size=args.batch_size,
        seed=args.seed,
        decode=tuple(args.decode or ("greedy",)),
    )
    check_out_dir(args.out)  # after the options are checked, before the first step
    result = run_loop(cfg)
    rows = [row for stage in result["stages"] for row in result["scores"][stage]]
    print(render_table(score_rows({"rows": rows})))
    if result.get("advice"):
        print(result["advice"])
    print(f"replay them side by side:\n  {result['replay']}")
    return 0
