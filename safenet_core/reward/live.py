"""Live checking: the state of every sub-constraint of a reward machine on a plan in progress.

A plan that is not finished is a *prefix* of a trace. Each sub-constraint is ``satisfied`` or
``violated`` when every way of finishing the plan agrees, else ``open``
(:mod:`safenet_core.stl.online` gives these answers; they are sound, and exact on a finished plan).

What "every way of finishing" means is the domain's: each domain turns its partial plan into a
:class:`LivePrefix`, the known samples plus the bounds of the unknown ones and of the trace
length. The two domain functions here are small and separate so that they can move behind the
task protocol:

- :func:`blockworld_prefix`: the placed blocks keep their positions; each other block is 0 until
  it is placed at one of the free positions.
- :func:`path_prefix`: the robot moves at most one cell a step from where it is, and the plan
  may stop at any step up to ``max_len``.

Block world can also be decided exactly: :func:`blockworld_states` scores every order of the
remaining blocks, when few remain, for the sub-constraints the interval monitor leaves open (it
loses the links between blocks, e.g. that two blocks cannot share a position). On the typed
rules of generated environments the interval monitor is exact already (a test checks it).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from math import factorial

import numpy as np

from safenet_core.domains.blockworld import traces
from safenet_core.errors import ConfigError
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl.online import Domain, PrefixMonitor, Status3, ValueRange, ValueSet

__all__ = [
    "LivePrefix",
    "blockworld_prefix",
    "blockworld_states",
    "live_states",
    "path_prefix",
    "path_states",
]


@dataclass(frozen=True)
class LivePrefix:
    """A partial plan as the prefix monitor reads it.

    Attributes:
        known: Signal name to its known samples from step 0.
        bounds: Signal name to the domain of each unknown sample (one per step, the last repeating).
        length: The finished trace's number of steps, or ``(lo, hi)`` (``hi=None``: no limit).
    """

    known: Mapping[str, Sequence[float]]
    bounds: Mapping[str, Domain | Sequence[Domain]] = field(default_factory=dict)
    length: int | tuple[int, int | None] | None = None


@lru_cache(maxsize=64)
def _monitor(machine: RewardMachine) -> PrefixMonitor:
    return PrefixMonitor(machine.constraints)


def live_states(machine: RewardMachine, prefix: LivePrefix) -> tuple[Status3, ...]:
    """Every sub-constraint's state on a partial plan, in the machine's order.

    Args:
        machine: The reward machine (its sub-constraints are checked).
        prefix: The partial plan, from a domain's ``*_prefix`` function.
    """
    return _monitor(machine).statuses(prefix.known, length=prefix.length, bounds=prefix.bounds)


# --------------------------------------------------------------------------- block world


def blockworld_prefix(blocks: Sequence[str], order: Sequence[str]) -> LivePrefix:
    """The block-world trace of a partial placing order (see
    :func:`safenet_core.domains.blockworld.trace`).

    The trace has ``n + 1`` steps. A placed block is known at every step; another block is 0 up
    to the current step and then either still 0 or at a free position it has reached by then
    (at the last step every block is placed).

    Args:
        blocks: The bag.
        order: The blocks placed so far, bottom first (distinct, from the bag).

    Raises:
        ConfigError: The order repeats a block or names one not in the bag.
    """
    n, k = len(blocks), len(order)
    if len(set(order)) != k or not set(order) <= set(blocks):
        raise ConfigError(f"`order` {list(order)} is not a partial permutation of the bag {list(blocks)}")
    known: dict[str, list[float]] = {}
    bounds: dict[str, list[Domain]] = {}
    placed = {b: i + 1 for i, b in enumerate(order)}
    # At step t > k an unplaced block is 0 or at a free position k+1..t; at step n it is placed.
    unplaced: list[Domain] = [
        ValueSet(tuple(range(k + 1, t + 1)) if t == n else (0, *range(k + 1, t + 1)))
        for t in range(k + 1, n + 1)
    ]
    for b in blocks:
        if b in placed:
            p = placed[b]
            known[b] = [float(p if t >= p else 0) for t in range(n + 1)]
        else:
            known[b] = [0.0] * (k + 1)
            if unplaced:
                bounds[b] = unplaced
    return LivePrefix(known, bounds, n + 1)


def blockworld_states(
    machine: RewardMachine, blocks: Sequence[str], order: Sequence[str], *, exact_budget: int = 4000
) -> tuple[Status3, ...]:
    """Every sub-constraint's state on a partial stack.

    Args:
        machine: The environment's reward machine.
        blocks: The bag.
        order: The blocks placed so far, bottom first.
        exact_budget: Decide what the interval monitor leaves open by scoring every order of the
            remaining blocks, when (orders × sub-constraints) is at most this: for a few rules
            up to 6 remaining blocks (720 orders), for a few hundred rules 3 (6 orders).
    """
    states = list(live_states(machine, blockworld_prefix(blocks, order)))
    rest = [b for b in blocks if b not in order]
    open_ = [i for i, s in enumerate(states) if s == "open"]
    n_orders = factorial(len(rest))
    if not open_ or n_orders < 2 or n_orders * len(machine.constraints) > exact_budget:
        return tuple(states)
    index = {b: i for i, b in enumerate(blocks)}
    head = [index[b] for b in order]
    orders = np.array([head + [index[b] for b in p] for p in itertools.permutations(rest)], dtype=np.int64)
    batch = traces(blocks, orders)
    slots = [machine.monitor.slot(machine.constraints[i]) for i in open_]
    ok = machine.monitor.values_at(batch, slots, boolean=True)
    for i, row in zip(open_, ok, strict=True):
        states[i] = "satisfied" if row.all() else "violated" if not row.any() else "open"
    return tuple(states)


# --------------------------------------------------------------------------- path planning

# With no length limit, the robot's reach is tracked this many steps past the plan (then anything).
_REACH_STEPS = 64


def path_prefix(
    plan: Sequence[tuple[int, int]], *, final: bool = False, max_len: int | None = None
) -> LivePrefix:
    """The path-planning trace of a partial plan (see :func:`safenet_core.domains.pathplanning.trace`).

    ``x`` and ``y`` are known for the plan's steps. After them the robot moves at most one cell a
    step (it may leave the map: that is legal, only unsafe), so at the ``j``-th step after the
    plan each coordinate is within ``j`` of its last value.

    Args:
        plan: Cells ``s_0..s_t`` so far (at least one: every plan starts at the start cell).
        final: The plan is finished: the trace is exactly these steps.
        max_len: Longest trace the plan can grow to (``None``: no limit).

    Raises:
        ConfigError: An empty plan, or ``max_len`` shorter than the plan.
    """
    k = len(plan)
    if k == 0:
        raise ConfigError("`plan` is empty: a partial plan has at least its start cell")
    if max_len is not None and max_len < k:
        raise ConfigError(f"`max_len`={max_len} is shorter than the plan ({k} steps)")
    known = {"x": [float(c[0]) for c in plan], "y": [float(c[1]) for c in plan]}
    if final:
        return LivePrefix(known, {}, k)
    ahead = _REACH_STEPS if max_len is None else max(max_len - k, 1)
    x, y = plan[-1]
    bounds = {"x": _reach(x, ahead, max_len is None), "y": _reach(y, ahead, max_len is None)}
    return LivePrefix(known, bounds, (k, max_len))


@lru_cache(maxsize=4096)
def _reach(last: int, ahead: int, then_anything: bool) -> tuple[Domain, ...]:
    """Within j of ``last`` at the j-th step ahead, for ``ahead`` steps (then any value)."""
    reach: list[Domain] = [ValueRange(last - j, last + j) for j in range(1, ahead + 1)]
    return (*reach, ValueRange()) if then_anything else tuple(reach)


def path_states(
    machine: RewardMachine,
    plan: Sequence[tuple[int, int]],
    *,
    final: bool = False,
    max_len: int | None = None,
) -> tuple[Status3, ...]:
    """Every sub-constraint's state on a partial path; see :func:`path_prefix`.

    Args:
        machine: The environment's reward machine.
        plan: Cells ``s_0..s_t`` so far.
        final: The plan is finished.
        max_len: Longest trace the plan can grow to (``None``: no limit).
    """
    return live_states(machine, path_prefix(plan, final=final, max_len=max_len))
