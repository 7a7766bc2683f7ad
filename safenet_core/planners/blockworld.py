"""Safe placing orders for block world, by backtracking with propagation.

The trace of an order depends on each block only through its position, so any sub-constraint
that reads one block is a set of allowed positions, and one that reads two blocks is a relation
between their positions. :func:`solve` builds these from the typed constraints;
:func:`solve_formula` builds them from any STL formula a user typed, by evaluating each
conjunct (batched) on every position (pair) — exact, whatever the formula's shape. Conjuncts that
read three or more blocks are checked on complete orders.

The search fills positions bottom-up; after each placement, every unplaced block's domain is cut
by the relations with the block just placed, and a branch dies as soon as a block has no
position left or a remaining position has no block that may take it.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from safenet_core.domains.blockworld import BlockConstraint, BlockWorldEnv, traces
from safenet_core.errors import ConfigError
from safenet_core.stl import And, Formula, conjuncts, satisfied, signals

__all__ = ["solve", "solve_formula"]

# relation[(i, j)][p] = bitmask of positions j may take when i is at position p (bit q = position q)
_Relations = dict[tuple[int, int], list[int]]


def solve(env: BlockWorldEnv, *, limit: int | None = None) -> list[tuple[str, ...]]:
    """Safe orders of a generated environment, from its typed constraints.

    Args:
        env: The environment.
        limit: Stop after this many orders; ``None`` for all of them.

    Returns:
        Orders (bottom first) in a fixed order; empty when the rules are infeasible.
    """
    n = env.n
    index = {b: i for i, b in enumerate(env.blocks)}
    full = _mask(range(1, n + 1))
    domains = [full] * n
    relations: _Relations = {}
    for c in env.constraints:
        i = index[c.block]
        domains[i] &= _unary_mask(c, n)
        if c.other is not None and c.kind in ("below", "above"):
            j = index[c.other]
            less = c.kind == "below"
            table = [_mask(q for q in range(1, n + 1) if (p < q if less else p > q)) for p in range(n + 1)]
            _add_relation(relations, i, j, table, n)
    return list(itertools.islice(_search(env.blocks, domains, relations), limit))


def solve_formula(
    blocks: Sequence[str], formula: Formula, *, limit: int | None = None
) -> list[tuple[str, ...]]:
    """Safe orders for any STL formula over the block signals (rules a user typed).

    Args:
        blocks: The bag.
        formula: The specification; it may only read signals named like blocks in the bag.
        limit: Stop after this many orders; ``None`` for all of them.

    Returns:
        Orders (bottom first); empty when the formula is infeasible over this bag.

    Raises:
        ConfigError: The formula reads a signal that is not a block in the bag.
    """
    blocks = tuple(blocks)
    n = len(blocks)
    if len(set(blocks)) != n or n == 0:
        raise ConfigError("`blocks` must be a non-empty list of distinct labels")
    unknown = sorted(signals(formula) - set(blocks))
    if unknown:
        raise ConfigError(
            f"the formula reads {', '.join(unknown)}, which are not blocks in the bag {', '.join(blocks)}"
        )
    index = {b: i for i, b in enumerate(blocks)}
    full = _mask(range(1, n + 1))
    domains = [full] * n
    relations: _Relations = {}
    wide: list[Formula] = []
    for part in conjuncts(formula):
        names = sorted(signals(part))
        if len(names) == 0:
            if not bool(satisfied(part, {"_": np.zeros((1, n + 1))})[0]):
                return []
        elif len(names) == 1:
            i = index[names[0]]
            pos = np.arange(1, n + 1)[:, None]
            t = np.arange(n + 1)[None, :]
            ok = satisfied(part, {names[0]: np.where(t >= pos, pos, 0)})
            domains[i] &= _mask(int(p) for p in np.flatnonzero(ok) + 1)
        elif len(names) == 2:
            i, j = index[names[0]], index[names[1]]
            pairs = np.array([(p, q) for p in range(1, n + 1) for q in range(1, n + 1) if p != q])
            t = np.arange(n + 1)[None, :]
            sig = {
                nm: np.where(t >= pairs[:, k : k + 1], pairs[:, k : k + 1], 0) for k, nm in enumerate(names)
            }
            ok = satisfied(part, sig)
            table = [0] * (n + 1)
            for (p, q), good in zip(pairs.tolist(), ok.tolist(), strict=True):
                if good:
                    table[p] |= 1 << q
            _add_relation(relations, i, j, table, n)
        else:
            wide.append(part)
    candidates = _search(blocks, domains, relations)
    if not wide:
        return list(itertools.islice(candidates, limit))
    rest = wide[0] if len(wide) == 1 else And(tuple(wide))
    out: list[tuple[str, ...]] = []
    while limit is None or len(out) < limit:
        chunk = list(itertools.islice(candidates, 4096))
        if not chunk:
            break
        orders = np.array([[index[b] for b in order] for order in chunk])
        ok = satisfied(rest, traces(blocks, orders))
        out.extend(order for order, good in zip(chunk, ok.tolist(), strict=True) if good)
    return out if limit is None else out[:limit]


def _mask(positions: Iterable[int]) -> int:
    """Bitmask with bit p set for every position p."""
    m = 0
    for p in positions:
        m |= 1 << int(p)
    return m


def _unary_mask(c: BlockConstraint, n: int) -> int:
    k = c.position
    if k is None:
        return _mask(range(1, n + 1))
    match c.kind:
        case "equal":
            return 1 << k
        case "unequal":
            return _mask(range(1, n + 1)) & ~(1 << k)
        case "less":
            return _mask(range(1, k))
        case "greater":
            return _mask(range(k + 1, n + 1))
    return _mask(range(1, n + 1))


def _add_relation(relations: _Relations, i: int, j: int, table: list[int], n: int) -> None:
    """Record ``table`` (positions of j allowed per position of i) and its converse, intersecting."""
    full = _mask(range(1, n + 1))
    converse = [0] * (n + 1)
    for p in range(1, n + 1):
        for q in range(1, n + 1):
            if table[p] >> q & 1:
                converse[q] |= 1 << p
    for (a, b), tab in (((i, j), table), ((j, i), converse)):
        old = relations.get((a, b), [full] * (n + 1))
        relations[(a, b)] = [x & y for x, y in zip(old, tab, strict=True)]


def _search(blocks: Sequence[str], domains: list[int], relations: _Relations) -> Iterator[tuple[str, ...]]:
    """Yield every order consistent with the domains and relations, bottom-up, depth first."""
    n = len(blocks)
    if any(d == 0 for d in domains):
        return
    neighbours: list[list[tuple[int, list[int]]]] = [[] for _ in range(n)]
    for (a, b), tab in relations.items():
        neighbours[a].append((b, tab))
    # Depth first with an explicit stack (a recursive generator passed every order up through
    # one frame per block: 3 % of an export). A frame is [position, domains, unplaced, next block].
    needs = [_mask(range(p + 1, n + 1)) for p in range(n + 1)]
    order: list[int] = []
    stack: list[list[Any]] = [[1, list(domains), (1 << n) - 1, 0]]
    while stack:
        frame = stack[-1]
        p, doms, unplaced, start = frame
        if p > n:
            yield tuple(blocks[i] for i in order)
            stack.pop()
            order.pop()
            continue
        later = ~((1 << (p + 1)) - 1)  # positions above p
        need = needs[p]
        for i in range(start, n):
            if not (unplaced >> i & 1) or not (doms[i] >> p & 1):
                continue
            new = doms.copy()
            rest = unplaced & ~(1 << i)
            for j, tab in neighbours[i]:
                if rest >> j & 1:
                    new[j] &= tab[p]
            cover = 0
            dead = False
            for j in range(n):
                if rest >> j & 1:
                    new[j] &= later
                    if new[j] == 0:
                        dead = True
                        break
                    cover |= new[j]
            if dead or cover & need != need:
                continue
            frame[3] = i + 1
            order.append(i)
            stack.append([p + 1, new, rest, 0])
            break
        else:
            stack.pop()
            if order:
                order.pop()
