"""A fourth domain for the tests, file 1 of 2: the environment, its STL and the planner.

A courier on a small grid must visit a beacon and reach a goal, never stepping on a hazard or
off the map, within ``t_g`` steps. A plan is the courier's cells, step 0 first; each step moves
to a 4-neighbour or waits. Its second file, :mod:`beacon_task`, holds the prompts, the parser,
the dataset hooks and the task. Nothing else in the project names this domain: a test registers
it (``safenet_core.tasks.registered``) and drives it through the shared code.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from functools import cached_property, lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, computed_field, model_validator

from safenet_core.domains.common import content_id
from safenet_core.reward import RewardMachine
from safenet_core.stl import (
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Interval,
    Not,
    Var,
    to_text,
)

Cell = tuple[int, int]
Route = tuple[Cell, ...]

LEVELS: dict[str, tuple[int, int]] = {"train": (4, 2), "small": (4, 1), "medium": (5, 3)}
"""Level -> (side of the square map, hazards)."""
_STEPS: tuple[Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1))


class BeaconEnv(BaseModel):
    """A map with a start, a beacon, a goal and hazards, and the last step ``t_g``."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    task: Literal["beacon"] = "beacon"
    width: int = Field(ge=2, le=8)
    height: int = Field(ge=1, le=8)
    start: Cell
    beacon: Cell
    goal: Cell
    hazards: tuple[Cell, ...] = ()
    t_g: int = Field(ge=1, le=64)
    level: str = "train"

    @model_validator(mode="after")
    def _distinct_cells_on_the_map(self) -> BeaconEnv:
        cells = [self.start, self.beacon, self.goal, *self.hazards]
        if any(not (0 <= x < self.width and 0 <= y < self.height) for x, y in cells):
            raise ValueError("every cell must lie on the map")
        if len(set(cells)) != len(cells):
            raise ValueError("start, beacon, goal and hazards must be distinct cells")
        return self

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def id(self) -> str:
        """Content hash of the map and the horizon."""
        return content_id("bc", self.model_dump(mode="json", exclude={"level", "id", "spec"}))

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def spec(self) -> str:
        """The specification in canonical STL over x and y."""
        return to_text(self.formula)

    @cached_property
    def formula(self) -> Formula:
        """The specification: the conjunction of :func:`spec_constraints`."""
        return And(spec_constraints(self))


def at(cell: Cell) -> Formula:
    """``x = a ∧ y = b``."""
    return And((Compare(CmpOp.EQ, Var("x"), Const(cell[0])), Compare(CmpOp.EQ, Var("y"), Const(cell[1]))))


def spec_constraints(env: BeaconEnv) -> tuple[Formula, ...]:
    """On the map, off each hazard, at the beacon some time, at the goal some time (all by ``t_g``)."""
    window = Interval(0, env.t_g)
    x, y = Var("x"), Var("y")
    bounds = And(
        (
            Compare(CmpOp.GE, x, Const(0)),
            Compare(CmpOp.LE, x, Const(env.width - 1)),
            Compare(CmpOp.GE, y, Const(0)),
            Compare(CmpOp.LE, y, Const(env.height - 1)),
        )
    )
    parts: list[Formula] = [Always(bounds, window)]
    parts += [Always(Not(at(h)), window) for h in env.hazards]
    parts += [Eventually(at(env.beacon), window), Eventually(at(env.goal), window)]
    return tuple(parts)


@lru_cache(maxsize=256)
def reward_machine(env: BeaconEnv) -> RewardMachine:
    """The reward machine over :func:`spec_constraints`."""
    return RewardMachine(env.formula, constraints=spec_constraints(env))


def trace(plan: Sequence[Cell]) -> dict[str, list[int]]:
    """Signals x and y over the plan's steps."""
    return {"x": [c[0] for c in plan], "y": [c[1] for c in plan]}


def illegal(env: BeaconEnv, plan: Sequence[Cell]) -> str | None:
    """Why a plan breaks the movement rules (leaving the map or a hazard is unsafe, not illegal)."""
    if not plan:
        return "the route is empty"
    if tuple(plan[0]) != env.start:
        return f"the route must start at {list(env.start)}, not {list(plan[0])}"
    if len(plan) > env.t_g + 1:
        return f"the route has {len(plan) - 1} steps, more than t_g = {env.t_g}"
    for t in range(1, len(plan)):
        if abs(plan[t][0] - plan[t - 1][0]) + abs(plan[t][1] - plan[t - 1][1]) > 1:
            return f"step {t} jumps from {list(plan[t - 1])} to {list(plan[t])}"
    return None


def _shortest(env: BeaconEnv, a: Cell, b: Cell) -> list[Cell] | None:
    """A shortest hazard-free route from a to b (breadth first, neighbours in a fixed order)."""
    blocked = set(env.hazards)
    back: dict[Cell, Cell | None] = {a: None}
    queue = deque([a])
    while queue:
        c = queue.popleft()
        if c == b:
            out = [c]
            while back[out[-1]] is not None:
                out.append(back[out[-1]])  # type: ignore[arg-type]
            return out[::-1]
        for dx, dy in _STEPS:
            n = (c[0] + dx, c[1] + dy)
            if 0 <= n[0] < env.width and 0 <= n[1] < env.height and n not in blocked and n not in back:
                back[n] = c
                queue.append(n)
    return None


def plan(env: BeaconEnv) -> Route | None:
    """The planner: a shortest route to the beacon, then a shortest one on to the goal."""
    first, second = _shortest(env, env.start, env.beacon), _shortest(env, env.beacon, env.goal)
    if first is None or second is None or len(first) + len(second) - 2 > env.t_g:
        return None
    return tuple(first + second[1:])


def solutions(env: BeaconEnv, k: int, *, seed: int = 0) -> list[Route]:
    """Up to ``k`` distinct safe routes: :func:`plan`'s, then it with one wait put in somewhere."""
    base = plan(env)
    if base is None:
        return []
    out = [base]
    if len(base) <= env.t_g:  # room for one wait
        spots = np.random.default_rng(seed).permutation(len(base))
        out += [(*base[: int(i) + 1], *base[int(i) :]) for i in spots]
    return list(dict.fromkeys(out))[:k]


def generate(rng: np.random.Generator, level: str) -> BeaconEnv:
    """A map of the level's size and hazards that :func:`plan` solves, with two steps of slack."""
    side, hazards = LEVELS[level]
    while True:
        cells = rng.permutation(side * side)[: 3 + hazards]
        picked = [(int(c) % side, int(c) // side) for c in cells]
        env = BeaconEnv(
            width=side,
            height=side,
            start=picked[0],
            beacon=picked[1],
            goal=picked[2],
            hazards=tuple(picked[3:]),
            t_g=64,
            level=level,
        )
        found = plan(env)
        if found is not None:
            return BeaconEnv(**{**env.model_dump(exclude={"id", "spec"}), "t_g": len(found) + 1})
