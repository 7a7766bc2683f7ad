"""Live checking: the state of every sub-constraint of a reward machine on a plan in progress.

A plan that is not finished is a *prefix* of a trace. Each sub-constraint is ``satisfied`` or
``violated`` when every way of finishing the plan agrees, else ``open``
(:mod:`safenet_core.stl.online` gives these answers; they are sound, and exact on a finished plan).

What "every way of finishing" means is the domain's: each domain turns its partial plan into a
:class:`LivePrefix`, the known samples plus the bounds of the unknown ones and of the trace
length. Those functions live beside each domain's trace (this module knows no domain: the reward
machine is below the domains):

- :func:`safenet_core.domains.blockworld.blockworld_prefix`: the placed blocks keep their
  positions; each other block is 0 until it is placed at one of the free positions.
  :func:`~safenet_core.domains.blockworld.blockworld_states` also decides exactly what the
  interval monitor leaves open, when few blocks remain (it loses the links between blocks, e.g.
  that two blocks cannot share a position; on the typed rules of generated environments the
  interval monitor is exact already, a test checks it).
- :func:`safenet_core.domains.pathplanning.path_prefix`: the robot moves at most one cell a step
  from where it is, and the plan may stop at any step up to ``max_len``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

from safenet_core.reward.machine import RewardMachine
from safenet_core.stl.online import Domain, PrefixMonitor, Status3

__all__ = ["LivePrefix", "live_states"]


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
        prefix: The partial plan, from a domain's ``*_prefix`` function (e.g.
            :func:`safenet_core.domains.pathplanning.path_prefix`).
    """
    return _monitor(machine).statuses(prefix.known, length=prefix.length, bounds=prefix.bounds)
