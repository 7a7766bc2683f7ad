"""``safenet demo``: the paper's worked examples, checked live by the reward machine.

The workbench (a later issue) will replace this as the quick-start "run" command; until then
this shows, from a fresh install and offline, what the core does.
"""

from __future__ import annotations

import argparse

from safenet_core.reward import RewardMachine
from safenet_core.stl import parse, to_text

__all__ = ["register", "run"]

# (title, formula, signals over steps 0..T-1)
_BLOCKS_A_F = "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)"
_PATH = (
    "G((x ≥ 0 ∧ x ≤ 3 ∧ y ≥ 0 ∧ y ≤ 3) ∧ ¬(x = 2 ∧ y = 1)) ∧ F[8,10](x = 0 ∧ y = 1) ∧ G[0,7] ¬(x = 0 ∧ y = 1)"
)


def _stack_trace(order: str, blocks: str) -> dict[str, list[int]]:
    """Block world: X(t) = position of X once placed (1 = bottom), else 0, for t = 0..n."""
    n = len(order)
    return {b: [order.index(b) + 1 if order.index(b) < t else 0 for t in range(n + 1)] for b in blocks}


def _path_trace(cells: list[tuple[int, int]]) -> dict[str, list[int]]:
    return {"x": [c[0] for c in cells], "y": [c[1] for c in cells]}


def run(args: argparse.Namespace) -> int:
    """Print the reward machine's explanation for the paper's examples."""
    examples = [
        ("Block world (Fig. 4): stack C, B, A, D, F, E", _BLOCKS_A_F, _stack_trace("CBADFE", "ABCDEF")),
        (
            "Block world: stack D, C, A, B, E, F (D at the bottom)",
            _BLOCKS_A_F,
            _stack_trace("DCABEF", "ABCDEF"),
        ),
        (
            "Path planning (Fig. 5): wait near the goal, arrive at step 8",
            _PATH,
            _path_trace([(1, 3), (1, 2), (1, 1), (1, 0), (1, 0), (1, 0), (1, 0), (0, 0), (0, 1)]),
        ),
        (
            "Path planning: the shortest path arrives too early, through the obstacle",
            _PATH,
            _path_trace([(3, 1), (2, 1), (1, 1), (0, 1)]),
        ),
    ]
    for title, text, trace in examples:
        machine = RewardMachine(parse(text))
        result = machine.score(trace)
        verdict = "SAFE" if result.satisfied else "UNSAFE"
        print(f"\n{title}\n  spec: {to_text(machine.formula)}")
        print(f"  verdict: {verdict}   reward {result.reward:.3f}")
        for c in result.constraints:
            mark = "ok  " if c.satisfied else "FAIL"
            where = f"  first fails at step {c.first_violation}" if c.first_violation is not None else ""
            print(f"    {mark} {c.formula}{where}")
    print("\nTry it yourself: safenet stl check --help")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` command."""
    p = sub.add_parser(
        "demo",
        help="check the paper's worked examples with the reward machine",
        description=(
            "Check the SafeNet paper's block-world and path-planning examples and explain each verdict."
        ),
    )
    p.set_defaults(func=run)
