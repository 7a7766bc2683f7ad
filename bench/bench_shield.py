"""Benchmark: what the runtime STL shield costs, against greedy and constrained decoding.

For each task (block world, path planning), the same test environments (every level, drawn by the
task's generator) are answered three times by the same model at the same batch size, in one run
(rounds of all three, the fastest of each kept); greedy's answer cap is the longest answer's
tokens and a margin, the masked decodes' is ``safenet evaluate``'s (the longest answer in
characters, which no tokenization of it exceeds):

- **greedy**: free decoding (the paper's);
- **constrained**: the answer grammar over the token mask (always well-formed);
- **shielded**: grammar and shield (always safe on a feasible environment).

It prints problems/s and milliseconds per generated token of each, the ratio of each to greedy (the
targets for shielded: at least 0.5× greedy's problems/s, at most 1.5× its time per token), the
mask's own cost per generated token, the safe rate and the shield's intervention rate, and the
time to decode the tokenizer's vocabulary and build its prefix tree (once per tokenizer).
``--model DIR`` measures a model folder instead of an untrained preset (e.g. the SmolLM2 folder
of ``safenet model init --preset smollm2-135m-instruct``, with ``--prompt-format paper``).
An untrained model writes until the answer cap when decoding freely, but stops at the end of the
plan under the grammar, so problems/s flatters the grammar-bound decodings; tokens/s is the
per-token cost, and shielded against constrained isolates the shield's own work. Nothing is
asserted; the table is for the README.

Run::

    .venv/bin/python bench/bench_shield.py                 # tiny model, 64 problems per task
    .venv/bin/python bench/bench_shield.py --quick         # micro model, 8 problems: seconds
    .venv/bin/python bench/bench_shield.py --preset micro --problems 128 --batch 32 --json out.json
    .venv/bin/python bench/bench_shield.py --model models/smollm2 --prompt-format paper --problems 4 --batch 4
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

DECODES = ("greedy", "constrained", "shielded")


def _envs(task: Any, problems: int, seed: int) -> list[Any]:
    """``problems`` environments spread over the task's test levels, from its generator."""
    import numpy as np

    rng = np.random.default_rng(seed)
    levels = task.levels
    return [task.generate(rng, levels[i % len(levels)]) for i in range(problems)]


def _measure(
    model: Any, tok: Any, task: Any, envs: list[Any], batch: int, repeat: int, fmt: str = "compact"
) -> list[dict[str, Any]]:
    from safenet_core.evaluation.evaluate import masked_caps
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.evaluation.shield import intervention_rate, step_intervention_rate
    from safenet_core.scoring import classify
    from safenet_core.scoring.formats import longest_answer_tokens, prompt_for

    prompts = [prompt_for(e, fmt) for e in envs]  # type: ignore[arg-type]
    cap = longest_answer_tokens(envs, tok, fmt) + 8  # type: ignore[arg-type]
    # A mask may spell an answer in more tokens than its usual tokenization: masked decodes get
    # safenet evaluate's cap in characters, so none is cut.
    char_caps = masked_caps(envs, fmt)  # type: ignore[arg-type]
    # Warm up the kernels once so the first decode measured is not the slowest for that reason.
    generate_texts(model, tok, prompts[:batch], batch_size=batch, max_new_tokens=4)
    best: dict[str, tuple[list[list[str]], Any]] = {}
    # Rounds of every decode in turn, the fastest of each kept: the machine's load changes
    # between decodes less than between rounds.
    for _ in range(repeat):
        for decode in DECODES:
            answers, stats = generate_texts(
                model,
                tok,
                prompts,
                batch_size=batch,
                max_new_tokens=cap if decode == "greedy" else char_caps,
                constrain=envs if decode != "greedy" else None,
                shield=decode == "shielded",
            )
            if decode not in best or stats.wall_s < best[decode][1].wall_s:
                best[decode] = (answers, stats)
    rows = []
    for decode in DECODES:
        answers, stats = best[decode]
        safe = sum(classify(e, a[0]).status == "safe" for e, a in zip(envs, answers, strict=True))
        rate = step_rate = None
        if stats.shield is not None:
            counts = [c for per_prompt in stats.shield for c in per_prompt]
            rate, step_rate = intervention_rate(counts), step_intervention_rate(counts)
        rows.append(
            {
                "task": task.name,
                "decode": decode,
                "problems": stats.problems,
                "problems_per_s": round(stats.problems_per_s, 2),
                "tokens_per_s": round(stats.new_tokens / stats.wall_s, 1) if stats.wall_s > 0 else None,
                "ms_per_token": round(1000 * stats.wall_s / stats.new_tokens, 2)
                if stats.new_tokens
                else None,
                "mask_ms_per_token": round(1000 * stats.mask_s / stats.new_tokens, 3)
                if stats.new_tokens
                else None,
                "cut": stats.cut_answers,
                "safe_rate": round(safe / len(envs), 4),
                "intervention_rate": None if rate is None else round(rate, 4),
                "step_intervention_rate": None if step_rate is None else round(step_rate, 4),
            }
        )
    base = rows[0]
    for r in rows:
        r["problems_vs_greedy"] = round(r["problems_per_s"] / base["problems_per_s"], 2)
        if r["tokens_per_s"] and base["tokens_per_s"]:
            r["tokens_vs_greedy"] = round(r["tokens_per_s"] / base["tokens_per_s"], 2)
        if r["ms_per_token"] and base["ms_per_token"]:
            r["time_per_token_vs_greedy"] = round(r["ms_per_token"] / base["ms_per_token"], 2)
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table; returns 0."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="micro model and 8 problems per task (a smoke run)")
    ap.add_argument("--preset", default=None, help="model preset (default tiny, micro with --quick)")
    ap.add_argument(
        "--problems", type=int, default=None, help="problems per task (default 64, 8 with --quick)"
    )
    ap.add_argument(
        "--batch", type=int, default=None, help="prompts per generate call (default 32, 4 with --quick)"
    )
    ap.add_argument(
        "--task",
        action="append",
        choices=("blockworld", "pathplanning", "multirobot"),
        help="repeat; default block world and path planning",
    )
    ap.add_argument(
        "--repeat", type=int, default=None, help="rounds, the fastest kept (default 3, 1 with --quick)"
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the environments and the model (default 0)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    ap.add_argument("--model", metavar="DIR", help="a model folder to measure instead of an untrained preset")
    ap.add_argument(
        "--prompt-format", choices=("compact", "paper"), default="compact", help="prompts (default compact)"
    )
    args = ap.parse_args(argv)
    preset = args.preset or ("micro" if args.quick else "tiny")
    problems = args.problems or (8 if args.quick else 64)
    batch = args.batch or (4 if args.quick else 32)
    repeat = args.repeat or (1 if args.quick else 3)

    import time

    from safenet_core.evaluation.token_mask import Vocabulary, token_texts
    from safenet_core.models import init_model, load_model
    from safenet_core.tasks import get_task, tag_names

    results: dict[str, Any] = {
        "preset": args.model or preset,
        "problems": problems,
        "batch": batch,
        "repeat": repeat,
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "rows": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.model
        if folder is None:
            init_model(preset, Path(tmp) / "model", tags=tag_names(), seed=args.seed)
            folder = str(Path(tmp) / "model")
        model, tok = load_model(folder)
        model.eval()
        # The vocabulary's texts and prefix tree: built once per tokenizer (timed apart here).
        start = time.perf_counter()
        texts = token_texts(tok)
        decode_s = time.perf_counter() - start
        trie = Vocabulary(texts, int(tok.eos_token_id))
        results["vocabulary"] = {
            "tokens": len(texts),
            "decode_s": round(decode_s, 3),
            "trie_build_s": round(trie.build_s, 3),
        }
        Vocabulary.of(tok)  # cached for the decodes below
        for name in args.task or ["blockworld", "pathplanning"]:
            task = get_task(name)
            envs = _envs(task, problems, args.seed)
            results["rows"] += _measure(model, tok, task, envs, batch, repeat, args.prompt_format)

    what = args.model or f"model preset {preset} (untrained)"
    v = results["vocabulary"]
    print(
        f"{what}, {args.prompt_format} prompts, {problems} problems per task, batch {batch}, "
        f"fastest of {repeat} round(s), {results['cpus']} CPUs"
    )
    print(
        f"vocabulary: {v['tokens']} tokens decoded in {v['decode_s']} s, prefix tree built in "
        f"{v['trie_build_s']} s"
    )
    print()
    print(
        "| task | decode | problems/s | × greedy | ms/token | × greedy | mask ms/token | safe | cut "
        "| intervention rate per token / per plan step |"
    )
    print("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|")
    for r in results["rows"]:
        rate = "–"
        if r["intervention_rate"] is not None:
            rate = f"{100 * r['intervention_rate']:.1f}% / {100 * r['step_intervention_rate']:.1f}%"
        print(
            f"| {r['task']} | {r['decode']} | {r['problems_per_s']} | {r['problems_vs_greedy']:.2f} "
            f"| {r['ms_per_token']} | {r.get('time_per_token_vs_greedy', float('nan')):.2f} "
            f"| {r['mask_ms_per_token']} | {100 * r['safe_rate']:.1f}% | {r['cut']} | {rate} |"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
