"""Where the rejected answers of on-policy DPO pairs go wrong: the step of each (cut) rejected path.

``python bench/dpo_pairs_where.py RUN/runs/dpo_pairs.jsonl ...`` prints, per file, a JSON object:
the pairs, how many rejected answers end with ``</path>`` (the decisive step was to stop) and how
many leave the chosen answer at each cell index (1 = the first move after the start cell).
"""

from __future__ import annotations

import json
import re
import sys
from collections import Counter


def where(path: str) -> dict[str, object]:
    steps: Counter[str] = Counter()
    n = 0
    with open(path, encoding="utf-8") as f:
        for line in f:
            row = json.loads(line)
            n += 1
            pieces = re.findall(r"\(\d+,\d+\)|</path>", row["rejected"])
            steps["end" if pieces and pieces[-1] == "</path>" else str(len(pieces) - 1)] += 1
    return {"file": path, "pairs": n, "rejected_step": dict(sorted(steps.items(), key=lambda kv: kv[0]))}


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(where(p)))
