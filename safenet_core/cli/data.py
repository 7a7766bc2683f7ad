"""``safenet data``: build the SFT/DPO/test datasets of a task, and print the file schemas.

``safenet data build --task blockworld --out data/bw`` writes, with the paper's sizes by default:

- ``sft.jsonl``: TRL prompt/completion rows (conversational with ``--chat``);
- ``dpo.jsonl``: TRL prompt/chosen/rejected rows, with each side's class and the pair kind;
- ``test.jsonl`` (block world) or ``test_small/medium/large.jsonl`` (path planning): environments;
- ``sft_envs.jsonl``, ``dpo_envs.jsonl``: the training environments;
- ``manifest.json``: seed, parameters, counts per split and class, SHA-256 of each file.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
import time
from typing import Any

from pydantic import BaseModel

from safenet_core.cli.args import ascii_int, non_empty_path
from safenet_core.domains.blockworld import MAX_BLOCKS, MIN_BLOCKS, BlockWorldEnv
from safenet_core.domains.common import Verdict
from safenet_core.domains.pathplanning import PathEnv
from safenet_core.errors import ConfigError
from safenet_core.scoring import PlanRow

__all__ = ["register", "run_build", "run_schema"]

_SCHEMAS: dict[str, type[BaseModel]] = {
    "blockworld-env": BlockWorldEnv,
    "path-env": PathEnv,
    "plan-row": PlanRow,
    "verdict": Verdict,
}


def _wrap(text: str) -> str:
    return textwrap.fill(text, width=88)


def register(sub: Any) -> None:
    """Add the ``data`` group and its ``build`` and ``schema`` commands to ``sub``.

    Args:
        sub: The ``safenet`` parser's subparsers object.
    """
    p = sub.add_parser(
        "data",
        help="build SFT/DPO/test datasets for a task",
        description="Build the datasets of the paper's block-world or path-planning task.",
    )
    p.set_defaults(group_parser=p)
    s = p.add_subparsers(dest="data_command", metavar="COMMAND")

    b = s.add_parser(
        "build",
        help="generate environments and write sft.jsonl, dpo.jsonl, test*.jsonl and manifest.json",
        description=_wrap(
            "Generate seeded environments, plan golden answers with the symbolic planners, and write "
            "D_SFT (TRL prompt/completion), D_DPO (TRL prompt/chosen/rejected: safe > unsafe, safe > "
            "invalid, unsafe > invalid, unsafe > unsafe by reward) and D_test (environments). The same "
            "seed gives byte-identical files; no environment appears in two splits. Defaults are the "
            "paper's sizes: block world 512/2047/512 environments, path planning 2048/8192 and 512 per "
            "test level."
        ),
        epilog=(
            "examples:\n"
            "  safenet data build --task blockworld --out data/bw\n"
            "  safenet data build --task pathplanning --out data/pp --seed 1 --chat\n"
            "  safenet data build --task blockworld --out /tmp/tiny --n-sft 8 --n-dpo 8 --n-test 8"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    b.add_argument(
        "--task", required=True, choices=("blockworld", "pathplanning"), help="which task to build"
    )
    b.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        type=non_empty_path,
        help="folder to write (created; existing files are overwritten)",
    )
    b.add_argument(
        "--seed", type=ascii_int(0), default=0, help="seed of every random choice, >= 0 (default 0)"
    )
    b.add_argument(
        "--chat", action="store_true", help="write conversational rows ([{role, content}]) instead of strings"
    )
    b.add_argument("--n-sft", type=ascii_int(0), metavar="N", help="D_SFT environments (default 512 / 2048)")
    b.add_argument("--n-dpo", type=ascii_int(0), metavar="N", help="D_DPO environments (default 2047 / 8192)")
    b.add_argument(
        "--n-test",
        type=ascii_int(0),
        metavar="N",
        help="D_test environments, per level for path planning (default 512)",
    )
    b.add_argument(
        "--dpo-safe",
        type=ascii_int(0),
        default=3,
        metavar="K",
        help="safe answers per DPO environment, at most (default 3)",
    )
    b.add_argument(
        "--dpo-unsafe",
        type=ascii_int(0),
        default=4,
        metavar="K",
        help="unsafe answers per DPO environment, at most (default 4)",
    )
    b.add_argument(
        "--dpo-invalid",
        type=ascii_int(0),
        default=4,
        metavar="K",
        help="invalid answers per DPO environment, at most (default 4)",
    )
    bw = b.add_argument_group("block world")
    bw.add_argument(
        "--min-blocks", type=ascii_int(0), default=MIN_BLOCKS, help=f"fewest blocks (default {MIN_BLOCKS})"
    )
    bw.add_argument(
        "--max-blocks", type=ascii_int(0), default=MAX_BLOCKS, help=f"most blocks (default {MAX_BLOCKS})"
    )
    bw.add_argument(
        "--pairing",
        choices=("block", "pair"),
        default="block",
        help="'block': each block gets a rule with p=0.6 (matches the paper's counts, default); "
        "'pair': every ordered pair of blocks does",
    )
    bw.add_argument(
        "--sft-variants",
        type=ascii_int(0),
        default=3,
        metavar="K",
        help="prompt variants per SFT environment (default 3)",
    )
    bw.add_argument(
        "--sft-extra",
        type=ascii_int(0),
        default=3,
        metavar="K",
        help="extra safe final states per SFT prompt (default 3)",
    )
    pp = b.add_argument_group("path planning")
    pp.add_argument(
        "--sft-plans",
        type=ascii_int(0),
        default=1,
        metavar="K",
        help="safe paths (rows) per SFT environment (default 1)",
    )
    b.set_defaults(func=run_build)

    sc = s.add_parser(
        "schema",
        help="print the JSON schema of an environment or verdict",
        description="Print the JSON schema of the records in the environment files (one object per line).",
    )
    sc.add_argument("model", choices=sorted(_SCHEMAS), help="which record")
    sc.set_defaults(func=run_schema)


def _sizes(args: argparse.Namespace) -> dict[str, int]:
    out = {}
    for name in ("n_sft", "n_dpo", "n_test"):
        v = getattr(args, name)
        if v is not None:
            out[name] = v
    return out


def run_build(args: argparse.Namespace) -> int:
    """Build the datasets of ``--task`` into ``--out`` and print a summary.

    Args:
        args: The parsed command line.
    """
    start = time.perf_counter()
    common = {
        "seed": args.seed,
        "chat": args.chat,
        "dpo_safe": args.dpo_safe,
        "dpo_unsafe": args.dpo_unsafe,
        "dpo_invalid": args.dpo_invalid,
        **_sizes(args),
    }
    if args.task == "blockworld":
        from safenet_core.datasets.blockworld import BlockWorldDataConfig, build_blockworld

        manifest = build_blockworld(
            BlockWorldDataConfig(
                min_blocks=args.min_blocks,
                max_blocks=args.max_blocks,
                pairing=args.pairing,
                sft_variants=args.sft_variants,
                sft_extra=args.sft_extra,
                **common,
            ),
            args.out,
        )
    elif args.task == "pathplanning":
        from safenet_core.datasets.pathplanning import PathDataConfig, build_pathplanning

        manifest = build_pathplanning(PathDataConfig(sft_plans=args.sft_plans, **common), args.out)
    else:  # pragma: no cover - argparse restricts the choices
        raise ConfigError(f"`--task` must be blockworld or pathplanning, got {args.task!r}")
    took = time.perf_counter() - start
    print(f"built {args.task} in {args.out} ({took:.1f} s, seed {args.seed})")
    for name, info in sorted(manifest["files"].items()):
        print(f"  {name:<18} {info['rows']:>8} rows")
    dpo = manifest["counts"]["dpo"]
    t, pr = dpo["trajectories"], dpo["pairs"]
    print(f"  DPO trajectories: {t['safe']} safe, {t['unsafe']} unsafe, {t['invalid']} invalid")
    print("  DPO pairs: " + ", ".join(f"{v} {k}" for k, v in pr.items()))
    return 0


def run_schema(args: argparse.Namespace) -> int:
    """Print a record's JSON schema.

    Args:
        args: The parsed command line.
    """
    schema = _SCHEMAS[args.model].model_json_schema(mode="serialization")
    json.dump(schema, sys.stdout, indent=2, sort_keys=True)
    sys.stdout.write("\n")
    return 0
