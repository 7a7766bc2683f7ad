"""Benchmark: reading answers out of model text — the answer-tag finder and full classification.

What it measures, for answers of 16 KiB, 128 KiB and 1 MiB in several shapes (the issue's
``"<"`` + spaces, text dense with ``<`` and ``/``, many complete tags, prose before a real
answer, a long path):

1. **Tag finding** (:func:`safenet_core.prompts.tags.find_answer`): milliseconds, best of 3.
2. **Classification** (parser + reward machine, what ``safenet plans score`` does per answer):
   milliseconds and MB/s.
3. **Growth**: time at the largest length over time at the smallest, divided by the length
   ratio. 1.0 is linear; a quadratic parser would grow with the length ratio (64 here).
4. **Peer**: the regex the finder used before (``<\\s*(/?)\\s*name\\s*>``, quadratic on
   ``"<"`` + spaces), timed in the same run on short inputs only, for the ratio.

The issue's targets (a 1 MiB answer parses in ≤ 50 ms; throughput does not fall with length
beyond linear, here: growth ≤ 2) are printed as PASS/FAIL lines; they never change the exit status.

Run::

    .venv/bin/python bench/bench_parsing.py            # full run, a few seconds
    .venv/bin/python bench/bench_parsing.py --quick    # smoke run (lengths up to 128 KiB)
    .venv/bin/python bench/bench_parsing.py --json results.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import time
from collections.abc import Callable
from typing import Any

from safenet_core.domains.blockworld import BlockConstraint, BlockWorldEnv
from safenet_core.domains.pathplanning import PathEnv
from safenet_core.prompts import blockworld as bw_prompts
from safenet_core.prompts import pathplanning as pp_prompts
from safenet_core.prompts.tags import find_answer

TAG_TARGET_MS = 50.0
GROWTH_TARGET = 2.0
KIB = 1024

BW_ENV = BlockWorldEnv(
    blocks=("A", "B", "C"), constraints=(BlockConstraint(kind="equal", block="A", position=1),)
)
PP_ENV = PathEnv(width=64, height=64, start=(0, 0), goal=(63, 63), t_min=126, t_g=4000, lo=0, hi=4000)


def _fill(unit: str, length: int, tail: str = "") -> str:
    body = unit * max(1, (length - len(tail)) // len(unit))
    return body + tail


def _long_path(length: int) -> str:
    # A legal walk that snakes over the 64×64 map and back, as long as the length asks.
    snake: list[tuple[int, int]] = []
    for y in range(64):
        xs = range(64) if y % 2 == 0 else range(63, -1, -1)
        snake.extend((x, y) for x in xs)
    cells: list[tuple[int, int]] = []
    while len(cells) < max(1, length // 8):
        cells.extend(snake if len(cells) // len(snake) % 2 == 0 else snake[::-1])
    return pp_prompts.render_answer(cells[: max(1, length // 8)], pp_prompts.PathPromptVariant())


# name -> (text of about `length` characters, which task classifies it)
SHAPES: dict[str, tuple[Callable[[int], str], str]] = {
    "'<' + spaces": (lambda n: "<" + " " * (n - 1), "blockworld"),
    "'< / ' repeated": (lambda n: _fill("< / ", n), "blockworld"),
    "'<' repeated": (lambda n: _fill("<", n), "blockworld"),
    "'>' repeated": (lambda n: _fill(">", n), "blockworld"),
    "unpaired closes": (lambda n: _fill("</sequence>", n), "blockworld"),
    "complete tags": (lambda n: _fill("<sequence>[A]</sequence> ", n), "blockworld"),
    "prose + answer": (
        lambda n: _fill("Let me reason about it. ", n, "<sequence>[A, B, C]</sequence>"),
        "blockworld",
    ),
    "long path": (_long_path, "pathplanning"),
}

_OLD = re.compile(r"<\s*(/?)\s*(sequence|answer)\s*>", re.IGNORECASE)


def _best_ms(fn: Callable[[], object], repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return 1e3 * best


def bench_shapes(lengths: list[int]) -> list[dict[str, Any]]:
    """Tag-finding and classification time for every shape and length."""
    rows: list[dict[str, Any]] = []
    for name, (make, task) in SHAPES.items():
        for length in lengths:
            text = make(length)
            if task == "blockworld":
                names: tuple[str, ...] = bw_prompts.ANSWER_TAGS
                classify: Callable[[], object] = lambda t=text: bw_prompts.classify(BW_ENV, t)  # noqa: E731
            else:
                names = ("path", "trajectory", "answer", "sequence", "output")
                classify = lambda t=text: pp_prompts.classify(PP_ENV, t)  # noqa: E731
            tag_ms = _best_ms(lambda t=text, n=names: find_answer(t, n))
            cls_ms = _best_ms(classify)
            rows.append(
                {
                    "shape": name,
                    "chars": len(text),
                    "tag_ms": tag_ms,
                    "classify_ms": cls_ms,
                    "classify_mb_per_s": len(text) / 1e6 / max(cls_ms / 1e3, 1e-9),
                }
            )
    return rows


def growth(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per shape: (time at the longest / time at the shortest) / (length ratio); 1.0 is linear."""
    out = []
    for name in SHAPES:
        mine = [r for r in rows if r["shape"] == name]
        lo, hi = mine[0], mine[-1]
        ratio = hi["chars"] / lo["chars"]
        # Sub-millisecond times are mostly fixed cost: floor them so the ratio is not noise.
        out.append(
            {
                "shape": name,
                "length_ratio": ratio,
                "tag_growth": max(hi["tag_ms"], 0.05) / max(lo["tag_ms"], 0.05) / ratio,
                "classify_growth": max(hi["classify_ms"], 0.05) / max(lo["classify_ms"], 0.05) / ratio,
            }
        )
    return out


def bench_peer(lengths: list[int]) -> list[dict[str, Any]]:
    """The old regex against the new finder on the issue's input, short lengths only."""
    rows = []
    for n in lengths:
        text = "<" + " " * n
        old = _best_ms(lambda t=text: list(_OLD.finditer(t)), repeat=1)
        new = _best_ms(lambda t=text: find_answer(t, bw_prompts.ANSWER_TAGS))
        rows.append({"spaces": n, "old_ms": old, "new_ms": new, "speedup": old / max(new, 1e-6)})
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="lengths up to 128 KiB: a smoke run")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    print(f"python {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}")
    lengths = [16 * KIB, 128 * KIB] if args.quick else [16 * KIB, 128 * KIB, 1024 * KIB]
    rows = bench_shapes(lengths)
    grow = growth(rows)
    peer = bench_peer([1000, 2000, 4000] if args.quick else [2000, 4000, 8000])

    print("\nanswer shape          chars     find tag   classify    MB/s")
    for r in rows:
        print(
            f"  {r['shape']:<18} {r['chars']:>9,} {r['tag_ms']:9.2f} ms {r['classify_ms']:8.2f} ms "
            f"{r['classify_mb_per_s']:7.1f}"
        )
    print(
        f"\ngrowth from {lengths[0] // KIB} KiB to {lengths[-1] // KIB} KiB "
        "(time ratio / length ratio; 1 = linear)"
    )
    for g in grow:
        print(f"  {g['shape']:<18} find tag {g['tag_growth']:5.2f}   classify {g['classify_growth']:5.2f}")
    print("\nthe issue's input, '<' + n spaces: old regex vs now (same run)")
    for p in peer:
        print(
            f"  n={p['spaces']:>6,}  old {p['old_ms']:9.1f} ms   now {p['new_ms']:6.3f} ms   "
            f"{p['speedup']:,.0f}x"
        )
    old_growth = peer[-1]["old_ms"] / max(peer[0]["old_ms"], 1e-6) / (peer[-1]["spaces"] / peer[0]["spaces"])
    print(
        f"  old regex growth over that range: {old_growth:.1f} (1 = linear; quadratic doubles per doubling)"
    )

    print("\ntargets")
    scope = " (quick: 128 KiB, not the target's 1 MiB)" if args.quick else ""
    for r in (r for r in rows if r["chars"] >= lengths[-1] * 0.9):
        ok = r["tag_ms"] <= TAG_TARGET_MS
        print(
            f"  {'PASS' if ok else 'FAIL'} {r['shape']}: {r['chars'] // KIB} KiB answer's tag found in "
            f"≤ {TAG_TARGET_MS:.0f} ms ({r['tag_ms']:.1f} ms){scope}"
        )
    worst_g = max(grow, key=lambda g: max(g["tag_growth"], g["classify_growth"]))
    g = max(worst_g["tag_growth"], worst_g["classify_growth"])
    print(
        f"  {'PASS' if g <= GROWTH_TARGET else 'FAIL'} throughput does not fall with length beyond linear "
        f"(worst growth {g:.2f} ≤ {GROWTH_TARGET:.0f}, {worst_g['shape']})"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"quick": args.quick, "rows": rows, "growth": grow, "peer": peer}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
