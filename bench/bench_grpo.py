"""Benchmark: GRPO throughput on this machine, and the reward machine's share of a step.

What it measures (compact data of one task, block world by default):

1. **A GRPO run** of a few steps (``safenet train grpo`` through :func:`train_grpo`): prompts/s,
   answers/s and tokens/s (prompt + sampled answer tokens per second of training), and the seconds
   spent in the reward function against the whole run (``reward_share``).
2. **Scoring well-formed answers**: an untrained or briefly trained model writes mostly invalid
   answers, which cost the reward almost nothing, so the share above is a lower bound. Here G
   well-formed answers per prompt (the canonical plan and random plans, safe or not) are scored
   by :class:`PlanReward` (one reward-machine call per environment and trace length) and by its
   peer :class:`TRLReward` (one call per answer); the ratio is the batching's gain, and the
   "share if every answer were valid" puts that cost against the measured GRPO step time.

The model is a fresh preset (``tiny`` by default, ``micro`` with ``--quick``) unless ``--model``
names a run folder (e.g. a tiny SFT run of ``safenet reproduce``, with ``--data`` its prompts).
Nothing is asserted; the table is for the README.

Run::

    .venv/bin/python bench/bench_grpo.py                  # tiny model, about 2 minutes on 2 cores
    .venv/bin/python bench/bench_grpo.py --quick          # micro model, seconds
    .venv/bin/python bench/bench_grpo.py --json out.json --steps 10
    .venv/bin/python bench/bench_grpo.py --model runs/tiny/bw-sft --data runs/tiny/data/bw/sft.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def _well_formed(envs: list[Any], g: int, seed: int = 0) -> tuple[list[str], list[str], list[str]]:
    """``g`` well-formed compact answers per environment (canonical plan first), ids and prompts."""
    import numpy as np

    from safenet_core.scoring.formats import prompt_for, render_plan
    from safenet_core.tasks import task_of

    rng = np.random.default_rng(seed)
    texts, ids, prompts = [], [], []
    for env in envs:
        task = task_of(env)
        plans = [task.canonical_plan(env)] + [task.random_plan(env, rng) for _ in range(g)]
        plans = [p for p in plans if p is not None][:g]
        texts += [render_plan(env, p, "compact") for p in plans]
        ids += [env.id] * len(plans)
        prompts += [prompt_for(env, "compact")] * len(plans)
    return texts, ids, prompts


def _scoring(envs: dict[str, Any], g: int, rounds: int) -> dict[str, Any]:
    from safenet_core.reward import TRLReward
    from safenet_core.scoring import trl_decode
    from safenet_core.training.grpo import PlanReward, strict_decode

    texts, ids, prompts = _well_formed(list(envs.values()), g)
    out: dict[str, Any] = {"answers": len(texts)}
    strict = PlanReward(strict_decode(envs))
    peers: dict[str, TRLReward] = {
        "batched_strict": strict,
        "batched_lenient": PlanReward(trl_decode(envs)),
        "per_answer_lenient": TRLReward(trl_decode(envs)),
    }
    best = dict.fromkeys(peers, float("inf"))
    for reward in peers.values():
        reward(texts, env_id=ids, prompts=prompts)  # builds and caches each environment's machine
    # Interleaved rounds, the fastest of each kept: other work on a shared machine slows a round,
    # never speeds one up.
    for _ in range(rounds):
        for name, reward in peers.items():
            start = time.perf_counter()
            reward(texts, env_id=ids, prompts=prompts)
            best[name] = min(best[name], time.perf_counter() - start)
    for name, seconds in best.items():
        out[f"{name}_answers_per_s"] = round(len(texts) / seconds, 1)
    _, status = strict.classify(texts, env_id=ids, prompts=prompts)
    out["safe_fraction"] = round(status.count("safe") / len(status), 3)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="micro model, few steps and prompts (a smoke run)")
    ap.add_argument("--preset", default=None, help="model preset (default tiny, micro with --quick)")
    ap.add_argument("--model", default=None, help="a run or model folder to start from instead of a preset")
    ap.add_argument("--data", default=None, help="compact prompts (sft.jsonl) with their *_envs.jsonl beside")
    ap.add_argument("--steps", type=int, default=None, help="GRPO steps (default 6, 2 with --quick)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    from safenet_core.tasks import get_task, task_names

    ap.add_argument(
        "--task", default="blockworld", choices=task_names(), help="whose data (default blockworld)"
    )
    args = ap.parse_args(argv)
    preset = args.preset or ("micro" if args.quick else "tiny")
    steps = args.steps or (2 if args.quick else 6)
    g, batch, accum = (4, 4, 2) if args.quick else (8, 8, 4)

    from safenet_core.models import init_model
    from safenet_core.scoring import load_envs
    from safenet_core.tasks import tag_names
    from safenet_core.training.compact import convert_dataset
    from safenet_core.training.grpo import resolve_grpo_config, train_grpo

    task = get_task(args.task)
    results: dict[str, Any] = {
        "task": task.name,
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "num_generations": g,
        "answers_per_step": batch * accum,
        "prompts_per_step": batch * accum // g,
    }
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        if args.data:
            data = Path(args.data)
        else:
            n = 16 if args.quick else 64
            task.build_datasets(task.data_config(n_sft=n, n_dpo=4, n_test=4), tmp / "raw")
            convert_dataset(tmp / "raw", tmp / "data", base_answers=1)
            data = tmp / "data" / "sft.jsonl"
        if args.model:
            model = args.model
        else:
            init_model(preset, tmp / "model", tags=tag_names())
            model = str(tmp / "model")
        results["model"] = args.model or f"fresh {preset} preset"
        cfg = resolve_grpo_config(
            {"data": str(data), "model": model, "out": str(tmp / "grpo")},
            {"prompt_format": "compact", "num_generations": g, "batch_size": batch, "grad_accum": accum},
            {"max_steps": steps, "logging_steps": 1, "save_steps": 10**6},
        )
        s = train_grpo(cfg, log=lambda line: None)
        wall = s["train_wall_s"]
        results |= {
            "steps": s["steps"],
            "parameters": s["parameters"],
            "grpo_wall_s": wall,
            "step_s": round(wall / s["steps"], 2),
            "prompts_per_s": round(s["steps"] * results["prompts_per_step"] / wall, 2),
            "answers_per_s": s["answers_per_s"],
            "tokens_per_s": s["tokens_per_s"],
            "reward_seconds": s["reward_seconds"],
            "reward_share": s["reward_share"],
            "safe_fraction_last": s["safe_fraction_last"],
        }
        metrics = [json.loads(line) for line in (tmp / "grpo" / "metrics.jsonl").read_text().splitlines()]
        invalid = [r["invalid_fraction"] for r in metrics if "invalid_fraction" in r]
        results["invalid_fraction_mean"] = round(sum(invalid) / len(invalid), 3) if invalid else None
        envs: dict[str, Any] = {}
        for f in sorted(data.parent.glob("*_envs.jsonl")):
            envs.update(load_envs(f))
        pool = dict(list(envs.items())[: 8 if args.quick else 64])
        scoring = _scoring(pool, g, rounds=2 if args.quick else 5)
        results["scoring"] = scoring
        per_answer_s = 1 / scoring["batched_strict_answers_per_s"]
        results["reward_share_if_all_valid"] = round(
            per_answer_s * results["answers_per_step"] / results["step_s"], 4
        )

    sc = results["scoring"]
    print(
        f"GRPO on {task.name}, {results['model']} ({results['parameters']:,} parameters), "
        f"{results['cpus']} CPUs: {g} answers per prompt, {results['answers_per_step']} per step"
    )
    print()
    print("| measure | value |")
    print("|---|--:|")
    print(f"| seconds per step | {results['step_s']} |")
    print(f"| prompts/s | {results['prompts_per_s']} |")
    print(f"| answers/s | {results['answers_per_s']} |")
    print(f"| tokens/s (prompt + answer) | {results['tokens_per_s']} |")
    print(
        f"| reward share of the run (answers {100 * (results['invalid_fraction_mean'] or 0):.0f} % invalid) "
        f"| {100 * results['reward_share']:.2f} % |"
    )
    print(
        "| reward share if every answer were well-formed | "
        f"{100 * results['reward_share_if_all_valid']:.2f} % |"
    )
    print()
    print(
        f"Scoring {sc['answers']} well-formed answers ({g} per environment, "
        f"{100 * sc['safe_fraction']:.0f} % safe):"
    )
    print()
    print("| reward | answers/s | × per-answer |")
    print("|---|--:|--:|")
    peer = sc["per_answer_lenient_answers_per_s"]
    for name in ("batched_strict", "batched_lenient", "per_answer_lenient"):
        v = sc[f"{name}_answers_per_s"]
        print(f"| {name.replace('_', ' ')} | {v:,.0f} | {v / peer:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
