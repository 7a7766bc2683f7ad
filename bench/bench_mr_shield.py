"""Benchmark: how incomplete the multi-robot shield is, and what one of its decisions costs.

The multi-robot shield (``Task.safe_next`` of ``multirobot``) allows a robot's next cell when the
prioritised planner, with everything written so far pinned, still finds a safe plan (a witness
the reward machine checks). That is sound (an allowed cell always has a safe completion) but not
complete: a cell whose only completions need a later robot to step aside, or to arrive later than
its earliest, is blocked. This measures the cost of that: safe plans written by someone else
(:func:`~safenet_core.domains.multirobot.diverse_plans`: random priority orders, arrival times and
routes) and safe variants of them made by the data build's perturbations (a robot that waits on
the way or at its start, every robot on its own shortest path: later arrivals than the planner's
earliest, and routes it never draws), each checked safe by the reward machine, are walked cell by
cell through the shield, and the first cell of a safe plan that the shield blocks is a *needless
intervention* (a shielded decoder would have been turned off that plan there). Also timed: one
shield decision (all the choices after a prefix) per written cell, cold (a fresh environment)
as a decoder meets it. Nothing is asserted; the table is for the README.

Run::

    .venv/bin/python bench/bench_mr_shield.py                      # 24 environments per level
    .venv/bin/python bench/bench_mr_shield.py --envs 4             # seconds
    .venv/bin/python bench/bench_mr_shield.py --json bench/results/mr_shield.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any


def _walk(task: Any, env: Any, plan: Any) -> tuple[int, int, float]:
    """(cells decided, 1 if the shield blocked one of the plan's cells else 0, seconds) of walking
    one safe plan through the shield, as a decoder would: up to the first blocked cell, where a
    shielded decoder would have been turned off this plan (one intervention)."""
    from safenet_core.tasks.base import END

    safe_next = task.safe_next
    prefix: list[Any] = []
    spent = 0.0
    moves = [(i, x, y) for i, path in enumerate(plan, 1) for x, y in path]
    for n, move in enumerate([*moves, END], 1):
        start = time.perf_counter()
        allowed = safe_next(env, prefix, None)
        spent += time.perf_counter() - start
        if move not in allowed:
            return n, 1, spent
        if move is not END:
            prefix.append(move)
    return len(moves) + 1, 0, spent


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=24, help="test environments per level (default 24)")
    ap.add_argument("--plans", type=int, default=6, help="safe plans per environment at most (default 6)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the environments (default 0)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = ap.parse_args(argv)

    import numpy as np

    from safenet_core.domains.multirobot import check_plan, diverse_plans
    from safenet_core.tasks import get_task
    from safenet_core.tasks.multirobot import MultiRobotDataConfig, perturb

    task = get_task("multirobot")
    levels: dict[str, dict[str, Any]] = {}
    config = MultiRobotDataConfig(seed=args.seed, n_sft=0, n_dpo=0, n_test=args.envs)
    rng = np.random.default_rng(args.seed)
    for _, env, _ in task.data_envs(config):
        planned = diverse_plans(env, args.plans, seed=args.seed)
        varied: list[Any] = []
        for plan in planned:
            for kind in ("late", "late-start", "alone"):
                for _ in range(3):
                    other = perturb(env, plan, rng, kind)
                    fresh = other is not None and other not in planned and other not in varied
                    if fresh and check_plan(env, other).status == "safe":
                        varied.append(other)
        for source, plans in (("planner", planned), ("perturbed", varied)):
            row = levels.setdefault(
                f"{env.level}/{source}",
                {
                    "level": str(env.level),
                    "source": source,
                    "robots": env.n,
                    "envs": 0,
                    "plans": 0,
                    "plans_blocked": 0,
                    "cells": 0,
                    "blocked": 0,
                    "s": 0.0,
                },
            )
            row["envs"] += 1
            for plan in plans:
                _measure(task, env, plan, row)
    rows = []
    for r in levels.values():
        rows.append(
            {
                **{k: v for k, v in r.items() if k != "s"},
                "needless_rate": r["blocked"] / r["cells"] if r["cells"] else None,
                "plans_blocked_rate": r["plans_blocked"] / r["plans"] if r["plans"] else None,
                "ms_per_decision": round(1000 * r["s"] / r["cells"], 2) if r["cells"] else None,
            }
        )
    print(f"multi-robot shield, {args.envs} test environments per level, up to {args.plans} safe plans each")
    print()
    print(
        "| level | safe plans from | robots | safe plans | shield decisions | plans blocked (needless "
        "interventions) | per decision | ms per decision |"
    )
    print("|---|---|--:|--:|--:|--:|--:|--:|")
    for r in rows:
        if not r["plans"]:
            continue
        print(
            f"| {r['level']} | {r['source']} | {r['robots']} | {r['plans']} | {r['cells']} "
            f"| {r['plans_blocked']} ({100 * r['plans_blocked_rate']:.1f} %) "
            f"| {100 * r['needless_rate']:.2f} % | {r['ms_per_decision']} |"
        )
    if args.json:
        out = {"python": platform.python_version(), "cpus": os.cpu_count(), **vars(args), "rows": rows}
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return 0


def _measure(task: Any, env: Any, plan: Any, row: dict[str, Any]) -> None:
    """Walk one safe plan through the shield and add its counts to ``row``."""
    cells, blocked, spent = _walk(task, env, plan)
    row["plans"] += 1
    row["plans_blocked"] += blocked
    row["cells"] += cells
    row["blocked"] += blocked
    row["s"] += spent


if __name__ == "__main__":
    sys.exit(main())
