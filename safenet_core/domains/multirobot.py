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

## The planner

Safe plans for multi-robot planning: prioritised planning in space-time.

The robots are planned one at a time, in a priority order. Each one runs path planning's
layered search (:mod:`safenet_core.planners.pathplanning`: layer t is the set of cells it can
occupy safely at step t, grown by one 4-neighbour step or a wait) with two more rules from the
robots planned before it: a cell one of them occupies at step t is not in layer t (no shared
cell; a robot that has arrived occupies its goal from then on), and a move from a to b between
t and t+1 is not taken when one of them moves from b to a (no swap). Its goal counts as reached
at step t only if no robot planned before it is on that goal at t or later, because it then
waits there to the end. Walking back through the layers gives its path.

Every path returned is safe by construction, and the combined plan (all paths waited out to the
longest) is checked with the reward machine by the tests. When some robot finds no path, the
next priority order is tried: earliest deadline first, then the other orders (all of them for up
to four robots). Prioritised planning is not complete: it can miss a plan that needs a robot to
step aside for one planned after it. :func:`generate` (here, beside the planner it asks) keeps
only environments this planner solves, so it is 100 % safe on every generated environment; on a
loaded environment ``None`` means "no plan found", not "infeasible".
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, computed_field, model_serializer, model_validator

from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import JsonInt, Verdict, content_id, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.reward import RewardMachine
from safenet_core.stl import (
    Always,
    And,
    Batch,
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
    as_batch,
    conjuncts,
    parse,
    signals,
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
    "TypedMultiRobotEnv",
    "check_plan",
    "collision_formulas",
    "complete",
    "diverse_plans",
    "generate",
    "illegal_plan",
    "map_to_ascii",
    "parse_ascii_map",
    "plan",
    "plan_batch",
    "priority_orders",
    "reward_machine",
    "robot_axes",
    "robot_formulas",
    "spec_constraints",
    "spec_formula",
    "trace",
    "typed_env",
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
        env: The environment (a typed map: its typed formula's and map's rules, as conjoined).
    """
    if isinstance(env, TypedMultiRobotEnv):
        return RewardMachine(env.formula)
    return RewardMachine(env.formula, constraints=spec_constraints(env))


def plan_batch(plans: Sequence[Sequence[Sequence[Cell]]]) -> Batch:
    """The traces of plans of any lengths (each plan's paths of one length) as one batch, for one
    reward-machine pass over all of them.

    Args:
        plans: At least one plan; each one path per robot, every plan with the same robots.
    """
    lengths = np.fromiter((len(p[0]) for p in plans), dtype=np.int64, count=len(plans))
    arr = np.empty((len(plans), len(plans[0]), int(lengths.max()), 2), dtype=np.float64)
    for i, p in enumerate(plans):
        arr[i, :, : len(p[0])] = p
        arr[i, :, len(p[0]) :] = arr[i, :, len(p[0]) - 1 : len(p[0])]  # never read past a plan's end
    signals = {}
    for k in range(arr.shape[1]):
        x, y = robot_axes(k + 1)
        signals[x], signals[y] = arr[:, k, :, 0], arr[:, k, :, 1]
    return as_batch(signals, lengths=lengths)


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


# ------------------------------------------------------------------ typed maps


class TypedMultiRobotEnv(MultiRobotEnv):
    """A map drawn in text and a formula the user typed: an environment of multi-robot planning.

    The geometry is a :class:`MultiRobotEnv`'s (level ``typed``; every robot's window ``[0, t_g]``);
    the specification is the typed formula with the map's own rules conjoined (stay on the map,
    avoid every ``#``, reach each goal, no collision, no swap: what is drawn is what is checked).
    Its JSON is ``{"task", "custom": true, "formula", "id", "map"}`` (:meth:`from_json` reads it
    back); its id ``mrx-…`` hashes the drawn map and the formula.

    Attributes:
        typed: The formula as the user wrote it, in canonical STL.
    """

    custom: ClassVar[bool] = True
    typed: str
    level: str = Field(default="typed", max_length=64)

    @cached_property
    def id(self) -> str:
        """Content hash of the drawn map and the typed formula."""
        return content_id("mrx", {"map": pp.drawn_map(self, MultiRobotEnv), "formula": self.typed})

    @cached_property
    def spec(self) -> str:
        """The checked specification (typed formula and the map's rules) in canonical STL."""
        return to_text(self.formula)

    @cached_property
    def formula(self) -> Formula:
        """The typed formula and the map's own rules, conjoined."""
        return pp.drawn_formula(self.typed, spec_constraints(self))

    @model_serializer(mode="plain")
    def _to_json(self) -> dict[str, Any]:
        head = {"task": self.task, "custom": True, "formula": self.typed, "id": self.id}
        return {**head, "map": pp.drawn_map(self, MultiRobotEnv)}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> TypedMultiRobotEnv:
        """Read :meth:`model_dump`'s JSON back (the map is drawn again and checked as typed).

        Raises:
            ValueError: Not a typed map (``pydantic.ValidationError``, ``KeyError``), or one
                :func:`typed_env` refuses (``ConfigError``, ``ParseError``).
        """
        return typed_env(map_to_ascii(MultiRobotEnv.model_validate(obj["map"])), obj["formula"])


def typed_env(layout: str, formula_text: str) -> TypedMultiRobotEnv:
    """A map drawn in text (:func:`parse_ascii_map`) and a formula over ``x1, y1, x2, y2, …``.

    Raises:
        ConfigError: A bad map, an unreachable goal, or a formula reading other signals.
        ParseError: The formula does not parse.
    """
    width, height, starts, goals, obstacles = parse_ascii_map(layout)
    formula = parse(formula_text)
    names = {a for i in range(1, len(starts) + 1) for a in robot_axes(i)}
    extra = sorted(signals(formula) - names)
    if extra:
        raise ConfigError(
            f"a formula on this map reads x1, y1 … x{len(starts)}, y{len(starts)}; "
            f"this one also reads {', '.join(extra)}"
        )
    t_mins = []
    for i, (start, goal) in enumerate(zip(starts, goals, strict=True), 1):
        t = pp.shortest_distance(width, height, start, goal, obstacles)
        if t is None:
            raise ConfigError(f"robot {i}'s goal cannot be reached from its start on this map")
        t_mins.append(t)
    horizon = max(pp.MAX_TG, *t_mins)
    return TypedMultiRobotEnv(
        width=width,
        height=height,
        obstacles=obstacles,
        robots=tuple(
            Robot(start=s, goal=g, t_min=t, lo=0, hi=horizon)
            for s, g, t in zip(starts, goals, t_mins, strict=True)
        ),
        t_g=horizon,
        typed=to_text(formula),
    )


# ------------------------------------------------------------------ the planner

# Waits first: the deterministic walk back takes the last option, so it prefers moving.
_MOVES: tuple[Cell, ...] = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
_MAX_ORDERS = 24
# Draws before generate gives up (the levels redraw about 1 timed draw in 1,000).
_MAX_DRAWS = 10_000


class _Reserved:
    """The cells and moves of the robots planned so far, step by step up to ``Tg``."""

    def __init__(self, env: MultiRobotEnv) -> None:
        self.env = env
        self.occupied = np.zeros((env.t_g + 1, env.width, env.height), dtype=bool)
        # step t -> moves (a, b) from t to t+1 that would swap with a planned robot
        self.swaps: dict[int, set[tuple[Cell, Cell]]] = {}

    def add(self, path: Sequence[Cell]) -> None:
        last = len(path) - 1
        for t in range(self.env.t_g + 1):
            x, y = path[min(t, last)]
            self.occupied[t, x, y] = True
        for t in range(last):
            a, b = path[t], path[t + 1]
            if a != b:
                self.swaps.setdefault(t, set()).add((b, a))


def _neighbours(env: MultiRobotEnv, c: Cell) -> list[Cell]:
    return [
        (c[0] + dx, c[1] + dy)
        for dx, dy in _MOVES
        if 0 <= c[0] + dx < env.width and 0 <= c[1] + dy < env.height
    ]


def _layers(
    env: MultiRobotEnv,
    robot: Robot,
    free: np.ndarray,
    reserved: _Reserved,
    prefix: Sequence[Cell] = (),
    until: int | None = None,
) -> np.ndarray:
    """Boolean array (last+1, W, H): the robot can be on (x, y) at step t, given the planned robots.

    ``last`` is the robot's ``hi``, or ``until`` when that is sooner. With a ``prefix`` (its cells
    of steps 0..m, already written), layer t <= m holds at most ``prefix[t]``: the walk back then
    ends in the prefix, and an illegal prefix empties a layer.
    """
    last = robot.hi if until is None else min(robot.hi, until)
    layers = np.zeros((max(last, len(prefix) - 1, 0) + 1, env.width, env.height), dtype=bool)
    if not prefix or tuple(prefix[0]) == tuple(robot.start):
        layers[0, robot.start[0], robot.start[1]] = True
    gx, gy = robot.goal
    for t in range(1, layers.shape[0]):
        prev = layers[t - 1]
        cur = prev.copy()
        cur[1:, :] |= prev[:-1, :]
        cur[:-1, :] |= prev[1:, :]
        cur[:, 1:] |= prev[:, :-1]
        cur[:, :-1] |= prev[:, 1:]
        if t < len(prefix):
            x, y = prefix[t]
            pinned = np.zeros_like(cur)
            if 0 <= x < env.width and 0 <= y < env.height:
                pinned[x, y] = cur[x, y]
            cur = pinned
        cur &= free
        if t <= env.t_g:
            cur &= ~reserved.occupied[t]
        if t < robot.lo:
            cur[gx, gy] = False
        for a, b in reserved.swaps.get(t - 1, ()):
            # b was reached; keep it only if some predecessor other than the swapping a reaches it
            if cur[b] and not any(prev[p] for p in _neighbours(env, b) if p != a):
                cur[b] = False
        layers[t] = cur
    return layers


def _arrivals(robot: Robot, layers: np.ndarray, reserved: _Reserved) -> list[int]:
    """The steps in [lo, hi] at which the robot can reach its goal and then wait on it."""
    busy = np.flatnonzero(reserved.occupied[:, robot.goal[0], robot.goal[1]])
    first = max(robot.lo, int(busy[-1]) + 1 if busy.size else 0)
    return [t for t in range(first, robot.hi + 1) if layers[t, robot.goal[0], robot.goal[1]]]


def _walk_back(
    env: MultiRobotEnv,
    robot: Robot,
    layers: np.ndarray,
    reserved: _Reserved,
    arrival: int,
    rng: np.random.Generator | None,
) -> list[Cell]:
    c = robot.goal
    path = [c]
    for t in range(arrival - 1, -1, -1):
        swaps = reserved.swaps.get(t, set())
        options = [p for p in _neighbours(env, c) if layers[t, p[0], p[1]] and (p, c) not in swaps]
        if not options:  # a pinned prefix that only a swap would continue (the layers keep none)
            return []
        c = options[int(rng.integers(len(options)))] if rng is not None else options[-1]
        path.append(c)
    path.reverse()
    return path


def _plan_in_order(env: MultiRobotEnv, order: Sequence[int], rng: np.random.Generator | None) -> Paths | None:
    """Plan the robots in ``order`` (indices from 0); ``rng`` picks arrivals and routes at random."""
    free = np.ones((env.width, env.height), dtype=bool)
    for ox, oy in env.obstacles:
        free[ox, oy] = False
    reserved = _Reserved(env)
    paths: dict[int, list[Cell]] = {}
    for i in order:
        robot = env.robots[i]
        layers = _layers(env, robot, free, reserved)
        arrivals = _arrivals(robot, layers, reserved)
        if not arrivals:
            return None
        # Random plans take any arrival half the time (other waits), the earliest otherwise.
        arrival = (
            arrivals[int(rng.integers(len(arrivals)))]
            if rng is not None and rng.random() < 0.5
            else arrivals[0]
        )
        paths[i] = _walk_back(env, robot, layers, reserved, arrival, rng)
        reserved.add(paths[i])
    end = max(len(p) for p in paths.values())
    return tuple(tuple(p + [p[-1]] * (end - len(p))) for _, p in sorted(paths.items()))


def _free(env: MultiRobotEnv) -> np.ndarray:
    free = np.ones((env.width, env.height), dtype=bool)
    for ox, oy in env.obstacles:
        free[ox, oy] = False
    return free


def _route(
    env: MultiRobotEnv,
    robot: Robot,
    free: np.ndarray,
    reserved: _Reserved,
    prefix: Sequence[Cell],
    until: int,
) -> list[Cell] | None:
    """The robot's path from its written ``prefix`` to its earliest arrival at its goal by step
    ``until`` (then waiting there), around the reserved robots; ``None`` when there is none.

    A prefix that has already visited the goal inside its window is kept as it is (waiting on its
    last cell from then on), when the reserved robots leave that cell free."""
    m = len(prefix) - 1
    if any(not (0 <= c[0] < env.width and 0 <= c[1] < env.height) or not free[c[0], c[1]] for c in prefix):
        return None  # off the map or on an obstacle: no completion is safe
    if m >= 0 and any(tuple(c) == robot.goal and robot.lo <= t <= robot.hi for t, c in enumerate(prefix)):
        x, y = prefix[-1]
        if m <= until and not reserved.occupied[m:, x, y].any():
            return [tuple(c) for c in prefix]  # type: ignore[misc]
    layers = _layers(env, robot, free, reserved, prefix, until)
    gx, gy = robot.goal
    busy = np.flatnonzero(reserved.occupied[:, gx, gy])
    first = max(robot.lo, m, int(busy[-1]) + 1 if busy.size else 0)
    for t in range(first, min(robot.hi, until) + 1):
        if layers[t, gx, gy]:
            path = _walk_back(env, robot, layers, reserved, t, None)
            if path:
                return path
    return None


def complete(
    env: MultiRobotEnv,
    written: Sequence[Sequence[Cell]],
    length: int | None = None,
    *,
    orders: int = _MAX_ORDERS,
    check: bool = True,
) -> Paths | None:
    """A safe plan that begins with what is written: robots 1..k-1's whole paths, robot k's first
    cells (the last entry of ``written``), all paths of one ``length`` (any when ``None``).

    Sound, not complete: the robots whose paths are whole are fixed; robot k (pinned to its first
    cells) and the robots after it are planned as :func:`plan` plans them, each to its earliest
    arrival around those planned before it, in every priority order among them (up to
    ``orders``). A plan is returned only if the reward machine finds it safe, so it is a witness
    that the prefix can still be completed safely; ``None`` means none was found (prioritised
    planning misses plans that need a robot to step aside for one planned after it, or an arrival
    later than the earliest).

    Args:
        env: The environment.
        written: One path per robot written so far, the last possibly unfinished (at least its
            start); ``[]`` for nothing written.
        length: The number of cells every path must have (robot 1's length, once it is written).
        orders: Priority orders of the later robots to try at most.
        check: ``False`` returns the first legal plan the orders give without the reward
            machine's verdict, for a caller that checks many at once (and calls again with
            ``True`` for one that fails); ``None`` then still means no order gives a plan.
    """
    k = len(written)
    if k > env.n or (length is not None and (length < 1 or length > env.t_g + 1)):
        return None
    until = env.t_g if length is None else length - 1
    free = _free(env)
    reserved = _Reserved(env)
    paths: dict[int, list[Cell]] = {}
    for i, path in enumerate(written[:-1]):
        paths[i] = [tuple(c) for c in path]  # type: ignore[misc]
        reserved.add(paths[i])
    starts = {i: [env.robots[i].start] for i in range(k, env.n)}
    if k:
        starts[k - 1] = [tuple(c) for c in written[-1]]  # type: ignore[misc]
        if len(starts[k - 1]) - 1 > until:
            return None
    rest = sorted(starts)
    # A robot with no route around the finished paths alone has none in any order (each order
    # only adds robots to go around): no order needs trying.
    alone = {i: _route(env, env.robots[i], free, reserved, starts[i], until) for i in rest}
    if any(route is None for route in alone.values()):
        return None
    # Robot k first (its earliest arrival), then every other order: a later robot may need to pass first.
    for order in itertools.islice(itertools.permutations(rest), orders):
        trial = _Reserved(env)
        trial.occupied, trial.swaps = reserved.occupied.copy(), {t: set(m) for t, m in reserved.swaps.items()}
        found = dict(paths)
        for n, i in enumerate(order):
            # The first robot of an order goes around the finished paths only: its route alone.
            route = alone[i] if n == 0 else _route(env, env.robots[i], free, trial, starts[i], until)
            if route is None:
                break
            found[i] = route
            trial.add(route)
        else:
            end = length if length is not None else max(len(p) for p in found.values())
            if any(len(p) > end for p in found.values()):
                continue
            result = tuple(tuple(p + [p[-1]] * (end - len(p))) for _, p in sorted(found.items()))
            # The reward machine's Boolean verdict (what check_plan's "safe" is, without explaining).
            if illegal_plan(env, result) is None and (
                not check or bool(reward_machine(env).satisfied(trace(result))[0])
            ):
                return result
    return None


def priority_orders(env: MultiRobotEnv, limit: int = _MAX_ORDERS) -> list[tuple[int, ...]]:
    """The priority orders :func:`plan` tries, robot indices from 0, highest priority first.

    Earliest deadline first (ties by number), then every other order in lexicographic order when
    there are at most four robots, else seeded random orders; ``limit`` orders at most.

    Args:
        env: The environment.
        limit: How many orders at most.
    """
    first = tuple(sorted(range(env.n), key=lambda i: (env.robots[i].hi, i)))
    out = [first]
    if env.n <= 4:
        out += [p for p in itertools.permutations(range(env.n)) if p != first]
    else:
        rng = np.random.default_rng(env.n)
        seen = {first}
        for _ in range(20 * limit):
            p = tuple(int(i) for i in rng.permutation(env.n))
            if p not in seen:
                seen.add(p)
                out.append(p)
            if len(out) >= limit:
                break
    return out[:limit]


def plan(env: MultiRobotEnv) -> Paths | None:
    """A safe plan (each robot's earliest arrival in the first priority order that works), or ``None``.

    Args:
        env: The environment.
    """
    for order in priority_orders(env):
        found = _plan_in_order(env, order, None)
        if found is not None:
            return found
    return None


def diverse_plans(env: MultiRobotEnv, k: int, *, seed: int = 0, tries: int | None = None) -> list[Paths]:
    """Up to ``k`` distinct safe plans: :func:`plan`'s first, then random orders, arrivals and routes.

    Args:
        env: The environment.
        k: How many plans to return at most.
        seed: Seed of the random choices (same seed, same plans).
        tries: Random attempts; defaults to ``20·k``.

    Returns:
        Distinct plans; empty when :func:`plan` finds none.
    """
    first = plan(env)
    if first is None or k <= 0:
        return []
    plans, seen = [first], {first}
    rng = np.random.default_rng(seed)
    for _ in range(tries if tries is not None else 20 * k):
        if len(plans) >= k:
            break
        found = _plan_in_order(env, [int(i) for i in rng.permutation(env.n)], rng)
        if found is not None and found not in seen:
            seen.add(found)
            plans.append(found)
    return plans


def generate(
    rng: np.random.Generator,
    *,
    level: str = "train",
    ranges: LevelSpec | None = None,
) -> MultiRobotEnv:
    """Draw an environment the planner solves.

    Robots, side and obstacles are uniform in the level's ranges; the starts, goals and
    obstacles are distinct cells drawn uniformly. Each robot's timing follows path planning
    (paper V-D1) around the obstacles: ``Tg ~ U[ceil(1.2·max t_min), 40]``, then per robot
    ``hi ~ U[t_min, Tg]`` and ``lo ~ U[0, t_min]``. A draw with an unreachable goal, a too long
    shortest path, or no plan from :func:`plan` (the robots
    block each other) is redrawn, so every environment drawn has a safe plan the planner finds.

    Args:
        rng: The random generator.
        level: One of :data:`LEVELS`; stored on the environment.
        ranges: Ranges to draw from instead of the level's (the level name is still stored).

    Raises:
        ConfigError: The level is unknown, the ranges are empty or do not fit on the map, or
            10,000 draws in a row had no plan.
    """
    if ranges is None:
        if level not in LEVELS:
            raise ConfigError(f"multi-robot planning has the levels {', '.join(LEVELS)}, not {level!r}")
        ranges = LEVELS[level]
    for name, (lo, hi), least in (
        ("robots", ranges.robots, 2),
        ("size", ranges.size, 2),
        ("obstacles", ranges.obstacles, 0),
    ):
        if lo < least or lo > hi:
            raise ConfigError(f"`{name}` must be a range lo..hi with {least} <= lo <= hi, got {lo}..{hi}")
    if ranges.robots[1] > MAX_ROBOTS:
        raise ConfigError(f"`robots` may be at most {MAX_ROBOTS}, got {ranges.robots[1]}")
    if ranges.obstacles[1] + 2 * ranges.robots[1] > ranges.size[0] ** 2:
        raise ConfigError(
            f"{ranges.robots[1]} robots and {ranges.obstacles[1]} obstacles do not fit on a "
            f"{ranges.size[0]}×{ranges.size[0]} map"
        )
    for _ in range(_MAX_DRAWS):
        n = int(rng.integers(ranges.robots[0], ranges.robots[1] + 1))
        side = int(rng.integers(ranges.size[0], ranges.size[1] + 1))
        k = int(rng.integers(ranges.obstacles[0], ranges.obstacles[1] + 1))
        flat = rng.choice(side * side, size=k + 2 * n, replace=False)
        cells = [(int(c) % side, int(c) // side) for c in flat]
        starts, goals, obs = cells[:n], cells[n : 2 * n], tuple(sorted(cells[2 * n :]))
        t_mins = [pp.shortest_distance(side, side, s, g, obs) for s, g in zip(starts, goals, strict=True)]
        if any(t is None for t in t_mins):
            continue
        t_min = [int(t) for t in t_mins if t is not None]
        if math.ceil(1.2 * max(t_min)) > pp.MAX_TG:
            continue
        t_g = int(rng.integers(math.ceil(1.2 * max(t_min)), pp.MAX_TG + 1))
        robots = tuple(
            Robot(
                start=s,
                goal=g,
                t_min=t,
                lo=int(rng.integers(0, t + 1)),
                hi=int(rng.integers(t, t_g + 1)),
            )
            for s, g, t in zip(starts, goals, t_min, strict=True)
        )
        env = MultiRobotEnv(width=side, height=side, obstacles=obs, robots=robots, t_g=t_g, level=level)
        if plan(env) is not None:
            return env
    raise ConfigError(f"no draw of {_MAX_DRAWS:,} had a plan; the ranges leave the robots too little room")
