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

from safenet_core.cli._flags import add_flag, attribute_help, field_default, field_types, given_options
from safenet_core.cli.args import non_empty_path
from safenet_core.datasets import build
from safenet_core.datasets.common import check_out_dir
from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.scoring import PlanRow
from safenet_core.tasks import get_task, task_names, tasks

AnyTask = Any

__all__ = ["register", "run_build", "run_schema"]


def _schemas() -> dict[str, type[BaseModel]]:
    """The records ``data schema`` prints: each task's environment, a plan row and a verdict."""
    out: dict[str, type[BaseModel]] = {f"{t.name}-env": t.env_type for t in tasks().values()}
    return {**out, "plan-row": PlanRow, "verdict": Verdict}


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
    b.add_argument("--task", required=True, choices=task_names(), help="which task to build")
    b.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        type=non_empty_path,
        help="folder to write (created; existing files are overwritten)",
    )
    _add_option_flags(b)
    b.set_defaults(func=run_build)

    sc = s.add_parser(
        "schema",
        help="print the JSON schema of an environment or verdict",
        description="Print the JSON schema of the records in the environment files (one object per line).",
    )
    sc.add_argument("model", choices=sorted(_schemas()), help="which record")
    sc.set_defaults(func=run_schema)


def _options() -> tuple[dict[str, list[AnyTask]], dict[str, Any]]:
    """Every data-config field, the tasks that have it, and its type."""
    owners: dict[str, list[AnyTask]] = {}
    types_: dict[str, Any] = {}
    for task in tasks().values():
        for name, tp in field_types(task.data_config).items():
            owners.setdefault(name, []).append(task)
            types_.setdefault(name, tp)
    return owners, types_


def _add_option_flags(b: argparse.ArgumentParser) -> None:
    """One flag per field of the tasks' data configs: shared ones first, then one group per task."""
    owners, types_ = _options()
    groups: dict[str, Any] = {}
    for name, ts in owners.items():
        help_ = attribute_help(ts[0].data_config).get(name, "").rstrip(".").replace("``", "")
        defaults = {t.title: field_default(t.data_config, name) for t in ts}
        if len(set(map(str, defaults.values()))) == 1:
            shown = f"default {next(iter(defaults.values()))}"
        else:
            shown = "default " + ", ".join(f"{v} for {k.lower()}" for k, v in defaults.items())
        if len(ts) == len(tasks()):
            target: Any = b
        else:
            key = " and ".join(t.title.lower() for t in ts)
            target = groups.setdefault(key, b.add_argument_group(key))
        add_flag(target, name, types_[name], help_ if types_[name] is bool else f"{help_} ({shown})")


def run_build(args: argparse.Namespace) -> int:
    """Build the datasets of ``--task`` into ``--out`` and print a summary.

    Args:
        args: The parsed command line.
    """
    task = get_task(args.task)
    owners, _ = _options()
    wrong = [
        "--" + name.replace("_", "-")
        for name, ts in owners.items()
        if getattr(args, name, None) is not None and task not in ts
    ]
    if wrong:
        verb = "does" if len(wrong) == 1 else "do"
        raise ConfigError(
            f"{', '.join(wrong)} {verb} not apply to {task.title.lower()} (`--task {task.name}`)"
        )
    config = task.data_config(**given_options(args, task.data_config))
    check_out_dir(args.out)
    start = time.perf_counter()
    manifest = build(task, config, args.out)
    took = time.perf_counter() - start
    print(f"built {args.task} in {args.out} ({took:.1f} s, seed {config.seed})")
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
    schema = _schemas()[args.model].model_json_schema(mode="serialization")
    json.dump(schema, sys.stdout, indent=2, sort_keys=True)
    sys.stdout.write("\n")
    return 0
