"""The multi-robot path-planning domain: 2–4 robots share one grid (issue 12, after paper V-D).

A map is a W×H grid with obstacle cells, as in :mod:`safenet_core.domains.pathplanning`; each
robot has its own start, goal and goal window ``[lo, hi]``, and all share the global window
``G[0,Tg]``. Every start, goal and obstacle is a distinct cell. A plan is one path per robot,
all of the same length T+1 (a robot that has arrived waits); each step of each path moves to a
4-neighbour or waits. A plan with the wrong number of paths, paths of different lengths, a
diagonal move, a jump or a path not starting at its robot's start is invalid (the reason names
the robot). Leaving the map, entering an obstacle, a collision or a swap is legal but unsafe.

**Signals.** Robot i (from 1) has the signals ``xi`` and ``yi``.

**The specification** is the paper's path-planning specification of each robot over its own
signals, then, for every pair ``i < j``, collision avoidance::

    G[0,Tg] ¬(xi = xj ∧ yi = yj)                                         (no shared cell)
    G[0,Tg-1]((yi = yj ∧ xi < xj ⇒ X ¬(yi = yj ∧ xi > xj))              (no swap)
            ∧ (yi = yj ∧ xi > xj ⇒ X ¬(yi = yj ∧ xi < xj))
            ∧ (xi = xj ∧ yi < yj ⇒ X ¬(xi = xj ∧ yi > yj))
            ∧ (xi = xj ∧ yi > yj ⇒ X ¬(xi = xj ∧ yi < yj)))

**Why the swap rule is exact.** A swap at step t is ``p_i(t+1) = p_j(t)`` and
``p_j(t+1) = p_i(t)`` with ``p_i(t) ≠ p_j(t)``. STL compares signals at one step, so the rule
says instead: *two robots in one row (column) never change their order along it in one step*.
For legal plans (every step moves at most one cell) the two agree. A swap moves both robots
between two adjacent cells of one row or column, so their order flips. Conversely, if
``yi = yj`` and ``xi < xj`` at t and ``yi = yj`` and ``xi > xj`` at t+1, then
``xi + 1 ≥ xi' ≥ xj' + 1 ≥ xj ≥ xi + 1``: every inequality is tight, both robots moved one
cell along x (so neither moved in y), ``xj = xi + 1`` and the two exchanged cells. The rule is
written as an implication because ``X`` is vacuously true at a trace's last step: ``A ⇒ X ¬B``
then holds, where ``¬(A ∧ X B)`` would fail on every pair that merely shares a row at the end.
(A test compares the formula with the direct definition on random legal traces.)

**The trace** has the signals over steps 0..T, no padding; as in path planning, the verdict is
the one of all robots waiting at their last cells until ``Tg`` (waiting creates no collision
that step T does not already have, and no swap).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, computed_field, model_validator

from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import JsonInt, Verdict, content_id, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.reward import RewardMachine
from safenet_core.stl import (
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Implies,
    Interval,
    Next,
    Not,
    Var,
    conjuncts,
    to_text,
)

__all__ = [
    "LEVELS",
    "MAX_ROBOTS",
    "Cell",
    "LevelSpec",
    "MultiRobotEnv",
    "Paths",
    "Robot",
    "check_plan",
    "collision_formulas",
    "illegal_plan",
    "map_to_ascii",
    "parse_ascii_map",
    "reward_machine",
    "robot_axes",
    "robot_formulas",
    "spec_constraints",
    "spec_formula",
    "trace",
]

Cell = pp.Cell
Paths = tuple[tuple[Cell, ...], ...]
"""A plan: one path per robot (robot 1 first), each its cells step 0 first."""

MAX_ROBOTS = 8
_FileCell = tuple[JsonInt, JsonInt]


@dataclass(frozen=True)
class LevelSpec:
    """What one level draws, each an inclusive range.

    Attributes:
        robots: Number of robots.
        size: Side length of the square map.
        obstacles: Number of obstacles.
    """

    robots: tuple[int, int]
    size: tuple[int, int]
    obstacles: tuple[int, int]


# Sizes and obstacle counts of path planning's levels (paper V-D1), one robot more per level.
LEVELS: dict[str, LevelSpec] = {
    "train": LevelSpec((2, 4), *pp.LEVELS["train"]),
    "small": LevelSpec((2, 2), *pp.LEVELS["small"]),
    "medium": LevelSpec((3, 3), *pp.LEVELS["medium"]),
    "large": LevelSpec((4, 4), *pp.LEVELS["large"]),
}


class Robot(BaseModel):
    """One robot: its start, its goal and its goal window.

    Attributes:
        start: Its cell at step 0.
        goal: The cell it must reach.
        t_min: Length of its shortest path around the obstacles (ignoring the other robots).
        lo: First step at which it may reach its goal.
        hi: Last step by which it must reach its goal.
    """

    model_config = ConfigDict(frozen=True, extra="ignore")

    start: _FileCell
    goal: _FileCell
    t_min: JsonInt = Field(ge=0, le=pp.MAX_SIDE * pp.MAX_SIDE)
    lo: JsonInt = Field(ge=0, le=pp.MAX_HORIZON)
    hi: JsonInt = Field(ge=0, le=pp.MAX_HORIZON)


class MultiRobotEnv(BaseModel):
    """A multi-robot environment: the map, the robots and the global window.

    Attributes:
        width: Number of columns W (x runs 0..W-1).
        height: Number of rows H (y runs 0..H-1).
        obstacles: Obstacle cells.
        robots: The robots, robot 1 first (2 to :data:`MAX_ROBOTS`).
        t_g: Last step of the global window ``G[0,Tg]`` (bounds, obstacles, collisions).
        level: ``train``, ``small``, ``medium`` or ``large``; not part of the id.
    """

    model_config = ConfigDict(frozen=True, extra="ignore")

    task: Literal["multirobot"] = "multirobot"
    width: JsonInt = Field(ge=1, le=pp.MAX_SIDE)
    height: JsonInt = Field(ge=1, le=pp.MAX_SIDE)
    obstacles: tuple[_FileCell, ...] = Field(default=(), max_length=pp.MAX_SIDE * pp.MAX_SIDE)
    robots: tuple[Robot, ...] = Field(min_length=2, max_length=MAX_ROBOTS)
    t_g: JsonInt = Field(ge=0, le=pp.MAX_HORIZON)
    level: str = Field(default="train", max_length=64)

    @model_validator(mode="after")
    def _check_env(self) -> MultiRobotEnv:
        cells = [*(r.start for r in self.robots), *(r.goal for r in self.robots), *self.obstacles]
        for c in cells:
            if not (0 <= c[0] < self.width and 0 <= c[1] < self.height):
                raise ValueError(f"cell {list(c)} lies outside the {self.width}×{self.height} map")
        if len(set(cells)) != len(cells):
            raise ValueError("the robots' starts and goals and the obstacles must be distinct cells")
        for i, r in enumerate(self.robots, 1):
            if not r.lo <= r.hi <= self.t_g:
                raise ValueError(f"robot {i}: need lo <= hi <= t_g, got lo={r.lo}, hi={r.hi}, t_g={self.t_g}")
        return self

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def id(self) -> str:
        """Content hash of the map, the robots and the timing."""
        return content_id("mr", self.model_dump(mode="json", exclude={"level", "id", "spec"}))

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def spec(self) -> str:
        """The specification in canonical Unicode STL over signals x1, y1, x2, y2, …"""
        return to_text(spec_formula(self))

    @cached_property
    def formula(self) -> Formula:
        """The specification over signals x1, y1, x2, y2, …"""
        return spec_formula(self)

    @cached_property
    def obstacle_set(self) -> frozenset[Cell]:
        """The obstacles as a set."""
        return frozenset(self.obstacles)

    @property
    def n(self) -> int:
        """The number of robots."""
        return len(self.robots)

    @cached_property
    def single(self) -> tuple[pp.PathEnv, ...]:
        """Each robot alone on the map, as a path-planning environment (its own spec and planner)."""
        return tuple(
            pp.PathEnv(
                width=self.width,
                height=self.height,
                start=r.start,
                goal=r.goal,
                obstacles=self.obstacles,
                t_min=r.t_min,
                t_g=self.t_g,
                lo=r.lo,
                hi=r.hi,
                level=self.level,
            )
            for r in self.robots
        )


def robot_axes(i: int, axes: tuple[str, str] = ("x", "y")) -> tuple[str, str]:
    """The signal names of robot ``i`` (from 1): ``("x1", "y1")``.

    Args:
        i: The robot's number, from 1.
        axes: The two coordinate names (prompts may call them a/b, i/j, u/v).
    """
    return (f"{axes[0]}{i}", f"{axes[1]}{i}")


def _eq(a: str, b: str | int) -> Compare:
    return Compare(CmpOp.EQ, Var(a), Var(b) if isinstance(b, str) else Const(b))


def _at(cell: Cell, ax: tuple[str, str]) -> And:
    return And((_eq(ax[0], cell[0]), _eq(ax[1], cell[1])))


def _bounds(env: MultiRobotEnv, ax: tuple[str, str]) -> And:
    x, y = Var(ax[0]), Var(ax[1])
    return And(
        (
            Compare(CmpOp.GE, x, Const(0)),
            Compare(CmpOp.LE, x, Const(env.width - 1)),
            Compare(CmpOp.GE, y, Const(0)),
            Compare(CmpOp.LE, y, Const(env.height - 1)),
        )
    )


def _order_kept(along: int, a: tuple[str, str], b: tuple[str, str]) -> And:
    """Robots a and b on one line across axis ``along`` never flip their order along it in one step."""
    same = _eq(a[1 - along], b[1 - along])
    u, v = Var(a[along]), Var(b[along])

    def line(op: CmpOp) -> And:
        return And((same, Compare(op, u, v)))

    return And(
        (
            Implies(line(CmpOp.LT), Next(Not(line(CmpOp.GT)))),
            Implies(line(CmpOp.GT), Next(Not(line(CmpOp.LT)))),
        )
    )


def collision_formulas(
    env: MultiRobotEnv, i: int, j: int, axes: tuple[str, str] = ("x", "y")
) -> tuple[Formula, ...]:
    """Collision avoidance of robots ``i`` and ``j`` (from 1): no shared cell, then no swap.

    The swap rule is left out when ``Tg = 0`` (no step to swap in).

    Args:
        env: The environment (for ``Tg``).
        i: The first robot's number.
        j: The second robot's number.
        axes: The coordinate names.
    """
    a, b = robot_axes(i, axes), robot_axes(j, axes)
    out: list[Formula] = [Always(Not(And((_eq(a[0], b[0]), _eq(a[1], b[1])))), Interval(0, env.t_g))]
    if env.t_g >= 1:
        x_rule, y_rule = _order_kept(0, a, b), _order_kept(1, a, b)
        out.append(Always(And((*x_rule.args, *y_rule.args)), Interval(0, env.t_g - 1)))
    return tuple(out)


def _pairs(env: MultiRobotEnv) -> list[tuple[int, int]]:
    return [(i, j) for i in range(1, env.n + 1) for j in range(i + 1, env.n + 1)]


def robot_formulas(env: MultiRobotEnv, axes: tuple[str, str] = ("x", "y")) -> tuple[Formula, ...]:
    """Each robot's path-planning specification over its own signals, as one list of conjuncts.

    Args:
        env: The environment.
        axes: Names of the two coordinates; robot i's signals are these with ``i`` appended.
    """
    parts: list[Formula] = []
    for i, single in enumerate(env.single, 1):
        parts += conjuncts(pp.spec_formula(single, robot_axes(i, axes)))
    return tuple(parts)


def spec_formula(env: MultiRobotEnv, axes: tuple[str, str] = ("x", "y")) -> Formula:
    """The specification: each robot's path-planning specification, then every pair's collision rules.

    Args:
        env: The environment.
        axes: Names of the two coordinates; robot i's signals are these with ``i`` appended.
    """
    parts = list(robot_formulas(env, axes))
    for i, j in _pairs(env):
        parts += collision_formulas(env, i, j, axes)
    return And(tuple(parts))


def spec_constraints(env: MultiRobotEnv) -> tuple[Formula, ...]:
    """The sub-constraints the reward machine scores.

    Per robot: bounds, one per obstacle, deadline, not-before (as in path planning); per pair: no
    shared cell, no swap. Their conjunction is equivalent to :func:`spec_formula`.

    Args:
        env: The environment.
    """
    window = Interval(0, env.t_g)
    parts: list[Formula] = []
    for i, r in enumerate(env.robots, 1):
        ax = robot_axes(i)
        parts.append(Always(_bounds(env, ax), window))
        parts += [Always(Not(_at(o, ax)), window) for o in env.obstacles]
        parts.append(Eventually(_at(r.goal, ax), Interval(r.lo, r.hi)))
        if r.lo > 0:
            parts.append(Always(Not(_at(r.goal, ax)), Interval(0, r.lo - 1)))
    for i, j in _pairs(env):
        parts += collision_formulas(env, i, j)
    return tuple(parts)


@lru_cache(maxsize=4096)
def reward_machine(env: MultiRobotEnv) -> RewardMachine:
    """The reward machine of an environment over :func:`spec_constraints` (cached).

    Args:
        env: The environment.
    """
    return RewardMachine(env.formula, constraints=spec_constraints(env))


def trace(plan: Sequence[Sequence[Cell]]) -> dict[str, list[int]]:
    """The trace of a plan: signals x1, y1, x2, y2, … over steps 0..T.

    Args:
        plan: One path per robot, all of one length.

    Raises:
        ValueError: The paths have different lengths (:func:`illegal_plan` says so first).
    """
    if len({len(p) for p in plan}) > 1:
        raise ValueError("the paths of a plan must have the same length")
    out: dict[str, list[int]] = {}
    for i, path in enumerate(plan, 1):
        x, y = robot_axes(i)
        out[x] = [c[0] for c in path]
        out[y] = [c[1] for c in path]
    return out


def illegal_plan(env: MultiRobotEnv, plan: Sequence[Sequence[Cell]]) -> str | None:
    """Why a plan breaks the rules of movement, or ``None`` if it is legal.

    In this order: the number of paths, an empty path, paths of different lengths, then each
    robot's start and moves (as :func:`~safenet_core.domains.pathplanning.illegal_step` says,
    with the robot named).

    Args:
        env: The environment.
        plan: One path per robot.
    """
    if len(plan) != env.n:
        return f"the answer has {len(plan)} path{'s' * (len(plan) != 1)}, but the map has {env.n} robots"
    for i, path in enumerate(plan, 1):
        if not path:
            return f"robot {i}: the path is empty"
    lengths = [len(p) for p in plan]
    if len(set(lengths)) > 1:
        each = ", ".join(f"robot {i}: {n}" for i, n in enumerate(lengths, 1))
        return (
            f"the paths have different lengths ({each} cells); every robot needs one cell per step, "
            "waiting at its goal once it is there"
        )
    for i, (single, path) in enumerate(zip(env.single, plan, strict=True), 1):
        why = pp.illegal_step(single, path)
        if why is not None:
            return f"robot {i}: {why}"
    return None


def check_plan(env: MultiRobotEnv, plan: Sequence[Sequence[Cell]]) -> Verdict:
    """Classify a plan: invalid (breaks the rules of movement), unsafe or safe.

    Args:
        env: The environment.
        plan: One path per robot.
    """
    why = illegal_plan(env, plan)
    if why is not None:
        return Verdict(status="invalid", reason=why)
    return verdict_of(reward_machine(env).score(trace(plan)))


_STARTS = "12345678"
_GOALS = "abcdefgh"


def parse_ascii_map(text: str) -> tuple[int, int, tuple[Cell, ...], tuple[Cell, ...], tuple[Cell, ...]]:
    """Read a map drawn in text: ``.`` free, ``#`` obstacle, ``1``–``8`` robot i's start, ``a``–``h``
    robot i's goal (``a`` is robot 1's); the top row is the highest y, as path planning draws it.

    Returns:
        ``(width, height, starts, goals, obstacles)``, starts and goals robot 1 first.

    Raises:
        ConfigError: Ragged rows, unknown characters, a repeated start or goal, or robots that are
            not numbered 1..n (at least two) each with its goal.
    """
    rows = [r.strip() for r in text.strip().splitlines() if r.strip()]
    if not rows:
        raise ConfigError("the map is empty: draw it with . # 1 2 … a b …, one row a line")
    width, height = len(rows[0]), len(rows)
    if width > pp.MAX_SIDE or height > pp.MAX_SIDE:
        raise ConfigError(f"the map is {width}×{height}; sides are at most {pp.MAX_SIDE}")
    marks: dict[str, Cell] = {}
    obstacles = []
    for j, row in enumerate(rows):
        if len(row) != width:
            raise ConfigError(f"map row {j + 1} has {len(row)} cells, the first row has {width}")
        y = height - 1 - j
        for x, ch in enumerate(row):
            if ch in _STARTS or ch in _GOALS:
                if ch in marks:
                    raise ConfigError(f"the map has two {ch!r}")
                marks[ch] = (x, y)
            elif ch == "#":
                obstacles.append((x, y))
            elif ch != ".":
                raise ConfigError(f"map row {j + 1}, column {x + 1}: unknown cell {ch!r} (use . # 1-8 a-h)")
    n = sum(ch in marks for ch in _STARTS)
    for i in range(n):
        if _STARTS[i] not in marks or _GOALS[i] not in marks:
            raise ConfigError(f"robot {i + 1} needs its start {_STARTS[i]!r} and its goal {_GOALS[i]!r}")
    if n < 2 or any(ch in marks for ch in _STARTS[n:] + _GOALS[n:]):
        raise ConfigError("number the robots 1, 2, … (at least two), each with its goal a, b, …")
    starts = tuple(marks[_STARTS[i]] for i in range(n))
    goals = tuple(marks[_GOALS[i]] for i in range(n))
    return width, height, starts, goals, tuple(sorted(obstacles))


def map_to_ascii(env: MultiRobotEnv) -> str:
    """The map drawn in text, as :func:`parse_ascii_map` reads it.

    Args:
        env: The environment (at most 8 robots).
    """
    marks = {tuple(r.start): _STARTS[i] for i, r in enumerate(env.robots)}
    marks.update({tuple(r.goal): _GOALS[i] for i, r in enumerate(env.robots)})
    obstacles = env.obstacle_set
    rows = []
    for y in range(env.height - 1, -1, -1):
        rows.append("".join(marks.get((x, y), "#" if (x, y) in obstacles else ".") for x in range(env.width)))
    return "\n".join(rows)
