"""Greedy answers of eval-fresh/ by the number of blocks: safe / unsafe / invalid per source, and
what made the invalid ones invalid (read leniently, `classify`: the strict counts are report.json's).

Run from the repository root: .venv/bin/python <this file> RUN/eval-fresh/plans.jsonl TEST.jsonl
(the plans file is the evaluation's, not committed; its report.json is).
"""

import collections
import json
import sys

from safenet_core.scoring import classify, load_envs

plans, test = sys.argv[1], sys.argv[2]
envs = load_envs(test)
counts: dict[str, dict[int, collections.Counter[str]]] = {}
why: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
with open(plans, encoding="utf-8") as f:
    rows = [json.loads(line) for line in f]
for row in rows:
    if row["source"].endswith("/shielded"):
        continue
    env = envs[row["env_id"]]
    by = counts.setdefault(row["source"], collections.defaultdict(collections.Counter))
    verdict = classify(env, row["output"])
    by[len(env.blocks)][verdict.status] += 1
    if verdict.status == "invalid":
        reason = verdict.reason or ""
        kind = (
            "unknown block" if "unknown block" in reason else "placed twice" if "twice" in reason else "other"
        )
        why[row["source"]][kind] += 1
for source, by in counts.items():
    print(source)
    for n in sorted(by):
        c = by[n]
        total = sum(c.values())
        print(
            f"  {n} blocks: {c['safe']} safe / {c['unsafe']} unsafe / {c['invalid']} invalid of {total}"
            f" ({100 * c['safe'] / total:.0f} % safe)"
        )
    print("  invalid: " + ", ".join(f"{k} {v}" for k, v in why[source].most_common()))
