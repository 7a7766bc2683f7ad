"""The path-planning domain (paper Section V-D): reach a goal on a grid within a time window.

A map is a W×H grid of cells ``(x, y)``, ``0 <= x < W``, ``0 <= y < H``, with a start, a goal and
obstacle cells, all distinct. A plan is the list of positions ``s_0..s_T`` with ``s_0`` the
start; each step moves to a 4-neighbour or stays (waiting is allowed, paper Fig. 7). Anything
else (a diagonal move, a jump, a plan not starting at the start) is invalid. Leaving the map or
entering an obstacle is a legal move but violates the specification (unsafe).

The specification, in the paper's form::

    G[0,Tg]((x ≥ 0 ∧ x ≤ W-1 ∧ y ≥ 0 ∧ y ≤ H-1) ∧ ¬(x = ox ∧ y = oy) ∧ …)
      ∧ F[lo,hi](x = gx ∧ y = gy) ∧ G[0,lo-1] ¬(x = gx ∧ y = gy)      (the last part when lo > 0)

**The trace** of a plan ``s_0..s_T`` has signals x and y over steps ``0..T``, no padding. A plan
that stops before ``Tg`` is checked on the steps it has (windows are cut at the trace end).
The verdict is the same as if the robot waited at its last cell until ``Tg``: waiting adds no
new cell to the ``G`` windows, and ``F[lo,hi]`` can only be met by a visit inside the window, so
a plan that stops early without reaching the goal in ``[lo, hi]`` is unsafe either way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import cached_property, lru_cache
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, computed_field, model_serializer, model_validator

from safenet_core.domains.common import JsonInt, Verdict, content_id, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.reward import RewardMachine
from safenet_core.reward.live import LivePrefix, live_states
from safenet_core.stl import (
    Always,
    And,
    Batch,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Interval,
    Not,
    Var,
    as_batch,
    conjuncts,
    parse,
    signals,
    to_text,
)
from safenet_core.stl.online import Domain, Status3, ValueRange

__all__ = [
    "LEVELS",
    "MAX_HORIZON",
    "MAX_SIDE",
    "MAX_TG",
    "Cell",
    "Level",
    "PathEnv",
    "TypedPathEnv",
    "check_plan",
    "drawn_formula",
    "drawn_map",
    "generate",
    "illegal_step",
    "map_to_ascii",
    "parse_ascii_map",
    "path_prefix",
    "path_states",
    "plan_batch",
    "reward_machine",
    "shortest_distance",
    "spec_constraints",
    "spec_formula",
    "trace",
    "typed_env",
]

Cell = tuple[int, int]
Level = Literal["train", "small", "medium", "large"]
MAX_TG = 40
MAX_SIDE = 64
# Longest time window a loaded environment may have: every cell of the largest map can be
# visited in order within it, and the planner's (t, x, y) layers stay at 17 MB.
MAX_HORIZON = 4096
_FileCell = tuple[JsonInt, JsonInt]

# Map size range and obstacle-count range per level (paper V-D1).
LEVELS: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {
    "train": ((7, 15), (0, 6)),
    "small": ((7, 9), (0, 2)),
    "medium": ((10, 12), (3, 4)),
    "large": ((13, 15), (5, 6)),
}


class PathEnv(BaseModel):
    """A path-planning environment: the map and the timing of the specification.

    Attributes:
        width: Number of columns W (x runs 0..W-1).
        height: Number of rows H (y runs 0..H-1).
        start: The start cell ``s_0``.
        goal: The goal cell.
        obstacles: Obstacle cells.
        t_min: Length of a shortest path from start to goal (steps).
        t_g: Last step of the global window ``G[0,Tg]``.
        lo: First step at which the goal may be reached.
        hi: Last step by which the goal must be reached.
        level: ``train``, ``small``, ``medium`` or ``large``; not part of the id.

    Limits, checked when an environment is built or loaded: sides at most :data:`MAX_SIDE`,
    ``t_g`` (and so ``lo``, ``hi``) at most :data:`MAX_HORIZON` steps.
    """

    model_config = ConfigDict(frozen=True, extra="ignore")

    task: Literal["pathplanning"] = "pathplanning"
    width: JsonInt = Field(ge=1, le=MAX_SIDE)
    height: JsonInt = Field(ge=1, le=MAX_SIDE)
    start: _FileCell
    goal: _FileCell
    obstacles: tuple[_FileCell, ...] = Field(default=(), max_length=MAX_SIDE * MAX_SIDE)
    t_min: JsonInt = Field(ge=0, le=MAX_SIDE * MAX_SIDE)
    t_g: JsonInt = Field(ge=0, le=MAX_HORIZON)
    lo: JsonInt = Field(ge=0, le=MAX_HORIZON)
    hi: JsonInt = Field(ge=0, le=MAX_HORIZON)
    level: str = Field(default="train", max_length=64)

    @model_validator(mode="after")
    def _check_env(self) -> PathEnv:
        cells = [self.start, self.goal, *self.obstacles]
        for c in cells:
            if not (0 <= c[0] < self.width and 0 <= c[1] < self.height):
                raise ValueError(f"cell {list(c)} lies outside the {self.width}×{self.height} map")
        if len(set(cells)) != len(cells):
            raise ValueError("start, goal and obstacles must be distinct cells")
        if not self.lo <= self.hi <= self.t_g:
            raise ValueError(f"need lo <= hi <= t_g, got lo={self.lo}, hi={self.hi}, t_g={self.t_g}")
        return self

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def id(self) -> str:
        """Content hash of the map and the timing."""
        return content_id("pp", self.model_dump(mode="json", exclude={"level", "id", "spec"}))

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def spec(self) -> str:
        """The specification in canonical Unicode STL over signals x and y."""
        return to_text(self.formula)

    @cached_property
    def formula(self) -> Formula:
        """The specification over signals x and y."""
        return spec_formula(self)

    @cached_property
    def obstacle_set(self) -> frozenset[Cell]:
        """The obstacles as a set."""
        return frozenset(self.obstacles)


def _at(cell: Cell, axes: tuple[str, str]) -> And:
    return And(
        (Compare(CmpOp.EQ, Var(axes[0]), Const(cell[0])), Compare(CmpOp.EQ, Var(axes[1]), Const(cell[1])))
    )


def _bounds(env: PathEnv, axes: tuple[str, str]) -> And:
    x, y = Var(axes[0]), Var(axes[1])
    return And(
        (
            Compare(CmpOp.GE, x, Const(0)),
            Compare(CmpOp.LE, x, Const(env.width - 1)),
            Compare(CmpOp.GE, y, Const(0)),
            Compare(CmpOp.LE, y, Const(env.height - 1)),
        )
    )


def spec_formula(env: PathEnv, axes: tuple[str, str] = ("x", "y")) -> Formula:
    """The specification in the paper's form.

    Args:
        env: The environment.
        axes: Names of the two coordinate signals (prompts may call them a/b, i/j, u/v).
    """
    safe: Formula = _bounds(env, axes)
    if env.obstacles:
        safe = And((safe, *(Not(_at(o, axes)) for o in env.obstacles)))
    parts: list[Formula] = [
        Always(safe, Interval(0, env.t_g)),
        Eventually(_at(env.goal, axes), Interval(env.lo, env.hi)),
    ]
    if env.lo > 0:
        parts.append(Always(Not(_at(env.goal, axes)), Interval(0, env.lo - 1)))
    return And(tuple(parts))


def spec_constraints(env: PathEnv) -> tuple[Formula, ...]:
    """The sub-constraints the reward machine scores: bounds, one per obstacle, deadline, not-before.

    Their conjunction is equivalent to :func:`spec_formula` (``G`` distributes over ``∧``); the
    finer split lets the reward rank unsafe plans by how many rules they break.

    Args:
        env: The environment.
    """
    window = Interval(0, env.t_g)
    parts: list[Formula] = [Always(_bounds(env, ("x", "y")), window)]
    parts += [Always(Not(_at(o, ("x", "y"))), window) for o in env.obstacles]
    parts.append(Eventually(_at(env.goal, ("x", "y")), Interval(env.lo, env.hi)))
    if env.lo > 0:
        parts.append(Always(Not(_at(env.goal, ("x", "y"))), Interval(0, env.lo - 1)))
    return tuple(parts)


@lru_cache(maxsize=4096)
def reward_machine(env: PathEnv) -> RewardMachine:
    """The reward machine of an environment over :func:`spec_constraints` (cached: an export
    asked for one environment's machine three times, 9 % of its time, and the live check at
    every click).

    Args:
        env: The environment (a typed map: its typed formula's and map's rules, as conjoined).
    """
    if isinstance(env, TypedPathEnv):
        return RewardMachine(env.formula)
    return RewardMachine(env.formula, constraints=spec_constraints(env))


def trace(plan: Sequence[Cell]) -> dict[str, list[int]]:
    """The trace of a plan: signals x and y over steps 0..T.

    Args:
        plan: Positions ``s_0..s_T``.
    """
    return {"x": [p[0] for p in plan], "y": [p[1] for p in plan]}


def plan_batch(plans: Sequence[Sequence[Cell]]) -> Batch:
    """The traces of plans of any lengths as one batch, for one reward-machine pass over all.

    Args:
        plans: Each plan's positions ``s_0..s_T`` (at least one).
    """
    lengths = np.fromiter(map(len, plans), dtype=np.int64, count=len(plans))
    cells = np.empty((len(plans), int(lengths.max()) if len(plans) else 1, 2), dtype=np.float64)
    for i, plan in enumerate(plans):
        cells[i, : len(plan)] = plan
        cells[i, len(plan) :] = plan[-1]  # never read: the batch knows each plan's length
    return as_batch({"x": cells[:, :, 0], "y": cells[:, :, 1]}, lengths=lengths)


def illegal_step(env: PathEnv, plan: Sequence[Cell]) -> str | None:
    """Why a plan breaks the movement rules, or ``None`` if every step is legal.

    Args:
        env: The environment (for the start cell).
        plan: Positions ``s_0..s_T``.
    """
    if not plan:
        return "the path is empty"
    if tuple(plan[0]) != tuple(env.start):
        return f"the path starts at {list(plan[0])}, not at the start {list(env.start)}"
    for t in range(1, len(plan)):
        (ax, ay), (bx, by) = plan[t - 1], plan[t]
        d = abs(ax - bx) + abs(ay - by)
        if d > 1:
            what = "a diagonal move" if abs(ax - bx) == 1 and abs(ay - by) == 1 else "a jump"
            return f"step {t} from {[ax, ay]} to {[bx, by]} is {what}"
    return None


def check_plan(env: PathEnv, plan: Sequence[Cell]) -> Verdict:
    """Classify a plan: invalid (illegal move), unsafe (violates the specification) or safe.

    Args:
        env: The environment.
        plan: Positions ``s_0..s_T`` as integer pairs.
    """
    why = illegal_step(env, plan)
    if why is not None:
        return Verdict(status="invalid", reason=why)
    return verdict_of(reward_machine(env).score(trace(plan)))


def shortest_distance(
    width: int, height: int, start: Cell, goal: Cell, obstacles: Sequence[Cell]
) -> int | None:
    """Steps on a shortest 4-connected path avoiding obstacles, or ``None`` if unreachable.

    Args:
        width: Columns of the map.
        height: Rows of the map.
        start: Start cell.
        goal: Goal cell.
        obstacles: Cells that may not be entered.
    """
    blocked = set(obstacles)
    frontier = [start]
    seen = {start}
    d = 0
    while frontier:
        if goal in seen:
            return d
        nxt = []
        for x, y in frontier:
            for c in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
                if 0 <= c[0] < width and 0 <= c[1] < height and c not in blocked and c not in seen:
                    seen.add(c)
                    nxt.append(c)
        frontier = nxt
        d += 1
    return None


def generate(
    rng: np.random.Generator,
    *,
    size: tuple[int, int] = LEVELS["train"][0],
    obstacles: tuple[int, int] = LEVELS["train"][1],
    level: str = "train",
) -> PathEnv:
    """Draw a square map and a feasible timing (paper V-D1).

    The size and the number of obstacles are uniform in their (inclusive) ranges; start, goal and
    obstacles are distinct cells drawn uniformly. A map whose goal is unreachable, or whose
    shortest path is so long that ``ceil(1.2·t_min) > 40``, is redrawn. Then
    ``Tg ~ U[ceil(1.2·t_min), 40]``, ``hi ~ U[t_min, Tg]``, ``lo ~ U[0, t_min]`` (integers,
    inclusive), so the shortest path itself is safe.

    Args:
        rng: The random generator.
        size: Inclusive range of the side length.
        obstacles: Inclusive range of the number of obstacles.
        level: Stored on the environment.
    """
    if size[0] < 2 or size[0] > size[1]:
        raise ConfigError(f"`size` must be a range lo..hi with 2 <= lo <= hi, got {size[0]}..{size[1]}")
    if obstacles[0] < 0 or obstacles[0] > obstacles[1]:
        raise ConfigError(
            f"`obstacles` must be a range lo..hi with 0 <= lo <= hi, got {obstacles[0]}..{obstacles[1]}"
        )
    if obstacles[1] + 2 > size[0] * size[0]:
        raise ConfigError(
            f"{obstacles[1]} obstacles do not fit on a {size[0]}×{size[0]} map with a start and a goal"
        )
    while True:
        side = int(rng.integers(size[0], size[1] + 1))
        k = int(rng.integers(obstacles[0], obstacles[1] + 1))
        flat = rng.choice(side * side, size=k + 2, replace=False)
        cells = [(int(c) % side, int(c) // side) for c in flat]
        start, goal, obs = cells[0], cells[1], tuple(sorted(cells[2:]))
        t_min = shortest_distance(side, side, start, goal, obs)
        if t_min is None or math.ceil(1.2 * t_min) > MAX_TG:
            continue
        t_g = int(rng.integers(math.ceil(1.2 * t_min), MAX_TG + 1))
        hi = int(rng.integers(t_min, t_g + 1))
        lo = int(rng.integers(0, t_min + 1))
        return PathEnv(
            width=side,
            height=side,
            start=start,
            goal=goal,
            obstacles=obs,
            t_min=t_min,
            t_g=t_g,
            lo=lo,
            hi=hi,
            level=level,
        )


def parse_ascii_map(
    text: str,
) -> tuple[int, int, tuple[int, int], tuple[int, int], tuple[tuple[int, int], ...]]:
    """Read a map drawn in text: ``.`` free, ``#`` obstacle, ``S`` start, ``G`` goal; top row = highest y.

    Returns:
        ``(width, height, start, goal, obstacles)``.

    Raises:
        ConfigError: Ragged rows, unknown characters, or not exactly one ``S`` and one ``G``.
    """
    rows = [r.strip() for r in text.strip().splitlines() if r.strip()]
    if not rows:
        raise ConfigError("the map is empty: draw it with . # S G, one row a line")
    width, height = len(rows[0]), len(rows)
    start = goal = None
    obstacles = []
    for j, row in enumerate(rows):
        if len(row) != width:
            raise ConfigError(f"map row {j + 1} has {len(row)} cells, the first row has {width}")
        y = height - 1 - j
        for x, ch in enumerate(row):
            if ch == "S":
                if start is not None:
                    raise ConfigError("the map has two starts (S)")
                start = (x, y)
            elif ch == "G":
                if goal is not None:
                    raise ConfigError("the map has two goals (G)")
                goal = (x, y)
            elif ch == "#":
                obstacles.append((x, y))
            elif ch != ".":
                raise ConfigError(f"map row {j + 1}, column {x + 1}: unknown cell {ch!r} (use . # S G)")
    if start is None or goal is None:
        raise ConfigError("the map needs one start (S) and one goal (G)")
    return width, height, start, goal, tuple(sorted(obstacles))


def map_to_ascii(env: PathEnv) -> str:
    """The map drawn in text, as :func:`parse_ascii_map` reads it (top row = highest y)."""
    rows = []
    obstacles = env.obstacle_set
    for y in range(env.height - 1, -1, -1):
        row = ""
        for x in range(env.width):
            c = (x, y)
            row += (
                "S"
                if c == tuple(env.start)
                else "G"
                if c == tuple(env.goal)
                else "#"
                if c in obstacles
                else "."
            )
        rows.append(row)
    return "\n".join(rows)


# --------------------------------------------------------------------------- typed maps


def drawn_formula(typed: str, rules: Sequence[Formula]) -> Formula:
    """A typed formula with a drawn map's own rules conjoined (what is drawn is what is checked).

    Args:
        typed: The formula the user typed, in canonical STL.
        rules: The map's own sub-constraints (stay on it, avoid every obstacle, reach the goal…).
    """
    parts = tuple(dict.fromkeys([*conjuncts(parse(typed)), *rules]))
    return And(parts) if len(parts) > 1 else parts[0]


def drawn_map(env: BaseModel, base: type[BaseModel]) -> dict[str, Any]:
    """The drawn map of a typed map as ``base`` writes it, without ``id`` and ``spec`` (what its
    id hashes; read without validation: the typed map was validated as ``base`` already)."""
    fields = {name: getattr(env, name) for name in base.model_fields}
    return base.model_construct(**fields).model_dump(mode="json", exclude={"id", "spec"})


class TypedPathEnv(PathEnv):
    """A map drawn in text and a formula the user typed: an environment of path planning.

    The geometry is a :class:`PathEnv`'s (level ``typed``; the window ``[0, t_g]``); the
    specification is the typed formula with the map's own rules conjoined
    (:func:`drawn_formula`). Its JSON is ``{"task", "custom": true, "formula", "id", "map"}``
    (:meth:`from_json` reads it back); its id ``ppx-…`` hashes the drawn map and the formula.

    Attributes:
        typed: The formula as the user wrote it, in canonical STL.
    """

    custom: ClassVar[bool] = True
    typed: str
    level: str = Field(default="typed", max_length=64)

    @cached_property
    def id(self) -> str:
        """Content hash of the drawn map and the typed formula."""
        return content_id("ppx", {"map": drawn_map(self, PathEnv), "formula": self.typed})

    @cached_property
    def spec(self) -> str:
        """The checked specification (typed formula and the map's rules) in canonical STL."""
        return to_text(self.formula)

    @cached_property
    def formula(self) -> Formula:
        """The typed formula and the map's own rules, conjoined."""
        return drawn_formula(self.typed, spec_constraints(self))

    @model_serializer(mode="plain")
    def _to_json(self) -> dict[str, Any]:
        head = {"task": self.task, "custom": True, "formula": self.typed, "id": self.id}
        return {**head, "map": drawn_map(self, PathEnv)}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> TypedPathEnv:
        """Read :meth:`model_dump`'s JSON back (the map is drawn again and checked as typed).

        Raises:
            ValueError: Not a typed map (``pydantic.ValidationError``, ``KeyError``), or one
                :func:`typed_env` refuses (``ConfigError``, ``ParseError``).
        """
        return typed_env(map_to_ascii(PathEnv.model_validate(obj["map"])), obj["formula"])


def typed_env(layout: str, formula_text: str) -> TypedPathEnv:
    """A map drawn in text (:func:`parse_ascii_map`) and a formula over ``x`` and ``y``.

    Raises:
        ConfigError: A bad map, an unreachable goal, or a formula reading other signals.
        ParseError: The formula does not parse.
    """
    width, height, start, goal, obstacles = parse_ascii_map(layout)
    formula = parse(formula_text)
    extra = sorted(signals(formula) - {"x", "y"})
    if extra:
        raise ConfigError(f"a path formula reads only x and y, this one also reads {', '.join(extra)}")
    t_min = shortest_distance(width, height, start, goal, obstacles)
    if t_min is None:
        raise ConfigError("the goal cannot be reached from the start on this map")
    horizon = max(MAX_TG, t_min)
    return TypedPathEnv(
        width=width,
        height=height,
        start=start,
        goal=goal,
        obstacles=obstacles,
        t_min=t_min,
        t_g=horizon,
        lo=0,
        hi=horizon,
        typed=to_text(formula),
    )


# --------------------------------------------------------------------------- live checking


# With no length limit, the robot's reach is tracked this many steps past the plan (then anything).
_REACH_STEPS = 64


def path_prefix(
    plan: Sequence[tuple[int, int]], *, final: bool = False, max_len: int | None = None
) -> LivePrefix:
    """The path-planning trace of a partial plan (see :func:`trace`).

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
