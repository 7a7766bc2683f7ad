"""Benchmark: opening a session — every record re-checked, then with the verdict cache.

A log of N golden records over N/5 environments (half block world, half path planning, the
planner's safe plans, 5 annotators each) is written straight to ``records.jsonl``; then, each in a
fresh process so its peak RSS is its own, ``Session(folder, name)`` opens it three times: the
first open re-checks every record with the reward machine, fills ``verdicts.sqlite`` and writes
``index.snapshot``; the second and third take the lines from the snapshot instead. A last,
read-only open with the snapshot moved aside reads every line and its verdict from the cache.
Printed: records, environments, log size, each open's seconds, how many records were re-checked,
how many lines came from the snapshot, the open without it, and peak RSS.
Issue 28's target (50,000 records ≤ 3 s, ≤ 400 MB) is printed as PASS/FAIL for the median cached open;
the exit status does not depend on it.

``--store sqlite`` moves each log into ``records.sqlite`` (``session migrate``) before the opens.
``--saves N`` times ``Session.append`` (the durable write a confirmed save waits for, the catch-up
with other writers included) N times per store, all stores in one process on one disk: JSON
Lines, SQLite and, where a server can be had (``--pg-url``, or a throwaway one as root),
PostgreSQL with fsync on; issue 28's targets (p95 ≤ 20 ms SQLite, ≤ 30 ms PostgreSQL).

The same script measures older code too (``PYTHONPATH=<a checkout of it>``): the baseline in
``bench/results/sessions_baseline_b2fbf8e.json`` is the code before the cache.

Run::

    .venv/bin/python bench/bench_sessions.py                 # 2,000 and 10,000 records (~1 min)
    .venv/bin/python bench/bench_sessions.py --sizes 2000,10000,50000 --json bench/results/sessions.json
    .venv/bin/python bench/bench_sessions.py --sizes 50000 --store sqlite \\
        --json bench/results/sessions_sqlite.json
    .venv/bin/python bench/bench_sessions.py --sizes 0 --saves 500 --json bench/results/session_saves.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

__all__ = ["main", "open_times", "save_times"]

# `-P`: `python -c` puts the current folder first on sys.path, so run from a checkout the child
# processes imported that checkout's code whatever PYTHONPATH said (a comparison of two codes
# measured one code twice).
_PYTHON = (sys.executable, "-P")

# The log: 5 annotators' goldens per environment, each with its own time (2-240 s): the team
# summary keeps every time sorted, and a constant time (as here before) hid a quadratic insert.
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
    times = np.random.default_rng(1)  # apart: the environments stay those of rng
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
                           annotator=f"a{k}", started_at=1.0, saved_at=2.0,
                           seconds=round(float(times.uniform(2, 240)), 3), env=entry.to_json())
                f.write(dumps(r.to_json()) + "\\n")
    """
)
_OPEN = textwrap.dedent(
    """
    import json, resource, sys, time
    from safenet_core.annotation.sessions import Session
    t = time.perf_counter()
    # The folder's store is found (records.jsonl, or records.sqlite once migrated); older code
    # without stores takes no `store` argument.
    s = Session(sys.argv[1], "s", read_only=sys.argv[3:] == ["read-only"])
    dt = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # Code from before the verdict cache re-checks every record on every open.
    rechecked = getattr(s, "rechecked", len(s.records))
    snap = getattr(s, "from_snapshot", 0)  # log lines taken from the open's snapshot (code before it: 0)
    print(json.dumps({"seconds": dt, "rechecked": rechecked, "records": len(s.records), "rss_mb": rss,
                      "from_snapshot": snap}))
    """
)

# `safenet session export` in this process, then the CPU seconds it and its worker processes used:
# with enough cores an export's wall time is bounded below by the parent's share (it writes the files).
_EXPORT = textwrap.dedent(
    """
    import json, resource, sys
    from safenet_core.cli import main
    rc = main(sys.argv[1:])
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    print(json.dumps({"rc": rc, "parent_cpu_s": me.ru_utime + me.ru_stime,
                      "workers_cpu_s": kids.ru_utime + kids.ru_stime}))
    """
)


def open_times(n: int, opens: int = 3, export: bool = False, store: str = "jsonl") -> dict[str, Any]:
    """Write a log of ``n`` records (moved into ``store``) and open it ``opens`` times, each in a
    fresh process; with ``export``, then time ``safenet session export`` of it (the cache filled)."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([*_PYTHON, "-c", _WRITE, tmp, str(n)], check=True)
        size = (Path(tmp) / "s" / "records.jsonl").stat().st_size
        if store != "jsonl":
            from safenet_core.annotation.sessions import Session

            Session(tmp, "s", check=False, store=store).close()
            size = (Path(tmp) / "s" / "records.sqlite").stat().st_size
        runs = []
        for _ in range(opens):
            out = subprocess.run(
                [*_PYTHON, "-c", _OPEN, tmp, store], check=True, capture_output=True, text=True
            )
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
        # The same open without the snapshot (the verdict cache only): moved aside, then back.
        snap, aside = Path(tmp) / "s" / "index.snapshot", Path(tmp) / "index.snapshot"
        if snap.exists():
            snap.rename(aside)
        out = subprocess.run(  # read-only: it writes no snapshot of its own
            [*_PYTHON, "-c", _OPEN, tmp, store, "read-only"], check=True, capture_output=True, text=True
        )
        without = json.loads(out.stdout.strip().splitlines()[-1])
        if aside.exists():
            aside.replace(snap)
        row: dict[str, Any] = {
            "records": n,
            "environments": n // 5,
            "store": store,
            "log_mb": size / 1e6,
            "opens": runs,
            "without_snapshot": without,
        }
        if export:  # one process, then one per core (the default): the same files, compared
            for workers, key in (("1", "export_s"), ("0", "export_parallel_s")):
                out = f"{tmp}/export-{workers}"
                argv = ["session", "export", "--session", "s", "--sessions-dir", tmp, "--out", out]
                t = time.perf_counter()
                done = subprocess.run(
                    [*_PYTHON, "-c", _EXPORT, *argv, "--workers", workers],
                    check=True,
                    capture_output=True,
                    text=True,
                )
                row[key] = time.perf_counter() - t
                cpu = json.loads(done.stdout.strip().splitlines()[-1])
                if cpu["rc"] != 0:
                    raise SystemExit(f"session export failed: {done.stderr.strip()[-2000:]}")
                row[key.replace("_s", "_parent_cpu_s", 1)] = cpu["parent_cpu_s"]
                row[key.replace("_s", "_workers_cpu_s", 1)] = cpu["workers_cpu_s"]
            row["export_workers"] = min(os.cpu_count() or 1, 8)
            row["export_identical"] = _same_tree(Path(f"{tmp}/export-1"), Path(f"{tmp}/export-0"))
    return row


def _same_tree(a: Path, b: Path) -> bool:
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    others = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    return files == others and all((a / f).read_bytes() == (b / f).read_bytes() for f in files)


def save_times(saves: int, pg_url: str | None) -> list[dict[str, Any]]:
    """Milliseconds per :meth:`Session.append` in each store (one process, one disk)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "_support"))
    import numpy as np
    from session_support import checked_record

    from safenet_core.annotation.sessions import Session
    from safenet_core.tasks import get_task
    from safenet_core.tasks.entries import entry_from_env

    task = get_task("pathplanning")
    rng = np.random.default_rng(0)
    entries = [entry_from_env(task.generate(rng, task.levels[0])) for _ in range(50)]
    stores = ["jsonl", "sqlite"] + ([pg_url] if pg_url else [])
    out = []
    with tempfile.TemporaryDirectory(dir=Path(__file__).resolve().parent) as tmp:  # this disk, not /tmp
        for store in stores:
            s = Session(Path(tmp) / store.split(":")[0], "s", check=False, store=store)
            records = [checked_record(entries[i % len(entries)], annotator=f"a{i}") for i in range(saves)]
            times = []
            for r in records:
                t = time.perf_counter()
                s.append(r)
                times.append((time.perf_counter() - t) * 1000)
            s.close()
            times.sort()
            out.append(
                {
                    "store": s.store,
                    "saves": saves,
                    "p50_ms": round(times[len(times) // 2], 3),
                    "p95_ms": round(times[int(0.95 * len(times))], 3),
                    "max_ms": round(times[-1], 3),
                }
            )
    return out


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
        help="also time `safenet session export` of each log, in one process and one per core (≤ 20 s)",
    )
    ap.add_argument(
        "--store",
        choices=("jsonl", "sqlite"),
        default="jsonl",
        help="the store of the opened logs (default jsonl)",
    )
    ap.add_argument("--saves", type=int, default=0, help="also time this many saves per store (default 0)")
    ap.add_argument("--pg-url", help="--saves on this PostgreSQL server (default: a throwaway one, as root)")
    args = ap.parse_args(argv)
    if args.opens < 2:
        ap.error("--opens must be at least 2 (the first fills the verdict cache, the next read it)")
    sizes = [int(n) for n in args.sizes.split(",") if int(n) > 0]
    rows = [open_times(n, args.opens, args.export, args.store) for n in sizes]
    report: dict[str, Any] | list[dict[str, Any]] = rows
    if args.saves > 0:
        saves = _saves(args.saves, args.pg_url)
        report = {"opens": rows, "saves": saves}
    if rows:
        print(f"store: {args.store}")
        head = "| records | environments | log | open, re-checking all | cached opens | re-checked "
        head += "| from the snapshot | without it | peak RSS |"
        print(head + "\n" + "|---:" * 9 + "|")
    for r in rows:
        first, *rest = r["opens"]
        cached = " / ".join(f"{o['seconds']:.2f} s" for o in rest)
        rss = max(o["rss_mb"] for o in r["opens"])
        without = r["without_snapshot"]
        print(
            f"| {r['records']:,} | {r['environments']:,} | {r['log_mb']:.1f} MB | {first['seconds']:.1f} s | "
            f"{cached} | {first['rechecked']:,} then {rest[-1]['rechecked'] if rest else '-'} "
            f"| {rest[-1].get('from_snapshot', 0) if rest else 0:,} lines | {without['seconds']:.2f} s "
            f"| {rss:.0f} MB |"
        )
        if r["records"] == 50_000 and rest:
            median = sorted(o["seconds"] for o in rest)[len(rest) // 2]
            ok = median <= 3 and rss <= 400
            verdict = "PASS" if ok else "FAIL"
            print(f"50,000 records, cached open (median {median:.2f} s) ≤ 3 s and ≤ 400 MB: {verdict}")
        if "export_s" in r:
            best = min(r["export_s"], r["export_parallel_s"])
            ok = r["records"] != 50_000 or best <= 20
            print(
                f"{r['records']:,} records: session export {r['export_s']:.1f} s in one process, "
                f"{r['export_parallel_s']:.1f} s over {r['export_workers']} "
                f"({r['export_s'] / r['export_parallel_s']:.2f}×; files identical: {r['export_identical']})"
                + ("" if ok else " (FAIL: > 20 s)")
            )
            if "export_parallel_parent_cpu_s" in r:
                parent, workers = r["export_parallel_parent_cpu_s"], r["export_parallel_workers_cpu_s"]
                print(
                    f"  over {r['export_workers']}: CPU {parent:.1f} s in the parent (which writes the "
                    f"files), {workers:.1f} s in the workers"
                )
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


def _saves(n: int, pg_url: str | None) -> list[dict[str, Any]]:
    """:func:`save_times` with a PostgreSQL server where one can be had; prints the table."""
    import contextlib

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "_support"))
    import pg_support

    with contextlib.ExitStack() as stack:
        if pg_url is None:
            why = pg_support.why_not()
            if why is None:
                pg_url = stack.enter_context(pg_support.cluster()).url
            else:
                print(f"PostgreSQL: not timed ({why})")
        rows = save_times(n, pg_url)
    targets = {"sqlite": 20.0, "postgresql": 30.0}
    base = rows[0]["p95_ms"]
    print("| store | saves | p50 | p95 | max | p95 vs JSON Lines | target |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for r in rows:
        target = targets.get(r["store"])
        verdict = (
            "" if target is None else f"p95 ≤ {target:g} ms {'PASS' if r['p95_ms'] <= target else 'FAIL'}"
        )
        print(
            f"| {r['store']} | {r['saves']} | {r['p50_ms']:.2f} ms | {r['p95_ms']:.2f} ms "
            f"| {r['max_ms']:.2f} ms | {r['p95_ms'] / base:.2f}x | {verdict} |"
        )
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
