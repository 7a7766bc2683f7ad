"""Benchmark: training and generation throughput of the local models on this machine.

What it measures (one fresh run folder per measurement, compact data of one task, block world by
default):

1. **SFT tokens/s**: LoRA rank 16 on all projections, batch 8, a fixed number of steps; and full
   fine-tuning with one thread against all threads (the peer of ``reproduce --jobs``: two tasks at
   one thread each beat one task at a time on two threads when 2 threads give less than 2×).
2. **DPO tokens/s**: the same adapter continued with DPO (reference = adapter copy), tokens of
   prompt + chosen + rejected per second.
3. **Generation problems/s** by batch size, greedy and best-of-k (k samples per problem, the
   reward machine picks one).

The model is built from a preset (``tiny`` by default) and trained only a few steps: the numbers
are throughput, not quality. Nothing is asserted; the table is for the README.

Run::

    .venv/bin/python bench/bench_training.py                 # tiny model, about 2 minutes on 2 cores
    .venv/bin/python bench/bench_training.py --quick         # micro model, seconds
    .venv/bin/python bench/bench_training.py --json out.json
    .venv/bin/python bench/bench_training.py --quick --task pathplanning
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


def _train(kind: str, data: Path, model: str, out: Path, steps: int, lora_r: int = 16) -> dict[str, Any]:
    from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_dpo, train_sft

    values = {
        "data": str(data),
        "model": model,
        "out": str(out),
        "max_steps": steps,
        "batch_size": 8,
        "grad_accum": 1,
        "learning_rate": 1e-3 if kind == "sft" else 5e-5,
        "logging_steps": max(1, steps),
        "prompt_format": "compact",
        "lora_r": lora_r,
    }
    if kind == "sft":
        return train_sft(resolve_config(SFTRunConfig, values), log=lambda s: None)
    return train_dpo(resolve_config(DPORunConfig, values), log=lambda s: None)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="micro model and few steps (a smoke run)")
    ap.add_argument("--preset", default=None, help="model preset (default tiny, micro with --quick)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    from safenet_core.tasks import get_task, task_names

    ap.add_argument(
        "--task", default="blockworld", choices=task_names(), help="whose data (default blockworld)"
    )
    args = ap.parse_args(argv)
    preset = args.preset or ("micro" if args.quick else "tiny")
    steps = 3 if args.quick else 30
    batches = (1, 8) if args.quick else (1, 8, 32, 64)
    k = 2 if args.quick else 8
    problems = 8 if args.quick else 64

    from safenet_core.evaluation.generate import best_of_k, generate_texts
    from safenet_core.models import init_model, load_model
    from safenet_core.scoring import load_envs
    from safenet_core.scoring.formats import longest_answer_tokens, prompt_for
    from safenet_core.tasks import tag_names
    from safenet_core.training.compact import convert_dataset

    task = get_task(args.task)
    results: dict[str, Any] = {
        "preset": preset,
        "task": task.name,
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
    }
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        n = 16 if args.quick else 128
        task.build_datasets(task.data_config(n_sft=n, n_dpo=n, n_test=problems), tmp / "raw")
        convert_dataset(tmp / "raw", tmp / "data", base_answers=1)
        init_model(preset, tmp / "model", tags=tag_names())
        import torch

        threads = torch.get_num_threads()
        full: dict[int, float] = {}
        for t in sorted({1, threads}):
            torch.set_num_threads(t)
            run = _train("sft", tmp / "data" / "sft.jsonl", str(tmp / "model"), tmp / f"full{t}", steps, 0)
            full[t] = run["tokens_per_s"]
        torch.set_num_threads(threads)
        results["sft_full_tokens_per_s_by_threads"] = full
        sft = _train("sft", tmp / "data" / "sft.jsonl", str(tmp / "model"), tmp / "sft", steps)
        dpo = _train("dpo", tmp / "data" / "dpo.jsonl", str(tmp / "sft"), tmp / "dpo", steps)
        results["sft_tokens_per_s"] = sft["tokens_per_s"]
        results["dpo_tokens_per_s"] = dpo["tokens_per_s"]
        results["parameters"] = sft["parameters"]
        model, tok = load_model(str(tmp / "dpo"))
        model.eval()
        tests = sorted((tmp / "data").glob("test*.jsonl"))
        envs = [e for f in tests for e in load_envs(f).values()][:problems]
        prompts = [prompt_for(e, "compact") for e in envs]
        longest = longest_answer_tokens(envs, tok) + 8
        gen: list[dict[str, Any]] = []
        for b in batches:
            _, greedy = generate_texts(model, tok, prompts, batch_size=b, max_new_tokens=longest)
            start = time.perf_counter()
            samples, _ = generate_texts(
                model, tok, prompts, batch_size=max(1, b // k), max_new_tokens=longest, num_samples=k
            )
            best_of_k(envs, samples)
            bok = len(prompts) / (time.perf_counter() - start)
            gen.append(
                {
                    "batch": b,
                    "greedy_problems_per_s": round(greedy.problems_per_s, 1),
                    "best_of_k": round(bok, 1),
                }
            )
        results["generation"] = gen
        results["k"] = k

    size = f"{results['parameters']:,} parameters"
    print(f"model preset {preset}, {task.name} data: {size}, {results['cpus']} CPUs")
    print(f"SFT  {results['sft_tokens_per_s']:>10,.0f} tokens/s  (LoRA r=16, batch 8)")
    for t, v in full.items():
        print(f"SFT  {v:>10,.0f} tokens/s  (all weights, batch 8, {t} thread(s))")
    if len(full) > 1:
        one, many = full[1], full[max(full)]
        print(f"     {max(full)} threads give {many / one:.2f}× one thread's throughput")
    print(f"DPO  {results['dpo_tokens_per_s']:>10,.0f} tokens/s  (reference = adapter copy)")
    print()
    print(f"| batch | greedy problems/s | best-of-{k} problems/s |")
    print("|--:|--:|--:|")
    for g in gen:
        print(f"| {g['batch']} | {g['greedy_problems_per_s']} | {g['best_of_k']} |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
