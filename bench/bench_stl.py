"""Benchmark: our batched STL robustness evaluator against RTAMT, Argus and banquo.

What it measures, in one process on the same traces for every tool:

1. **Path planning** — the SafeNet paper's specification on a 15×15 map (stay on the map, avoid
   five obstacle cells for 40 steps, reach the goal within steps 8..30 but not before step 8) on
   N random grid walks of T=40 steps (4-neighbour moves or stay, half of them towards the goal;
   walks may leave the map).
2. **Block world** — an 8-block ordering specification with until/F/G/⇒ constraints; a trace is
   a random permutation, ``X(t)`` = position of block X (1-based) once placed by step t, else 0,
   for t = 0..8.
3. **Two robots** — arithmetic terms: two of those walks must stay apart in Manhattan distance
   (``G[0,39](abs(x1 - x2) + abs(y1 - y2) ≥ 1)``), both on the map, and robot 1 reaches the goal
   within steps 8..30. banquo is skipped here (its atoms are ``var op const`` in this translation).
4. **T growth** — ours only, the path specification with its windows scaled in proportion to T
   (``G[0,T-1]``, ``F[T/5, 3T/4]``, ``G[0,T/5-1]``) at T = 40, 400, 4000 and equal N.

Ours is timed as one batched ``robustness(formula, {signal: (N, T) array})`` call (best of a few
repeats after a warm-up). Each peer is timed one trace per call on the first traces of the same
batch (a subset for the slow ones), with its formula object built once outside the timed loop and
its per-trace trace construction inside it. For every peer the script prints on how many of those
traces its robustness at step 0 equals ours; RTAMT is the reference and should agree on all of
them, Argus is a speed peer only (it differs at window ends), banquo runs on exact rewrites (see
``bench/peers_stl.py``). The issue's targets are printed as PASS/FAIL lines; they never change the
exit status. A Markdown table for the README comes last.

Run::

    .venv/bin/python bench/bench_stl.py            # full run, about a minute on 2 cores
    .venv/bin/python bench/bench_stl.py --quick    # smoke run, a few seconds
    .venv/bin/python bench/bench_stl.py --json results.json
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.stl import (
    Always,
    And,
    Compare,
    Eventually,
    Formula,
    Implies,
    Interval,
    Not,
    Until,
    Var,
    robustness,
    satisfied,
    to_text,
)

try:
    import peers_stl
except ModuleNotFoundError:  # imported from elsewhere (tests): the module sits beside this file
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import peers_stl

Array = np.ndarray[Any, Any]
Traces = dict[str, Array]

# --------------------------------------------------------------------------- workloads

MAP_SIZE = 15
OBSTACLES: tuple[tuple[int, int], ...] = ((3, 4), (7, 7), (10, 2), (5, 11), (12, 9))
GOAL = (11, 12)
# RTAMT reserves F G H O S U W X Y as operators (to_rtamt does not rename signals), so skip those.
BLOCKS = ("A", "B", "C", "D", "E", "J", "K", "L")


def _eq(name: str, value: float) -> Compare:
    return Compare.of(name, "==", value)


def _ne(name: str, value: float) -> Compare:
    return Compare.of(name, "!=", value)


def _at_cell(cell: tuple[int, int]) -> And:
    return And((_eq("x", cell[0]), _eq("y", cell[1])))


def path_spec(horizon: int = 40) -> Formula:
    """The paper's path-planning specification; windows scale with ``horizon`` (40 in the paper)."""
    k = horizon / 40
    hi = MAP_SIZE - 1
    on_map = And(
        (
            Compare.of("x", ">=", 0),
            Compare.of("x", "<=", hi),
            Compare.of("y", ">=", 0),
            Compare.of("y", "<=", hi),
        )
    )
    safe = And((on_map, *(Not(_at_cell(c)) for c in OBSTACLES)))
    return And(
        (
            Always(safe, Interval(0, horizon - 1)),
            Eventually(_at_cell(GOAL), Interval(round(8 * k), round(30 * k))),
            Always(Not(_at_cell(GOAL)), Interval(0, round(8 * k) - 1)),
        )
    )


def path_traces(rng: np.random.Generator, n: int, length: int) -> Traces:
    """``n`` grid walks of ``length`` steps from random free cells; half the moves head for the goal."""
    blocked = set(OBSTACLES) | {GOAL}
    free = np.array([(i, j) for i in range(MAP_SIZE) for j in range(MAP_SIZE) if (i, j) not in blocked])
    start = free[rng.integers(0, len(free), n)]
    moves = np.array([(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)])
    pos = np.empty((n, length, 2), dtype=np.int64)
    pos[:, 0] = start
    goal = np.array(GOAL)
    for t in range(1, length):
        step = moves[rng.integers(0, len(moves), n)]
        delta = goal - pos[:, t - 1]
        # Towards the goal along the axis with the larger remaining distance (stays when there).
        axis = (np.abs(delta[:, 1]) > np.abs(delta[:, 0])).astype(np.int64)
        greedy = np.zeros_like(step)
        greedy[np.arange(n), axis] = np.sign(delta[np.arange(n), axis])
        pos[:, t] = pos[:, t - 1] + np.where(rng.random(n)[:, None] < 0.5, greedy, step)
    return {"x": pos[:, :, 0].astype(np.float64), "y": pos[:, :, 1].astype(np.float64)}


def two_robot_spec(horizon: int = 40) -> Formula:
    """Collision avoidance of two robots, ``abs(x1 - x2) + abs(y1 - y2) >= 1``, plus map and goal."""
    x1, y1, x2, y2 = Var("x1"), Var("y1"), Var("x2"), Var("y2")
    hi = MAP_SIZE - 1
    apart = Compare.of(abs(x1 - x2) + abs(y1 - y2), ">=", 1)
    on_map = [
        Compare.of(v, op, bound) for v in ("x1", "y1", "x2", "y2") for op, bound in ((">=", 0), ("<=", hi))
    ]
    goal = And((_eq("x1", GOAL[0]), _eq("y1", GOAL[1])))
    return And(
        (
            Always(And((apart, *on_map)), Interval(0, horizon - 1)),
            Eventually(goal, Interval(8, 30)),
        )
    )


def two_robot_traces(rng: np.random.Generator, n: int, length: int) -> Traces:
    """Two independent goal-seeking walks (see :func:`path_traces`) as signals x1, y1, x2, y2."""
    first, second = path_traces(rng, n, length), path_traces(rng, n, length)
    return {"x1": first["x"], "y1": first["y"], "x2": second["x"], "y2": second["y"]}


def block_spec() -> Formula:
    """Ordering constraints on 8 blocks (``X = 0``: not placed yet)."""
    a, b, c, d, e, j, k, m = BLOCKS
    return And(
        (
            Until(_eq(a, 0), _ne(c, 0)),  # C before A
            Always(_eq(d, 0), Interval(1, 1)),  # D not first
            Until(_eq(e, 0), _ne(d, 0)),  # D before E
            Always(_eq(e, 0), Interval(1, 2)),  # E not among the first two
            Eventually(_ne(e, 0), Interval(3, 5)),  # E placed by step 5
            Until(_eq(b, 0), _ne(a, 0)),  # A before B
            Always(Implies(_ne(m, 0), _ne(j, 0))),  # J before L
            Until(_eq(k, 0), _ne(j, 0), Interval(0, 6)),  # J within 6 steps and before K
        )
    )


def block_traces(rng: np.random.Generator, n: int) -> Traces:
    """``n`` random placement orders: ``X(t)`` = position of X once placed by step t, else 0."""
    m = len(BLOCKS)
    position = np.argsort(rng.random((n, m)), axis=1) + 1  # (n, m) 1-based position of each block
    steps = np.arange(m + 1)
    placed = position[:, :, None] <= steps[None, None, :]
    values = np.where(placed, position[:, :, None], 0).astype(np.float64)
    return {name: values[:, i, :] for i, name in enumerate(BLOCKS)}


# --------------------------------------------------------------------------- timing


@dataclass
class Row:
    """One tool on one workload."""

    tool: str
    version: str
    traces: int
    seconds: float
    agree: int | None = None  # traces with the same robustness as ours (None for ours)
    note: str = ""

    @property
    def throughput(self) -> float:
        return self.traces / self.seconds if self.seconds > 0 else float("inf")


@dataclass
class Workload:
    """Results of one specification."""

    name: str
    spec: str
    n: int
    length: int
    satisfied_share: float
    rows: list[Row] = field(default_factory=list)


@dataclass
class Growth:
    """Ours at one trace length."""

    length: int
    n: int
    seconds: float

    @property
    def ns_per_step(self) -> float:
        return self.seconds / (self.n * self.length) * 1e9


@dataclass
class Report:
    """Everything the run measured."""

    workloads: list[Workload]
    growth: list[Growth]
    checks: list[tuple[str, bool, str]]
    repeats: int = 1
    machine: str = ""


def best_of(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """Warm up once, then the best wall time of ``repeats`` calls and the last result."""
    out = fn()
    best = float("inf")
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def same(a: Array, b: Array) -> Array:
    """Elementwise equality of robustness values, infinities included."""
    return (a == b) | (np.isclose(a, b, rtol=0.0, atol=1e-9) & np.isfinite(a) & np.isfinite(b))


def machine_line() -> str:
    """CPU, core count and library versions, for the table caption."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def ours_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("safenet")
    except PackageNotFoundError:
        return "dev"


def bench_workload(
    name: str, formula: Formula, traces: Traces, peer_traces: dict[str, int], repeats: int
) -> Workload:
    """Time ours on the whole batch and each peer on its first ``peer_traces[peer]`` traces."""
    n, length = next(iter(traces.values())).shape
    seconds, ours = best_of(lambda: robustness(formula, traces), repeats)
    work = Workload(name, to_text(formula), n, length, float(np.mean(satisfied(formula, traces))))
    work.rows.append(Row("SafeNet (batched numpy)", ours_version(), n, seconds, note="one call for all N"))
    names = peers_stl.needed_signals(formula)
    for peer in peers_stl.PEERS:
        count = min(peer_traces.get(peer.name, 0), n)
        if count == 0:
            continue
        try:
            prepared = peer.prepare(formula, names)
        except peers_stl.Unsupported as exc:
            print(f"  note: {peer.name} skipped for {name}: {exc}")
            continue
        rows = [{s: traces[s][i] for s in names} for i in range(count)]
        for r in rows[:3]:  # warm-up: imports, first-call setup
            peer.evaluate(prepared, r)
        gc.collect()
        t0 = time.perf_counter()
        got = np.array([peer.evaluate(prepared, r) for r in rows])
        elapsed = time.perf_counter() - t0
        agree = int(np.sum(same(got, ours[:count])))
        work.rows.append(Row(peer.name, peer.version, count, elapsed, agree, peer.note))
    return work


def bench_growth(lengths: Sequence[int], n: int, repeats: int, seed: int) -> list[Growth]:
    """Ours on the path spec at each length, windows scaled in proportion."""
    out = []
    for length in lengths:
        rng = np.random.default_rng(seed + length)
        traces = path_traces(rng, n, length)
        formula = path_spec(length)
        seconds, _ = best_of(partial(robustness, formula, traces), repeats)
        out.append(Growth(length, n, seconds))
        del traces
    return out


# --------------------------------------------------------------------------- report


def _fmt_rate(x: float) -> str:
    return f"{x:,.0f}"


def markdown(report: Report) -> str:
    """The README table: throughput per tool and workload, then the T growth."""
    lines = [
        "| workload | tool | traces timed | traces/s | ours / tool | same robustness as ours |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for w in report.workloads:
        ours = w.rows[0].throughput
        for r in w.rows:
            ratio = "1×" if r.agree is None else f"{ours / r.throughput:,.0f}×"
            agree = "—" if r.agree is None else f"{r.agree}/{r.traces}"
            tool = f"{r.tool} {r.version}"
            lines.append(
                f"| {w.name} (T={w.length}) | {tool} | {r.traces:,} | {_fmt_rate(r.throughput)} | {ratio} "
                f"| {agree} |"
            )
    lines += [
        "",
        f"Ours: one batched `robustness()` call for all N (best of {report.repeats}); "
        "peers: one call per trace, trace construction included. "
        f"Same traces for every tool; {report.machine}.",
    ]
    if report.growth:
        base = report.growth[0]
        lines += [
            "",
            "| T (path spec, windows scaled) | N | time | ns per trace-step | time / time(T=40) |",
            "|---:|---:|---:|---:|---:|",
        ]
        for g in report.growth:
            lines.append(
                f"| {g.length:,} | {g.n:,} | {g.seconds * 1e3:,.1f} ms | {g.ns_per_step:,.1f} "
                f"| {g.seconds / base.seconds:,.1f}× |"
            )
    return "\n".join(lines)


def _print_workload(w: Workload) -> None:
    print(f"\n## {w.name}: N={w.n:,}, T={w.length}, {w.satisfied_share:.1%} of traces satisfy it")
    print(f"   {w.spec}")
    ours = w.rows[0].throughput
    for r in w.rows:
        ratio = "" if r.agree is None else f"  ours/peer {ours / r.throughput:8,.1f}×"
        agree = "" if r.agree is None else f"  agree {r.agree}/{r.traces}"
        print(
            f"   {r.tool + ' ' + r.version:28} {r.traces:>7,} traces {r.seconds:8.3f} s "
            f"{_fmt_rate(r.throughput):>12} traces/s{ratio}{agree}"
        )


def _checks(report: Report, full: bool) -> list[tuple[str, bool, str]]:
    checks: list[tuple[str, bool, str]] = []
    path = report.workloads[0]
    ours = path.rows[0].throughput
    scale = "" if full else " (quick run: N is small, not the issue's N=10,000)"
    for r in path.rows[1:]:
        target = {"RTAMT": 300.0, "Argus": 20.0}.get(r.tool)
        if target is not None:
            ratio = ours / r.throughput
            checks.append(
                (f"ours ≥ {target:.0f}× {r.tool} on the path spec{scale}", ratio >= target, f"{ratio:,.1f}×")
            )
    if len(report.growth) >= 2:
        first, last = report.growth[0], report.growth[-1]
        ratio = last.seconds / first.seconds
        limit = 1.0 * last.length / first.length  # linear in T: 100× from T=40 to T=4000
        checks.append(
            (
                f"time(T={last.length}) ≤ ~{limit:.0f}× time(T={first.length}) at N={first.n:,}",
                ratio <= limit,
                f"{ratio:,.1f}×",
            )
        )
    for w in report.workloads:
        for r in w.rows:
            if r.tool == "RTAMT" and r.agree is not None:
                checks.append(
                    (f"RTAMT agrees with ours on {w.name}", r.agree == r.traces, f"{r.agree}/{r.traces}")
                )
    return checks


# --------------------------------------------------------------------------- main


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description="Benchmark SafeNet's batched STL robustness against RTAMT, Argus and banquo.",
    )
    p.add_argument("--quick", action="store_true", help="small N and short growth series (smoke run)")
    p.add_argument(
        "-n", "--traces", type=int, default=None, help="traces per workload (default 10000; 200 with --quick)"
    )
    p.add_argument(
        "--rtamt", type=int, default=None, help="traces timed for RTAMT (default 1000; 20 with --quick)"
    )
    p.add_argument(
        "--argus", type=int, default=None, help="traces timed for Argus (default 2000; 50 with --quick)"
    )
    p.add_argument(
        "--banquo", type=int, default=None, help="traces timed for banquo (default 2000; 50 with --quick)"
    )
    p.add_argument(
        "--growth-n", type=int, default=None, help="N for the T-growth series (default 1000; 50 with --quick)"
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timed repeats for ours, best kept (default 5; 2 with --quick)",
    )
    p.add_argument("--seed", type=int, default=20240601, help="numpy default_rng seed (default %(default)s)")
    p.add_argument("--json", type=Path, default=None, help="also write the results to this JSON file")
    return p.parse_args(argv)


def run(args: argparse.Namespace) -> Report:
    """Run every benchmark and print as it goes; returns the measurements."""
    quick = args.quick
    n = args.traces or (200 if quick else 10_000)
    peer_traces = {
        "RTAMT": args.rtamt if args.rtamt is not None else (20 if quick else 1000),
        "Argus": args.argus if args.argus is not None else (50 if quick else 2000),
        "banquo": args.banquo if args.banquo is not None else (50 if quick else 2000),
    }
    repeats = args.repeats or (2 if quick else 5)
    growth_n = args.growth_n or (50 if quick else 1000)
    lengths = (40, 400) if quick else (40, 400, 4000)

    print(f"# STL robustness benchmark — {machine_line()}, seed {args.seed}{' (quick)' if quick else ''}")
    rng = np.random.default_rng(args.seed)
    workloads = [
        bench_workload("path planning", path_spec(), path_traces(rng, n, 40), peer_traces, repeats),
        bench_workload("block world", block_spec(), block_traces(rng, n), peer_traces, repeats),
        bench_workload("two robots", two_robot_spec(), two_robot_traces(rng, n, 40), peer_traces, repeats),
    ]
    for w in workloads:
        _print_workload(w)
    growth = bench_growth(lengths, growth_n, repeats, args.seed)
    print(f"\n## T growth (ours, path spec with windows scaled in proportion to T, N={growth_n:,})")
    for g in growth:
        print(
            f"   T={g.length:>5,}  {g.seconds * 1e3:9.2f} ms  {g.ns_per_step:7.1f} ns/trace-step  "
            f"{g.seconds / growth[0].seconds:7.1f}× T=40"
        )
    report = Report(workloads, growth, [], repeats, machine_line())
    report.checks = _checks(report, full=n >= 10_000)
    print("\n## Targets (informational; the exit status ignores them)")
    for label, ok, value in report.checks:
        print(f"   {'PASS' if ok else 'FAIL'}  {label}: {value}")
    print("\n## Markdown\n")
    print(markdown(report))
    return report


def to_json(report: Report) -> dict[str, Any]:
    """The report as plain data (throughputs included)."""
    return {
        "workloads": [
            {
                **{k: v for k, v in asdict(w).items() if k != "rows"},
                "rows": [{**asdict(r), "traces_per_s": r.throughput} for r in w.rows],
            }
            for w in report.workloads
        ],
        "growth": [{**asdict(g), "ns_per_step": g.ns_per_step} for g in report.growth],
        "checks": [{"label": label, "pass": ok, "value": value} for label, ok, value in report.checks],
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns 0 whatever the targets say (they are printed, not enforced)."""
    args = parse_args(argv)
    report = run(args)
    if args.json is not None:
        args.json.write_text(json.dumps(to_json(report), indent=2, allow_nan=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
