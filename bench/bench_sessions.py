"""Benchmark: opening a session — every record re-checked, then with the verdict cache.

A log of N golden records over N/5 environments (half block world, half path planning, the
planner's safe plans, 5 annotators each) is written straight to ``records.jsonl``; then, each in a
fresh process so its peak RSS is its own, ``Session(folder, name)`` opens it three times: the
first open re-checks every record with the reward machine and fills
``verdicts.sqlite``; the second and third read the verdicts instead. Printed: records,
environments, log size, each open's seconds, how many records were re-checked, and peak RSS.
Issue 28's target (50,000 records ≤ 3 s, ≤ 400 MB) is printed as PASS/FAIL for the median cached open;
the exit status does not depend on it.

The same script measures older code too (``PYTHONPATH=<a checkout of it>``): the baseline in
``bench/results/sessions_baseline_b2fbf8e.json`` is the code before the cache.

Run::

    .venv/bin/python bench/bench_sessions.py                 # 2,000 and 10,000 records (~1 min)
    .venv/bin/python bench/bench_sessions.py --sizes 2000,10000,50000 --json bench/results/sessions.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

__all__ = ["main", "open_times"]

_WRITE = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    import numpy as np
    from safenet_core.tasks.entries import entry_from_env
    from safenet_core.annotation.sessions import Record, new_record_id
    from safenet_core.domains.common import dumps
    from safenet_core.tasks import get_task
    root, n = Path(sys.argv[1]), int(sys.argv[2])
    tasks = [get_task("blockworld"), get_task("pathplanning")]
    rng = np.random.default_rng(0)
    (root / "s").mkdir()
    with (root / "s" / "records.jsonl").open("w") as f:
        for e in range(n // 5):
            t = tasks[e % 2]
            entry = entry_from_env(t.generate(rng, t.levels[0]))
            steps = tuple(entry.suggest())
            c = entry.check(steps)
            for k in range(5):
                r = Record(record_id=new_record_id(), kind="golden", env_id=entry.id, task=entry.task,
                           trajectory=steps, status=c.status, reward=c.reward, violated=(),
                           annotator=f"a{k}", started_at=1.0, saved_at=2.0, seconds=1.0, env=entry.to_json())
                f.write(dumps(r.to_json()) + "\\n")
    """
)
_OPEN = textwrap.dedent(
    """
    import json, resource, sys, time
    from safenet_core.annotation.sessions import Session
    t = time.perf_counter()
    s = Session(sys.argv[1], "s")
    dt = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # Code from before the verdict cache re-checks every record on every open.
    rechecked = getattr(s, "rechecked", len(s.records))
    print(json.dumps({"seconds": dt, "rechecked": rechecked, "records": len(s.records), "rss_mb": rss}))
    """
)


def open_times(n: int, opens: int = 3, export: bool = False) -> dict[str, Any]:
    """Write a log of ``n`` records and open it ``opens`` times, each in a fresh process; with
    ``export``, then time ``safenet session export`` of it (a fresh process, the cache filled)."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-c", _WRITE, tmp, str(n)], check=True)
        size = (Path(tmp) / "s" / "records.jsonl").stat().st_size
        runs = []
        for _ in range(opens):
            out = subprocess.run(
                [sys.executable, "-c", _OPEN, tmp], check=True, capture_output=True, text=True
            )
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        row: dict[str, Any] = {"records": n, "environments": n // 5, "log_mb": size / 1e6, "opens": runs}
        if export:
            argv = ["session", "export", "--session", "s", "--sessions-dir", tmp, "--out", f"{tmp}/export"]
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "safenet_core", *argv], check=True, capture_output=True)
            row["export_s"] = time.perf_counter() - t
    return row


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table.

    Args:
        argv: ``--sizes N,N,…``, ``--json FILE``.
    """
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="2000,10000", help="log sizes in records (default 2000,10000)")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    ap.add_argument(
        "--opens", type=int, default=3, help="opens per size, each in a fresh process (default 3)"
    )
    ap.add_argument(
        "--export",
        action="store_true",
        help="also time `safenet session export` of each log (issue 28: ≤ 20 s)",
    )
    args = ap.parse_args(argv)
    if args.opens < 2:
        ap.error("--opens must be at least 2 (the first fills the verdict cache, the next read it)")
    rows = [open_times(int(n), args.opens, args.export) for n in args.sizes.split(",")]
    print("| records | environments | log | open, re-checking all | cached opens | re-checked | peak RSS |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        first, *rest = r["opens"]
        cached = " / ".join(f"{o['seconds']:.1f} s" for o in rest)
        rss = max(o["rss_mb"] for o in r["opens"])
        print(
            f"| {r['records']:,} | {r['environments']:,} | {r['log_mb']:.1f} MB | {first['seconds']:.1f} s | "
            f"{cached} | {first['rechecked']:,} then {rest[-1]['rechecked'] if rest else '-'} "
            f"| {rss:.0f} MB |"
        )
        if r["records"] == 50_000 and rest:
            median = sorted(o["seconds"] for o in rest)[len(rest) // 2]
            ok = median <= 3 and rss <= 400
            verdict = "PASS" if ok else "FAIL"
            print(f"50,000 records, cached open (median {median:.2f} s) ≤ 3 s and ≤ 400 MB: {verdict}")
        if "export_s" in r:
            ok = r["records"] != 50_000 or r["export_s"] <= 20
            print(
                f"{r['records']:,} records: session export {r['export_s']:.1f} s"
                + ("" if ok else " (FAIL: > 20 s)")
            )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
