"""Benchmark: task domains — planners, dataset builds at the paper's sizes, and plan scoring.

What it measures:

1. **Planners**, per environment, by size: block world with n = 3..9 blocks (first safe order,
   up to 4 orders as the SFT builder asks) and path planning per level (shortest plan, 4 diverse
   plans). Environments come from the seeded generators; time is the mean over them.
2. **Dataset builds** at the paper's sizes (``safenet data build`` defaults): wall time and peak
   resident memory of a fresh child process per task, plus the rows written.
3. **Scoring throughput**: parse + classify + count of a plan file with safe, unsafe and invalid
   answers (``safenet plans score``), answers per second.

The issue's targets (2-core machine: path planning ≤ 60 s, block world ≤ 20 s, peak memory
< 2 GiB, planners < 10 ms per environment at the largest sizes) are printed as PASS/FAIL lines;
they never change the exit status. A Markdown table for the README comes last.

Run::

    .venv/bin/python bench/bench_domains.py            # full run, about a minute on 2 cores
    .venv/bin/python bench/bench_domains.py --quick    # smoke run, a few seconds
    .venv/bin/python bench/bench_domains.py --json results.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.datasets.blockworld import BlockWorldDataConfig
from safenet_core.datasets.pathplanning import PathDataConfig
from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import dumps
from safenet_core.planners.blockworld import solve
from safenet_core.planners.pathplanning import diverse_plans, shortest_plan
from safenet_core.prompts import blockworld as bw_prompts
from safenet_core.prompts import pathplanning as pp_prompts
from safenet_core.scoring import load_envs, read_plans, score_plans

PLANNER_TARGET_MS = 10.0
BUILD_TARGET_S = {"blockworld": 20.0, "pathplanning": 60.0}
MEMORY_TARGET_MIB = 2048.0


def _mean_ms(fn: Any, items: list[Any]) -> float:
    fn(items[0])  # warm caches (formula compilation, reward machines)
    start = time.perf_counter()
    for it in items:
        fn(it)
    return 1e3 * (time.perf_counter() - start) / len(items)


def bench_planners(count: int) -> list[dict[str, Any]]:
    """Mean planner time per environment for each size."""
    rows: list[dict[str, Any]] = []
    rng = np.random.default_rng(0)
    for n in range(bw.MIN_BLOCKS, bw.MAX_BLOCKS + 1):
        envs = [bw.generate(rng, n)[0] for _ in range(count)]
        rows.append(
            {
                "task": "blockworld",
                "size": f"n={n}",
                "first_ms": _mean_ms(lambda e: solve(e, limit=1), envs),
                "k4_ms": _mean_ms(lambda e: solve(e, limit=4), envs),
            }
        )
    for level in ("small", "medium", "large"):
        size, obstacles = pp.LEVELS[level]
        envs = [pp.generate(rng, size=size, obstacles=obstacles, level=level) for _ in range(count)]
        rows.append(
            {
                "task": "pathplanning",
                "size": f"{level} ({size[0]}-{size[1]})",
                "first_ms": _mean_ms(shortest_plan, envs),
                "k4_ms": _mean_ms(lambda e: diverse_plans(e, 4), envs),
            }
        )
    return rows


_CHILD = """
import sys, time
from safenet_core.datasets import build
from safenet_core.tasks import get_task
task = get_task({task!r})
start = time.perf_counter()
manifest = build(task, task.data_config({kwargs}), sys.argv[1])
print(time.perf_counter() - start)
"""


def bench_build(task: str, out: Path, quick: bool) -> dict[str, Any]:
    """Build one task in a child process; wall time, peak RSS and the manifest's counts."""
    if task == "blockworld":
        kwargs = "n_sft=32, n_dpo=64, n_test=32" if quick else ""
    else:
        kwargs = "n_sft=64, n_dpo=128, n_test=32" if quick else ""
    code = _CHILD.format(task=task, kwargs=kwargs)
    proc = subprocess.Popen([sys.executable, "-P", "-c", code, str(out)], stdout=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    stdout = proc.stdout.read() if proc.stdout else ""
    if status != 0:
        raise SystemExit(f"building {task} failed (status {status})")
    manifest = json.loads((out / "manifest.json").read_text())
    dpo = manifest["counts"]["dpo"]
    size = sum(f.stat().st_size for f in out.iterdir())
    return {
        "task": task,
        "seconds": float(stdout.strip().splitlines()[-1]),
        "peak_mib": usage.ru_maxrss / 1024,  # Linux reports KiB
        "sft_rows": manifest["counts"]["sft"]["rows"],
        "dpo_trajectories": sum(dpo["trajectories"].values()),
        "dpo_pairs": dpo["rows"],
        "disk_mib": size / 2**20,
    }


def bench_scoring(out: Path, task: str) -> dict[str, Any]:
    """Write a plan file of safe, unsafe and invalid answers for the test environments; score it."""
    tests = sorted(out.glob("test*.jsonl"))
    envs: dict[str, Any] = {}
    for f in tests:
        envs.update(load_envs(f))
    plans = out / "bench_plans.jsonl"
    rng = np.random.default_rng(1)
    with plans.open("w", encoding="utf-8") as f:
        for env_id, env in envs.items():
            if isinstance(env, bw.BlockWorldEnv):
                good = bw_prompts.render_answer(solve(env, limit=1)[0], bw_prompts.BlockPromptVariant())
                shuffled = [env.blocks[int(i)] for i in rng.permutation(env.n)]
                other = bw_prompts.render_answer(shuffled, bw_prompts.BlockPromptVariant())
            else:
                plan = shortest_plan(env) or [env.start]
                good = pp_prompts.render_answer(plan, pp_prompts.PathPromptVariant())
                other = pp_prompts.render_answer(plan[:-1] or plan, pp_prompts.PathPromptVariant())
            for source, text in (("oracle", good), ("other", other), ("broken", good[: len(good) // 2])):
                f.write(dumps({"env_id": env_id, "output": text, "source": source}) + "\n")
    n = 3 * len(envs)
    start = time.perf_counter()
    rows = score_plans(envs, read_plans(plans))
    took = time.perf_counter() - start
    oracle = [r for r in rows if r.source == "oracle" and r.level == "all"] or [
        r for r in rows if r.source == "oracle"
    ]
    return {
        "task": task,
        "answers": n,
        "seconds": took,
        "per_second": n / took,
        "oracle_r_safe": oracle[0].r_safe,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes: a smoke run in seconds")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    print(f"python {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}")
    print(
        f"paper sizes: block world {BlockWorldDataConfig().n_sft}/{BlockWorldDataConfig().n_dpo}/"
        f"{BlockWorldDataConfig().n_test}, path planning {PathDataConfig().n_sft}/{PathDataConfig().n_dpo}/"
        f"3×{PathDataConfig().n_test}" + (" (not built: --quick)" if args.quick else "")
    )
    results: dict[str, Any] = {"quick": args.quick}

    planners = bench_planners(20 if args.quick else 200)
    results["planners"] = planners
    print("\nplanner time per environment (mean)")
    for r in planners:
        print(
            f"  {r['task']:<13} {r['size']:<16} first {r['first_ms']:7.3f} ms   4 plans {r['k4_ms']:7.3f} ms"
        )

    builds, scores = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for task in ("blockworld", "pathplanning"):
            out = Path(tmp) / task
            b = bench_build(task, out, args.quick)
            builds.append(b)
            scores.append(bench_scoring(out, task))
    results["builds"], results["scoring"] = builds, scores
    print("\ndataset builds (child process each)")
    for b in builds:
        print(
            f"  {b['task']:<13} {b['seconds']:6.1f} s  peak {b['peak_mib']:6.0f} MiB  "
            f"SFT {b['sft_rows']} rows, DPO {b['dpo_trajectories']} trajectories / "
            f"{b['dpo_pairs']} pairs, {b['disk_mib']:.0f} MiB on disk"
        )
    print("\nparse + score throughput")
    for s in scores:
        print(
            f"  {s['task']:<13} {s['answers']} answers in {s['seconds']:.2f} s = {s['per_second']:,.0f}/s, "
            f"oracle R_safe {100 * s['oracle_r_safe']:.1f}%"
        )

    print("\ntargets")
    largest = {
        "blockworld": planners[len(range(bw.MIN_BLOCKS, bw.MAX_BLOCKS + 1)) - 1],
        "pathplanning": planners[-1],
    }
    for task, row in largest.items():
        ok = max(row["first_ms"], row["k4_ms"]) < PLANNER_TARGET_MS
        print(f"  {'PASS' if ok else 'FAIL'} {task} planner at {row['size']} < {PLANNER_TARGET_MS:.0f} ms")
    for b in builds:
        scope = " (quick sizes, not the target's)" if args.quick else ""
        ok = b["seconds"] <= BUILD_TARGET_S[b["task"]]
        print(f"  {'PASS' if ok else 'FAIL'} {b['task']} build ≤ {BUILD_TARGET_S[b['task']]:.0f} s{scope}")
        ok = b["peak_mib"] < MEMORY_TARGET_MIB
        print(f"  {'PASS' if ok else 'FAIL'} {b['task']} peak memory < {MEMORY_TARGET_MIB:.0f} MiB{scope}")
    for s in scores:
        print(f"  {'PASS' if s['oracle_r_safe'] == 1.0 else 'FAIL'} {s['task']} oracle scores 100% safe")

    print("\n| task | what | result |\n|---|---|---|")
    for r in planners:
        print(
            f"| {r['task']} | planner {r['size']} | {r['first_ms']:.2f} ms first, {r['k4_ms']:.2f} ms for 4 |"
        )
    for b in builds:
        print(
            f"| {b['task']} | build{' (quick)' if args.quick else ''} | {b['seconds']:.1f} s, "
            f"{b['peak_mib']:.0f} MiB peak, {b['dpo_trajectories']} trajectories, {b['dpo_pairs']} pairs |"
        )
    for s in scores:
        print(f"| {s['task']} | parse + score | {s['per_second']:,.0f} answers/s |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
